//! `metrics.jsonl`: one line per iteration, written by the learner process and read by the
//! supervisor (progress), `up`'s results and the studies — one type for writer and readers.
//!
//! Crash safety: the line of iteration k is appended (and synced) before the checkpoint of
//! iteration k is committed, so a log never misses an iteration its checkpoint holds. A learner
//! killed between the two leaves a line the checkpoint does not hold yet; [`MetricsLog::resume`]
//! drops it, and the resumed run, which repeats the iteration bit for bit, writes it again.

use crate::mdgps::IterationReport;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// What the learner appends to `metrics.jsonl` each iteration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricsLine {
    pub iteration: usize,
    /// Wall time of the run so far (s), summed over its resumed parts.
    pub wall_s: f64,
    pub iteration_s: f64,
    pub sampling_s: f64,
    pub learner_s: f64,
    /// Control steps simulated so far in the run.
    pub env_steps: u64,
    pub rollouts_rejected: usize,
    pub worker_restarts: usize,
    /// Mean CoM travel along the heading over one rollout of T steps (m), from the samples.
    pub mean_sample_distance_m: f64,
    /// Joined hosts lost so far in the run (disconnected or killed; `up --listen`).
    #[serde(default)]
    pub hosts_lost: usize,
    /// Rollouts of this iteration that a lost host owed, dealt again to the remaining workers.
    #[serde(default)]
    pub rollouts_reassigned: usize,
    pub report: IterationReport,
    /// Where this iteration's wall time went, the workers' side included (absent from logs
    /// written before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget: Option<IterationBudget>,
    /// The validation figures of the policy this iteration sampled (the policy after the
    /// iteration before; [`crate::validation`]), when it was validated. Not a training figure:
    /// training is the same with validation on or off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<tt4_shared::certificate::ValidationSummary>,
    /// On the last line only: the certificate of the policy the run hands over, set by `up`
    /// once it has measured it ([`certify_last`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub certificate: Option<tt4_shared::certificate::Certificate>,
}

/// Where one iteration's wall time went (s), over the interval from the previous iteration's
/// line to this one's: the learner's side (the checkpoint that opens it, then `sampling_s`,
/// then its steps, in [`IterationReport::seconds`]) and the workers', each summed over the
/// workers. Wall times, so not part of the deterministic results.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationBudget {
    /// The interval: `checkpoint_s` + the line's `iteration_s`.
    pub interval_s: f64,
    /// Writing the previous iteration's checkpoint and policies (0 first in a run or a resume).
    pub checkpoint_s: f64,
    /// The workers the iteration's samples were dealt over.
    pub workers: usize,
    /// Building start states: a base's settle, the warm-ups of "continue" conditions.
    pub warmup_s: f64,
    /// Re-settling each sample's drawn robot.
    pub settle_s: f64,
    /// The samples' rollouts.
    pub rollout_s: f64,
    /// Runs of the validation set.
    pub validation_s: f64,
    /// `workers` × `interval_s` less the four above: workers waiting for the learner, for
    /// their inputs, or between samples.
    pub idle_s: f64,
}

impl IterationBudget {
    /// Adds the work a sample's header reports.
    pub fn add_sample(&mut self, h: &tt4_shared::ipc::TrajectoryHeader) {
        let s = |ns: u64| ns as f64 * 1e-9;
        self.warmup_s += s(h.warmup_ns);
        self.settle_s += s(h.settle_ns);
        self.rollout_s += s(h.rollout_ns);
    }

    /// Closes the budget over an interval of `interval_s`.
    pub fn close(mut self, interval_s: f64) -> Self {
        self.interval_s = interval_s;
        let busy = self.warmup_s + self.settle_s + self.rollout_s + self.validation_s;
        self.idle_s = (self.workers as f64 * interval_s - busy).max(0.0);
        self
    }
}

