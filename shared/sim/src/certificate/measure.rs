//! The runs a certificate judges: the bar's four cells of robots that are not the model, each
//! robot calibrated at rest on its closed faces and then driven as the gateway drives a policy
//! (sampling at [`DEFAULT_ACTION_NOISE`], commands corrected by the calibration, IMU biases
//! subtracted), with the measured link jitter on every cell that has a latency
//! ([`JitterModel::MEASURED`]).
//!
//! Robot k of cell c is the one `emulate-robot --seed S` draws for S = [`robot_seed`]`(run seed,
//! c, k)` (`Perturbation::draw(ranges, perturbation_seed(S))`, [`super::robots`]), from a stream no training
//! rollout, study cell or evaluation draws from: the certificate is measured on robots the
//! policy was never trained or chosen on, and `certify --real-path` drives the same robots
//! through the real gateway and emulator. Run r of a robot from base b takes its action noise
//! from `rollout_seed(…, c, k, 1 + r)` and its jitter from the robot's r-th jitter stream
//! ([`crate::randomization::Perturbation::run`]).

use super::Certificate;
use super::robots::{RobotSet, stream_robot_seed};
use crate::evaluation::DEFAULT_ACTION_NOISE;
use crate::geometry::BELT;
use crate::mlp::{DeploymentConfig, MlpPolicy};
use crate::params::{ParamError, SimConfig};
use crate::randomization::RandomizationConfig;
use crate::sim::link::JitterModel;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tt4_policy::verdict::RunRecord;

/// Keys the certificate's robots apart from every other draw ("certify").
const CERTIFICATE_STREAM: u64 = 0x6365_7274_6966_7900;

/// `[certificate]` of a training configuration: how `up` measures its policy's certificate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CertificateConfig {
    /// Robots drawn per cell; 0 measures no certificate.
    pub robots_per_cell: usize,
    /// Runs of each robot from each of the six belt bases (and of the nominal robot), each with
    /// its own action noise and jitter.
    pub runs_per_robot: usize,
    /// Length of one run (s): the robot's 60.
    pub seconds: f64,
    /// Action noise of the runs (units of the policy's σ): the gateway's default.
    pub action_noise: f64,
    /// Calibrate every robot first (cable offsets and IMU biases), as `tt4-cluster calibrate`.
    pub calibrate: bool,
    /// The calibration readings' accelerometer noise (m/s² per control step).
    pub calibration_noise_m_per_s2: f64,
}

impl Default for CertificateConfig {
    fn default() -> Self {
        Self {
            robots_per_cell: 5,
            runs_per_robot: 1,
            seconds: 60.0,
            action_noise: DEFAULT_ACTION_NOISE,
            calibrate: true,
            calibration_noise_m_per_s2: 0.05,
        }
    }
}

impl CertificateConfig {
    /// Checks every field; the error names it (`certificate.…`) and its value.
    pub fn validate(&self) -> Result<(), ParamError> {
        let positive = |field: &str, v: f64, hi: f64| {
            if v.is_finite() && v > 0.0 && v <= hi {
                Ok(())
            } else {
                Err(ParamError::new(field, v, &format!("must be in (0, {hi}]")))
            }
        };
        positive("certificate.seconds", self.seconds, 600.0)?;
        for (field, v) in [
            ("certificate.action_noise", self.action_noise),
            (
                "certificate.calibration_noise_m_per_s2",
                self.calibration_noise_m_per_s2,
            ),
        ] {
            if !(v.is_finite() && (0.0..=10.0).contains(&v)) {
                return Err(ParamError::new(field, v, "must be in [0, 10]"));
            }
        }
        if self.robots_per_cell > 1000 {
            let v = self.robots_per_cell;
            return Err(ParamError::new(
                "certificate.robots_per_cell",
                v,
                "at most 1000",
            ));
        }
        if !(1..=100).contains(&self.runs_per_robot) {
            let v = self.runs_per_robot;
            return Err(ParamError::new(
                "certificate.runs_per_robot",
                v,
                "must be in [1, 100]",
            ));
        }
        Ok(())
    }

    /// How the runs are made, in words (the certificate's `how`).
    pub fn describe(&self) -> String {
        let calibration = if self.calibrate {
            format!(
                ", each robot calibrated first (offsets and IMU biases, readings with {} m/s² of \
                 noise)",
                self.calibration_noise_m_per_s2
            )
        } else {
            String::new()
        };
        format!(
            "{} robots per cell × {} bases × {} run(s), {} s each; the policy samples at {} σ\
             {calibration}; robots drawn from the run seed on a stream training never draws \
             from; link jitter on every latency",
            self.robots_per_cell,
            BELT.len(),
            self.runs_per_robot,
            self.seconds,
            self.action_noise,
        )
    }
}

