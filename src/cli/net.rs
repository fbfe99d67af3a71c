//! `join` (take part in a run on another host) and the hidden `bridge` (the run's own host
//! bridge, started by `up --listen`).

use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::PathBuf;
use tt4_shared::run::RunDir;

#[derive(Args)]
pub struct JoinArgs {
    /// The run's endpoint, as `up --listen` gave it: tcp/HOST:PORT.
    endpoint: String,
    /// Worker processes this host runs.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Join only the run with this id (`up --listen` prints it).
    #[arg(long)]
    run_id: Option<String>,
    /// Join only a run training the configuration of this hash (`up --listen` prints it).
    #[arg(long)]
    config_hash: Option<String>,
    /// The link's pre-shared key file (`tt4-cluster keygen FILE`), as given to `up --link-key`.
    #[arg(long)]
    link_key: Option<PathBuf>,
    /// Where this host keeps its manifest and logs (default: runs/join-<run id>-h<host>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
}

#[derive(Args)]
pub struct BridgeArgs {
    #[arg(long)]
    run_dir: PathBuf,
    #[arg(long)]
    listen: String,
    #[arg(long)]
    link_key: Option<PathBuf>,
}

pub fn join(a: JoinArgs) -> Result<()> {
    if a.workers == 0 || a.workers > 63 {
        bail!("--workers = {}: must be between 1 and 63", a.workers);
    }
    let run_id = match &a.run_id {
        Some(s) => Some(
            u64::from_str_radix(s.trim_start_matches("0x"), 16)
                .with_context(|| format!("--run-id = {s}: expected the hex id `up` printed"))?,
        ),
        None => None,
    };
    crate::net::join::join(crate::net::join::JoinOptions {
        endpoint: a.endpoint,
        workers: a.workers,
        run_id,
        config_hash: a.config_hash,
        key: a.link_key,
        run_dir: a.run_dir,
    })
}

pub fn bridge(a: BridgeArgs) -> Result<()> {
    crate::net::hub::run(&RunDir::new(a.run_dir), &a.listen, a.link_key.as_deref())
}
