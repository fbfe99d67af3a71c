//! The hidden subcommands the supervisor starts: `learner` and `worker`.

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use std::time::Duration;
use tt4_shared::run::RunDir;

#[derive(Args)]
pub struct LearnerArgs {
    #[arg(long)]
    run_dir: PathBuf,
    #[arg(long)]
    resume: bool,
    #[arg(long, default_value_t = 600)]
    iteration_timeout_s: u64,
}

#[derive(Args)]
pub struct WorkerArgs {
    #[arg(long)]
    run_dir: PathBuf,
    #[arg(long)]
    worker_id: usize,
}

pub fn learner(a: LearnerArgs) -> Result<()> {
    tt4_learner::process::run(
        &RunDir::new(a.run_dir),
        a.resume,
        Duration::from_secs(a.iteration_timeout_s),
    )
}

pub fn worker(a: WorkerArgs) -> Result<()> {
    tt4_workers::worker::run(&RunDir::new(a.run_dir), a.worker_id)
}
