//! Sampling and training in one process: every condition's rollouts run with rayon through the
//! same [`Sampler`] the worker processes use, invalid rollouts are dropped and counted (with the
//! same replacement rounds as the cluster), the rest are copied into their condition's
//! [`SampleStore`] as the cluster's learner copies them out of shared memory, and
//! [`Mdgps::iterate`] learns from the stores. Used by
//! unit tests, tuning (`examples/train.rs`) and `tt4-cluster study`; the multiprocess cluster runs
//! the same iteration on samples gathered over shared memory.

use crate::mdgps::{IterationReport, Mdgps};
use crate::samples::SampleStore;
use anyhow::Result;
use rayon::prelude::*;
use serde::Serialize;
use tt4_shared::config::TrainConfig;
use tt4_shared::rollout::RolloutSummary;
use tt4_shared::sampling::{self, SamplingError};
use tt4_shared::trajectory::Trajectory;

/// One iteration as seen in-process: the learner's report and what the rollouts did.
#[derive(Clone, Debug, Serialize)]
pub struct IterationSummary {
    pub report: IterationReport,
    /// Mean CoM displacement along the heading of the iteration's valid rollouts, per condition (m).
    pub distance_m: Vec<f64>,
}

/// The outcome of [`train_in_process`].
pub struct TrainResult {
    pub iterations: Vec<IterationSummary>,
    /// The learner after the last iteration (policy, local controllers, …).
    pub learner: Mdgps,
}

/// Draws every sample of one iteration for a learner's sampling plan, in parallel.
pub struct Sampler {
    inner: sampling::Sampler,
}

/// The samples of one iteration: `valid[m]` holds condition m's valid trajectories, as
/// [`Mdgps::iterate`] takes them.
pub struct IterationSamples {
    pub valid: Vec<SampleStore>,
    pub rejected: usize,
    pub distance_m: Vec<f64>,
}

impl Sampler {
    pub fn new(config: &TrainConfig) -> Result<Self> {
        Ok(Self {
            inner: sampling::Sampler::new(config)?,
        })
    }

    /// Runs `samples_per_condition` rollouts of every condition with the plan's controller,
    /// seeded by (run seed, iteration, condition, sample), all in parallel; then replacement
    /// rounds for conditions left with too few valid rollouts ([`sampling::rounds`]).
    pub fn sample(&mut self, learner: &Mdgps) -> Result<IterationSamples> {
        let config = learner.config();
        let plan = learner.sampling_plan();
        let m_ = config.conditions.len();
        let all: Vec<usize> = (0..m_).collect();
        self.inner.prepare(&plan, learner.policy(), &all)?;
        let mut valid: Vec<SampleStore> = (0..m_).map(|_| learner.sample_store()).collect();
        let mut distance = vec![0.0; m_];
        let mut rejected = 0;
        let need = learner.min_valid_samples();
        let n = config.samples_per_condition;
        sampling::sample_in_rounds::<anyhow::Error>(plan.iteration, m_, n, need, |req| {
            let jobs: Vec<(usize, usize)> = req
                .conditions
                .iter()
                .flat_map(|&m| req.samples.clone().map(move |i| (m, i)))
                .collect();
            for (m, traj, summary) in self.roll(learner, jobs)? {
                if summary.invalid.is_some() {
                    rejected += 1;
                    continue;
                }
                distance[m] += summary.distance_m;
                valid[m].push(&traj)?;
            }
            Ok(valid.iter().map(SampleStore::len).collect())
        })?;
        for (d, v) in distance.iter_mut().zip(&valid) {
            *d /= v.len().max(1) as f64;
        }
        Ok(IterationSamples {
            valid,
            rejected,
            distance_m: distance,
        })
    }

    /// The rollouts (condition, sample index) of `jobs` with the plan's controller, in parallel,
    /// returned in the order of `jobs`.
    fn roll(
        &self,
        learner: &Mdgps,
        jobs: Vec<(usize, usize)>,
    ) -> Result<Vec<(usize, Trajectory, RolloutSummary)>, SamplingError> {
        let plan = learner.sampling_plan();
        let (horizon, dim_o) = (
            learner.config().horizon,
            self.inner.observation_space().dim(),
        );
        jobs.into_par_iter()
            .map(|(m, i)| {
                let local = (!plan.on_policy).then(|| learner.local_controller(m));
                let mut controller = self.inner.controller(&plan, m, learner.policy(), local)?;
                let mut traj = Trajectory::zeros(horizon, dim_o);
                let rolled = self
                    .inner
                    .roll(&plan, m, i, controller.as_mut(), traj.buffers());
                Ok((m, traj, rolled.summary))
            })
            .collect()
    }
}

/// Trains a fresh learner for `config.iterations` iterations, calling `on_iteration` after each.
pub fn train_in_process(
    config: &TrainConfig,
    on_iteration: impl FnMut(&IterationSummary, &Mdgps) -> Result<()>,
) -> Result<TrainResult> {
    continue_in_process(Mdgps::new(config)?, on_iteration)
}

/// Continues `learner` (e.g. loaded from a checkpoint) up to its configuration's iteration count.
pub fn continue_in_process(
    mut learner: Mdgps,
    mut on_iteration: impl FnMut(&IterationSummary, &Mdgps) -> Result<()>,
) -> Result<TrainResult> {
    let mut sampler = Sampler::new(learner.config())?;
    let mut iterations = Vec::new();
    while learner.iteration() < learner.config().iterations {
        let samples = sampler.sample(&learner)?;
        let report = learner.iterate(&samples.valid, samples.rejected)?;
        let summary = IterationSummary {
            report,
            distance_m: samples.distance_m,
        };
        on_iteration(&summary, &learner)?;
        iterations.push(summary);
    }
    Ok(TrainResult {
        iterations,
        learner,
    })
}

#[cfg(test)]
pub(crate) mod tests;