/// Reads every line of a metrics file; an unreadable line is an error naming file and line.
pub fn read(path: &Path) -> Result<Vec<MetricsLine>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("{}: cannot read", path.display())),
    };
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).with_context(|| format!("{}: line {}", path.display(), i + 1))
        })
        .collect()
}

/// Sets the certificate of the run's last line (the log rewritten atomically; every other line
/// as it was). An empty log is left alone.
pub fn certify_last(path: &Path, certificate: &tt4_shared::certificate::Certificate) -> Result<()> {
    let mut lines = read(path)?;
    let Some(last) = lines.last_mut() else {
        return Ok(());
    };
    last.certificate = Some(certificate.clone());
    rewrite(path, &lines).with_context(|| format!("{}: cannot write", path.display()))
}

/// Replaces the log with `lines`, atomically.
fn rewrite<'a>(path: &Path, lines: impl IntoIterator<Item = &'a MetricsLine>) -> Result<()> {
    let mut text = String::new();
    for l in lines {
        text.push_str(&serde_json::to_string(l)?);
        text.push('\n');
    }
    Ok(tt4_shared::run::write_atomic(path, text.as_bytes())?)
}

/// The learner's handle on `metrics.jsonl`.
pub struct MetricsLog {
    path: PathBuf,
    /// Wall time of the run's earlier parts (s), carried across resumes.
    pub wall_offset_s: f64,
    /// Control steps simulated in the run's earlier parts.
    pub env_steps_offset: u64,
}

impl MetricsLog {
    /// A fresh run's log (created on the first append).
    pub fn new(path: PathBuf) -> Self {
        Self {
            path,
            wall_offset_s: 0.0,
            env_steps_offset: 0,
        }
    }

    /// The log of a run resumed at `iteration` (iterations completed by its checkpoint): keeps
    /// the lines of iterations 0..iteration, rewritten atomically if a later one was left behind,
    /// and continues the wall clock from the last kept line.
    pub fn resume(path: PathBuf, iteration: usize) -> Result<Self> {
        let lines = read(&path)?;
        let kept: Vec<&MetricsLine> = lines.iter().filter(|l| l.iteration < iteration).collect();
        if kept.len() != lines.len() {
            rewrite(&path, kept.iter().copied())
                .with_context(|| format!("{}: cannot repair", path.display()))?;
        }
        Ok(Self {
            wall_offset_s: kept.last().map_or(0.0, |l| l.wall_s),
            env_steps_offset: kept.last().map_or(0, |l| l.env_steps),
            path,
        })
    }

    /// Appends `line` and syncs it; returns the line's JSON text.
    pub fn append(&self, line: &MetricsLine) -> Result<String> {
        let text = serde_json::to_string(line)?;
        let mut f = std::fs::File::options()
            .create(true)
            .append(true)
            .open(&self.path)
            .with_context(|| format!("{}: cannot append", self.path.display()))?;
        writeln!(f, "{text}")?;
        f.sync_data()?;
        Ok(text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tt4_shared::ipc::TrajectoryHeader;

    #[test]
    fn the_budget_sums_the_samples_work_and_idle_is_the_rest_of_the_workers_time() {
        let mut budget = IterationBudget {
            workers: 2,
            checkpoint_s: 0.5,
            validation_s: 1.0,
            ..IterationBudget::default()
        };
        let mut h = TrajectoryHeader::default();
        h.set_work(
            std::time::Duration::from_millis(250),
            std::time::Duration::from_millis(500),
            std::time::Duration::from_secs(2),
        );
        budget.add_sample(&h);
        budget.add_sample(&h);
        let b = budget.close(4.0);
        assert_eq!((b.warmup_s, b.settle_s, b.rollout_s), (0.5, 1.0, 4.0));
        assert_eq!(b.interval_s, 4.0);
        assert!((b.idle_s - (8.0 - 6.5)).abs() < 1e-12, "{b:?}");
        // More work reported than the workers had time for (a run begun before the interval)
        // leaves no negative idle time.
        assert_eq!(budget.close(1.0).idle_s, 0.0);
    }
}