/// The bar's cells: a key, a name and the ranges its robots are drawn from, latencies with the
/// measured link jitter.
pub fn bar_cells() -> [(&'static str, &'static str, RandomizationConfig); 4] {
    let link = |latency_ms: f64| RandomizationConfig {
        latency_ms: [latency_ms, latency_ms],
        latency_jitter_ms: JitterModel::MEASURED.mean_ms,
        latency_spike: JitterModel::MEASURED.spike,
        latency_spike_ms: JitterModel::MEASURED.spike_ms,
        ..RandomizationConfig::default()
    };
    [
        ("lat100", "latency 100 ms + jitter", link(100.0)),
        (
            "spread20",
            "motor spread ±20 %",
            RandomizationConfig {
                motor_spread: 0.2,
                ..RandomizationConfig::default()
            },
        ),
        (
            "asym5",
            "asymmetry 5 %",
            RandomizationConfig {
                asymmetry: 0.05,
                ..RandomizationConfig::default()
            },
        ),
        (
            "three",
            "100 ms + jitter, ±20 %, 5 %",
            RandomizationConfig {
                motor_spread: 0.2,
                asymmetry: 0.05,
                ..link(100.0)
            },
        ),
    ]
}

/// The `emulate-robot --seed` of the certificate's robot `k` of cell `cell` (0-based, in
/// [`bar_cells`] order) for a run seeded `run_seed`.
pub fn robot_seed(run_seed: u64, cell: usize, k: usize) -> u64 {
    stream_robot_seed(CERTIFICATE_STREAM, run_seed, cell, k)
}

/// The certificate of `policy` on `sim` (its training robot) run as `deployment` says, with the
/// hand gait's mean run `hand_gait_m` (measured by the caller, in the window where the gait can
/// roll).
pub fn certify(
    sim: &SimConfig,
    policy: &MlpPolicy,
    settings: &CertificateConfig,
    deployment: &DeploymentConfig,
    run_seed: u64,
    hand_gait_m: f64,
) -> Result<Certificate, ParamError> {
    certify_runs(sim, policy, settings, deployment, run_seed, hand_gait_m).map(|(c, _)| c)
}

/// [`certify`], with the runs it judged ([`measure_runs`]' order).
pub fn certify_runs(
    sim: &SimConfig,
    policy: &MlpPolicy,
    settings: &CertificateConfig,
    deployment: &DeploymentConfig,
    run_seed: u64,
    hand_gait_m: f64,
) -> Result<(Certificate, Vec<RunRecord>), ParamError> {
    let runs = measure_runs(sim, policy, settings, deployment, run_seed, &BELT)?;
    let cells = bar_cells();
    let of_cell = |c: Option<usize>| -> Vec<f64> {
        runs.iter()
            .filter(|r| r.cell == c)
            .map(|r| r.distance_m)
            .collect()
    };
    let named: Vec<(&str, Vec<f64>)> = cells
        .iter()
        .enumerate()
        .map(|(c, (_, name, _))| (*name, of_cell(Some(c))))
        .collect();
    let how = format!("{}; {}", settings.describe(), deployment.describe());
    let mut certificate = Certificate::judge(&of_cell(None), hand_gait_m, &named, how);
    certificate.explain_low_runs(&runs);
    Ok((certificate, runs))
}

/// Every run of the certificate from `bases`, in a fixed order (nominal first, then cell by
/// cell, robot by robot, base by base, run by run).
pub fn measure_runs(
    sim: &SimConfig,
    policy: &MlpPolicy,
    settings: &CertificateConfig,
    deployment: &DeploymentConfig,
    run_seed: u64,
    bases: &[usize],
) -> Result<Vec<RunRecord>, ParamError> {
    let set = RobotSet::draw(
        sim,
        settings,
        deployment,
        run_seed,
        CERTIFICATE_STREAM,
        settings.robots_per_cell,
    )?;
    // The calibrations first, in parallel: each robot's is measured once for all its runs.
    (0..set.robots().len())
        .into_par_iter()
        .try_for_each(|i| set.deployment(i).map(|_| ()))?;
    let runs = settings.runs_per_robot;
    // The nominal robot gets two runs per base at least: its mean is every cell's yardstick.
    let jobs: Vec<(usize, usize, u64)> = (0..set.robots().len())
        .flat_map(|i| {
            let n = if i == 0 { runs.max(2) } else { runs };
            bases
                .iter()
                .flat_map(move |&b| (0..n as u64).map(move |r| (i, b, r)))
        })
        .collect();
    jobs.par_iter()
        .map(|&(i, base, r)| {
            let robot = &set.robots()[i];
            set.run_summary(policy, i, base, r).map(|s| RunRecord {
                cell: robot.cell,
                robot: robot.k,
                base,
                run: r,
                distance_m: s.distance_m,
                faces: s.transitions(),
                lateral_m: s.lateral_m,
            })
        })
        .collect()
}
