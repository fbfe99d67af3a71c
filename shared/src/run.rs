//! The run directory: what every process of one training run reads to agree on the run (its
//! [`RunSpec`] in `run.json`) and where each artefact lives.
//!
//! ```text
//! RUN_DIR/
//!   config.toml           the resolved training configuration (embedded defaults + overrides)
//!   run.json              RunSpec: IPC prefix, sizes, seeds, observation space, simulator
//!   checkpoint/           the learner's whole training state, rewritten atomically every iteration
//!   metrics.jsonl         one JSON line per iteration (append-only, crash-safe)
//!   policy.safetensors    the newest global policy
//!   restarts.json         worker restarts so far (written by the supervisor)
//!   results.{md,json}, *.png   the final evaluation
//!   logs/                 one log file per process
//!   lock                  flock(2)ed while a supervisor or any process it started lives; holds its pid
//! ```

use crate::cost::CostParams;
use crate::params::SimConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What the processes of one run agree on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    /// iceoryx2 file prefix of the run's domain.
    pub ipc_prefix: String,
    pub run_id: u64,
    /// Number of worker processes.
    pub workers: usize,
    /// The run seed every rollout seed derives from.
    pub seed: u64,
    /// Control steps per rollout (T).
    pub horizon: usize,
    /// Rollouts per condition per iteration (N).
    pub samples_per_condition: usize,
    /// Base face of each condition.
    pub conditions: Vec<usize>,
    pub obs_space: String,
    pub hidden: Vec<usize>,
    /// Standard deviation of sensor noise added to observations during sampling.
    pub obs_noise_std: f64,
    /// On-policy samples act with this many policy standard deviations of noise.
    pub policy_noise_scale: f64,
    pub cost: CostParams,
    pub sim: SimConfig,
}

impl RunSpec {
    /// The IPC sizes every process of the run derives identically from the spec. The learner
    /// holds a whole iteration (M · N trajectories) in place in shared memory.
    pub fn ipc_config(&self) -> crate::ipc::IpcConfig {
        crate::ipc::IpcConfig {
            max_workers: self.workers.max(1),
            conditions: self.conditions.len(),
            trajectories_held: self.conditions.len() * self.samples_per_condition + 4,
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
    pub fn spec(&self) -> PathBuf {
        self.0.join("run.json")
    }
    pub fn config(&self) -> PathBuf {
        self.0.join("config.toml")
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
    pub fn read_spec(&self) -> Result<RunSpec, String> {
        let path = self.spec();
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Writes `run.json` atomically.
    pub fn write_spec(&self, spec: &RunSpec) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(spec).map_err(std::io::Error::other)?;
        write_atomic(&self.spec(), text.as_bytes())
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
