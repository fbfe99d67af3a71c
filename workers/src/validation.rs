//! A worker's validation runs: the policy versions the learner asked it to run on the validation
//! set ([`tt4_shared::certificate::validation`]), queued and run one run at a time whenever no
//! rollout is waiting, so validation fills the time the learner computes and never holds up a
//! sampling round. Each run's seed depends on the run alone, never on this worker: any worker
//! (a restarted one, or another the learner deals it to) makes the same run.

use anyhow::Result;
use std::collections::{HashSet, VecDeque};
use tracing::warn;
use tt4_shared::assignment::Roster;
use tt4_shared::certificate::ValidationSet;
use tt4_shared::config::TrainConfig;
use tt4_shared::ipc::{ValidationRun, ValidationRunPublisher};
use tt4_shared::mlp::MlpPolicy;

/// One policy version's runs still owed by this worker.
struct Owed {
    version: u64,
    policy: MlpPolicy,
    jobs: VecDeque<usize>,
}

/// The validation set (its robots' calibrations measured when first needed) and the queue.
pub struct Validation {
    set: Option<ValidationSet>,
    worker_id: usize,
    owed: VecDeque<Owed>,
    /// (version, roster) pairs owed so far: the rounds of one iteration repeat the request.
    asked: HashSet<(u64, u64)>,
}

impl Validation {
    /// The run's validation set; none when `[validation]` is off.
    pub fn new(config: &TrainConfig, worker_id: usize) -> Result<Self> {
        let set = config
            .validation
            .is_on()
            .then(|| {
                ValidationSet::new(
                    &config.sim,
                    &config.validation,
                    &config.certificate,
                    &config.deployment,
                    config.seed,
                )
            })
            .transpose()?;
        Ok(Self {
            set,
            worker_id,
            owed: VecDeque::new(),
            asked: HashSet::new(),
        })
    }

    /// Runs are owed.
    pub fn is_busy(&self) -> bool {
        !self.owed.is_empty()
    }

    /// Owes this worker's share (over `roster`) of `policy`'s runs, `version`. A request seen
    /// before is not owed twice unless `again` (the learner asks again for runs it lacks).
    pub fn owe(&mut self, version: u64, policy: &MlpPolicy, roster: Roster, again: bool) {
        let Some(set) = &self.set else { return };
        let share = roster.share(self.worker_id, set.jobs().len());
        let new = self.asked.insert((version, roster.0));
        if share.is_empty() || !(new || again) || self.owed.iter().any(|o| o.version == version) {
            return;
        }
        self.owed.push_back(Owed {
            version,
            policy: policy.clone(),
            jobs: share.into(),
        });
    }

    /// Makes the oldest owed run and sends it.
    pub fn run_one(&mut self, out: &ValidationRunPublisher) -> Result<()> {
        let (Some(set), Some(owed)) = (&self.set, self.owed.front_mut()) else {
            return Ok(());
        };
        let Some(job) = owed.jobs.pop_front() else {
            self.owed.pop_front();
            return Ok(());
        };
        let started = std::time::Instant::now();
        let (distance_m, failed) = match set.run(&owed.policy, job) {
            Ok(d) => (d, 0),
            Err(e) => {
                warn!(version = owed.version, job, "validation run failed: {e}");
                (0.0, 1)
            }
        };
        out.send(&ValidationRun {
            version: owed.version,
            distance_m,
            run_ns: u64::try_from(started.elapsed().as_nanos()).unwrap_or(u64::MAX),
            job: job as u32,
            worker_id: self.worker_id as u32,
            failed,
            reserved: 0,
        })?;
        if owed.jobs.is_empty() {
            self.owed.pop_front();
        }
        Ok(())
    }
}
