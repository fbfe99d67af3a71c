//! `study`: the paper's comparisons (`obs`, `terrain`: [`crate::studies::comparison`]), one
//! policy on robots that are not its model (`robustness`: [`crate::studies::robustness`]) and one
//! configuration's seeds through it (`seeds`: [`crate::studies::seeds`]). This module holds
//! their flags.

use crate::studies::comparison::{self, Comparison, Settings, base_config};
use anyhow::Result;
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum StudyCommand {
    /// MDGPS with each observation space (Figs. 5–7).
    Obs(StudyArgs),
    /// PIGPS vs MDGPS on rough terrain (Fig. 9), or on the configuration's `[sim.sim.terrain]`
    /// kind when it is not flat.
    Terrain(StudyArgs),
    /// One trained policy on robots that are not its training model: latency, motor spread,
    /// asymmetry, rod masses, friction, alone and combined (`super::robustness`).
    Robustness(super::robustness::RobustnessArgs),
    /// One training configuration over seeds 0..K, each policy through the robustness study's
    /// cells (the sim-to-real bar's by default), in one table (`super::seeds`).
    Seeds(super::seeds::SeedsArgs),
}

#[derive(Args)]
pub struct StudyArgs {
    /// Seeds per variant (0..K).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Training iterations (default: the configuration's).
    #[arg(long)]
    iterations: Option<usize>,
    /// Only these variants (comma separated): observation spaces, or mdgps,pigps.
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Base training configuration (TOML).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seconds of the evaluation rollout from each base (the paper's figures: 5 s).
    #[arg(long, default_value_t = 5.0)]
    eval_seconds: f64,
    /// Seconds of a second, long evaluation from each base, reported in its own column (the
    /// headline's 60 s: a policy that starts well can still turn or stall later); 0 skips it.
    #[arg(long, default_value_t = 60.0)]
    long_eval_seconds: f64,
    /// Output directory.
    #[arg(long, default_value = "study")]
    out: PathBuf,
    /// Keep the variants already in `<out>/study-<kind>.json` whose training configuration,
    /// seeds and evaluation match; train only the rest. Results are written after every variant,
    /// so an interrupted study resumes where it stopped.
    #[arg(long)]
    resume: bool,
}

pub fn study(cmd: StudyCommand) -> Result<()> {
    let (comparison, a) = match cmd {
        StudyCommand::Obs(a) => (Comparison::Obs, a),
        StudyCommand::Terrain(a) => (Comparison::Terrain, a),
        StudyCommand::Robustness(a) => return super::robustness::study(a),
        StudyCommand::Seeds(a) => return super::seeds::study(a),
    };
    let base = base_config(a.config.as_deref(), a.iterations)?;
    let settings = Settings {
        seeds: a.seeds,
        only: a.only,
        eval_seconds: a.eval_seconds,
        long_eval_seconds: a.long_eval_seconds,
        out: a.out,
        resume: a.resume,
    };
    comparison::study(comparison, &base, &settings)
}
