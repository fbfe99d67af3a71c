//! `study seeds`'s flags: one training configuration over seeds 0..K, each policy through the
//! robustness study ([`crate::studies::seeds`]).

use crate::studies::comparison::base_config;
use crate::studies::{robustness, seeds};
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct SeedsArgs {
    /// Seeds 0..K.
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Training configuration (TOML; default: the embedded defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Training iterations (default: the configuration's).
    #[arg(long)]
    iterations: Option<usize>,
    /// Robots drawn per robustness cell.
    #[arg(long, default_value_t = 5)]
    draws: usize,
    /// Seconds of each robustness rollout.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// The policies' run-time noise, as `study robustness --action-noise` (0: their mean).
    #[arg(long, default_value_t = 0.0)]
    action_noise: f64,
    #[command(flatten)]
    calibration: super::robustness::CalibrationFlags,
    /// Robustness cells by key, as `study robustness --cells` (default: the bar's).
    #[arg(long, value_delimiter = ',', default_value = "bar")]
    cells: Vec<String>,
    /// Output directory.
    #[arg(long, default_value = "study-seeds")]
    out: PathBuf,
    /// Keep the seeds (and cells) already done for this configuration.
    #[arg(long)]
    resume: bool,
}

pub fn study(a: SeedsArgs) -> Result<()> {
    let base = base_config(a.config.as_deref(), a.iterations)?;
    let settings = seeds::Settings {
        seeds: a.seeds,
        robustness: robustness::Settings {
            draws: a.draws,
            seconds: a.seconds,
            seed: 0,
            action_noise: a.action_noise,
            calibration: a.calibration.settings(),
            out: a.out,
            resume: a.resume,
            cells: a.cells,
        },
    };
    seeds::study(&base, &settings)
}
