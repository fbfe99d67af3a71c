//! The run directory: the one manifest every process of a training run reads to agree on the run
//! ([`RunManifest`] in `run.json`), and where each artefact lives.
//!
//! ```text
//! RUN_DIR/
//!   run.json              RunManifest: run id, IPC prefix, worker count, the resolved configuration
//!   checkpoint/           the learner's whole training state, rewritten atomically every iteration
//!   metrics.jsonl         one JSON line per iteration (append-only, crash-safe)
//!   policy.safetensors    the newest global policy
//!   restarts.json         worker restarts so far (written by the supervisor)
//!   results.{md,json}, *.png, rollout.gif   the final evaluation
//!   logs/                 one log file per process
//!   lock                  flock(2)ed while a supervisor or any process it started lives; holds its pid
//! ```

use crate::config::TrainConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What the processes of one run agree on: who they are (run id, IPC prefix), how many workers
/// share the sampling, and the whole training configuration. Every other number a process needs
/// (horizon, conditions, observation space, cost, simulator) is read from `config`, so no two
/// files can disagree.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunManifest {
    pub run_id: u64,
    /// iceoryx2 file prefix of the run's domain.
    pub ipc_prefix: String,
    /// Number of worker processes on this host.
    pub workers: usize,
    /// Id of this host's first worker: its workers are `first_worker_id .. first_worker_id +
    /// workers`. 0 on the host that runs the learner; a joined host's ids follow
    /// (`tt4-cluster join`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub first_worker_id: usize,
    /// The resolved training configuration (embedded defaults, then `--config`, then the flags).
    pub config: TrainConfig,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl RunManifest {
    /// The worker ids of this host.
    pub fn local_workers(&self) -> crate::assignment::Roster {
        crate::assignment::Roster::range(self.first_worker_id, self.workers)
    }

    /// The IPC sizes every process of the run derives identically from the manifest.
    pub fn ipc_config(&self) -> crate::ipc::IpcConfig {
        crate::ipc::IpcConfig {
            max_workers: self.workers.max(1),
            conditions: self.config.conditions.len(),
            ..Default::default()
        }
    }

    /// The run's iceoryx2 domain.
    pub fn domain(&self) -> Result<crate::ipc::RunDomain, crate::ipc::IpcError> {
        crate::ipc::RunDomain::from_prefix(&self.ipc_prefix)?
            .with_run_id(self.run_id)
            .with_ipc_config(self.ipc_config())
    }
}

/// One restart of a supervised process, as the supervisor records it in `restarts.json` and the
/// learner counts it in its metrics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Restart {
    /// `learner`, `worker-N` or `gateway`.
    pub role: String,
    pub pid: u32,
    pub why: String,
    /// Seconds since the supervisor started.
    pub after_s: f64,
}

/// Paths inside a run directory.
#[derive(Clone, Debug)]
pub struct RunDir(pub PathBuf);

impl RunDir {
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self(path.into())
    }
    pub fn path(&self) -> &Path {
        &self.0
    }
    pub fn manifest(&self) -> PathBuf {
        self.0.join("run.json")
    }
    pub fn checkpoint(&self) -> PathBuf {
        self.0.join("checkpoint")
    }
    pub fn metrics(&self) -> PathBuf {
        self.0.join("metrics.jsonl")
    }
    pub fn policy(&self) -> PathBuf {
        self.0.join("policy.safetensors")
    }
    /// The last iterate when `policy.safetensors` is the one selection chose.
    pub fn last_policy(&self) -> PathBuf {
        self.0.join("policy-last.safetensors")
    }
    /// Which iterate `policy.safetensors` is, and the validation figures it was chosen on.
    pub fn selection(&self) -> PathBuf {
        self.0.join("selection.json")
    }
    /// The global policy after iteration `k` (`policies/policy-KKK.safetensors`): every iterate
    /// is kept, so that one can be chosen, certified or studied after training.
    pub fn iterate_policy(&self, k: usize) -> PathBuf {
        self.0
            .join("policies")
            .join(format!("policy-{k:03}.safetensors"))
    }
    pub fn restarts(&self) -> PathBuf {
        self.0.join("restarts.json")
    }
    pub fn logs(&self) -> PathBuf {
        self.0.join("logs")
    }
    pub fn lock(&self) -> PathBuf {
        self.0.join("lock")
    }

    /// Reads `run.json`; errors name the file.
    pub fn read_manifest(&self) -> Result<RunManifest, String> {
        let path = self.manifest();
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
        let manifest: RunManifest =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        manifest
            .config
            .validate()
            .map_err(|e| format!("{}: config.{e}", path.display()))?;
        Ok(manifest)
    }

    /// Writes `run.json` atomically.
    pub fn write_manifest(&self, manifest: &RunManifest) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(manifest).map_err(std::io::Error::other)?;
        write_atomic(&self.manifest(), text.as_bytes())
    }

    /// The restarts recorded so far (none when `restarts.json` is missing or unreadable: it is
    /// a count for the metrics, not state).
    pub fn read_restarts(&self) -> Vec<Restart> {
        std::fs::read_to_string(self.restarts())
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default()
    }

    /// Writes `restarts.json` atomically.
    pub fn write_restarts(&self, restarts: &[Restart]) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(restarts).map_err(std::io::Error::other)?;
        write_atomic(&self.restarts(), text.as_bytes())
    }
}

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename, so a
/// reader sees the old file or the new one, never half of one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::other(format!("{}: no file name", path.display())))?;
    let mut tmp_name = name.to_os_string();
    tmp_name.push(format!(".tmp.{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
