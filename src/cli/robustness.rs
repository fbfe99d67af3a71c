//! `study robustness`'s flags: one trained policy on robots that are not its training model
//! ([`crate::studies::robustness`]).

use super::policy_file::{PolicyFileArgs, sim_for_policy};
use crate::studies::robustness::{self, CalibrationSettings, Settings};
use anyhow::{Result, bail};
use clap::Args;
use std::path::PathBuf;
use tt4_shared::run::RunDir;

#[derive(Args)]
pub struct RobustnessArgs {
    /// The policy to test (a `policy.safetensors`), on the robot of its profile (the simulator
    /// it was trained on).
    #[arg(long, conflicts_with = "run")]
    policy: Option<PathBuf>,
    /// A run directory: its policy, on its own simulator configuration.
    #[arg(long)]
    run: Option<PathBuf>,
    /// Robots drawn per cell.
    #[arg(long, default_value_t = 5)]
    draws: usize,
    /// Seconds of each rollout (the headline's 60 s).
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// Seed of the draws (the same seed gives the same robots for every policy).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Run the policy stochastically: each step adds white noise of this many times its own
    /// standard deviation σ to its mean action (0: the mean, the paper's evaluation). As
    /// `gateway --action-noise`.
    #[arg(long, default_value_t = 0.0)]
    action_noise: f64,
    #[command(flatten)]
    calibration: CalibrationFlags,
    /// Output directory: study-robustness.{json,md,png}.
    #[arg(long, default_value = "study")]
    out: PathBuf,
    /// Keep the cells already in `<out>/study-robustness.json` for the same policy and settings.
    #[arg(long)]
    resume: bool,
    /// Only these cells, by key (`nominal` is always run: the shares are of it). Keys: nominal,
    /// lat50, lat100, lat200, spread10, spread20, asym2, asym5, mass10, mu05, three, worst,
    /// asym05, imu03;
    /// `bar` stands for the sim-to-real bar's cells (lat100, spread20, asym5, three).
    #[arg(long, value_delimiter = ',')]
    cells: Vec<String>,
    #[command(flatten)]
    policy_file: PolicyFileArgs,
}

/// The calibration flags of the robustness and seeds studies.
#[derive(Args)]
pub struct CalibrationFlags {
    /// Calibrate every drawn robot before its rollouts: read it at rest on the eight closed faces
    /// (every motor at the nominal rest length), estimate its cable offsets and correct the
    /// policy's commands by them (`tt4_shared::calibration`).
    #[arg(long)]
    calibrate: bool,
    /// --calibrate: accelerometer noise of the readings (m/s² per control step; 0.05 is the
    /// noise the MDGPS SUPERball simulator injected, young-geng/gps_superball_public).
    #[arg(long, default_value_t = 0.05, requires = "calibrate")]
    calibration_noise: f64,
    /// --calibrate: fit the six IMUs' biases with the offsets and subtract them from the
    /// readings the policy sees, as `tt4-cluster calibrate` does on the robot (without it the
    /// offsets are fitted alone, as `calibrate --offsets-only`).
    #[arg(long, requires = "calibrate")]
    calibrate_imu_bias: bool,
}

impl CalibrationFlags {
    /// The calibration the flags ask for.
    pub fn settings(&self) -> Option<CalibrationSettings> {
        self.calibrate.then_some(CalibrationSettings {
            noise_m_per_s2: self.calibration_noise,
            imu_bias: self.calibrate_imu_bias,
        })
    }
}

pub fn study(a: RobustnessArgs) -> Result<()> {
    let settings = Settings {
        draws: a.draws,
        seconds: a.seconds,
        seed: a.seed,
        action_noise: a.action_noise,
        calibration: a.calibration.settings(),
        out: a.out,
        resume: a.resume,
        cells: a.cells,
    };
    let (path, policy, sim) = match (a.policy, a.run) {
        (Some(p), None) => {
            let policy = a.policy_file.load(&p)?;
            let sim = sim_for_policy(&policy, &p, None)?;
            (p, policy, sim)
        }
        (None, Some(run)) => {
            let dir = RunDir::new(run);
            let manifest = dir.read_manifest().map_err(anyhow::Error::msg)?;
            let p = dir.policy();
            (p.clone(), a.policy_file.load(&p)?, manifest.config.sim)
        }
        _ => bail!("study robustness: give --policy FILE or --run DIR"),
    };
    robustness::study_on(&settings, &path, &policy, &sim).map(|_| ())
}
