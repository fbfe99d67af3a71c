//! The hidden subcommands the supervisor starts: `learner` and `worker`.

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use std::time::Duration;
use tt4_shared::run::RunDir;
use tt4_shared::supervision::supervisor_gone;

#[derive(Args)]
pub struct LearnerArgs {
    #[arg(long)]
    run_dir: PathBuf,
    #[arg(long)]
    resume: bool,
    #[arg(long, default_value_t = 600)]
    iteration_timeout_s: u64,
    #[arg(long, default_value_t = 0)]
    wait_for_workers: usize,
}

#[derive(Args)]
pub struct WorkerArgs {
    #[arg(long)]
    run_dir: PathBuf,
    #[arg(long)]
    worker_id: usize,
}

pub fn learner(a: LearnerArgs) -> Result<()> {
    let run_dir = RunDir::new(a.run_dir);
    adopt_run_config(&run_dir);
    let result = tt4_learner::process::run(
        &run_dir,
        a.resume,
        Duration::from_secs(a.iteration_timeout_s),
        a.wait_for_workers,
    );
    release_if_orphaned(&run_dir);
    result
}

pub fn worker(a: WorkerArgs) -> Result<()> {
    let run_dir = RunDir::new(a.run_dir);
    adopt_run_config(&run_dir);
    let result = tt4_workers::worker::run(&run_dir, a.worker_id);
    release_if_orphaned(&run_dir);
    result
}

/// Before any iceoryx2 use: the run's iceoryx2 configuration becomes the process's global one, so
/// the cleanups of dead nodes (by iceoryx2 when creating a node, and [`release_if_orphaned`])
/// find even a node that was killed while being created.
fn adopt_run_config(run_dir: &RunDir) {
    if let Some(domain) = run_dir.read_manifest().ok().and_then(|m| m.domain().ok()) {
        domain.make_process_global();
    }
}

/// After this process's node is gone: if the supervisor died, nobody else will clean the run's
/// shared memory, so each orphan removes what dead nodes left, and the last one out also the
/// per-prefix node counter. With the supervisor alive, it cleans up at the end of `up`.
fn release_if_orphaned(run_dir: &RunDir) {
    if !supervisor_gone() {
        return;
    }
    let Some(domain) = run_dir.read_manifest().ok().and_then(|m| m.domain().ok()) else {
        return;
    };
    domain.clean_stale_nodes();
    // SAFETY: no process creates nodes of this run concurrently: the supervisor is dead, so it
    // starts no child, and a new `up --resume` cannot start while this process still holds the
    // run lock it inherited. While a sibling is alive, nothing is removed.
    unsafe {
        domain.remove_leftover_files();
        domain.remove_node_counter();
    }
}
