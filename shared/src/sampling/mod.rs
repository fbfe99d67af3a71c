//! Sampling: everything that decides what one training rollout is, in one place, used by the
//! worker processes and by the in-process trainer alike — so that a sample is the same whichever
//! process draws it, and "identical results with any worker count" holds by construction.
//!
//! - [`conditions`]: start states (with warm-ups), initial local controllers, the per-step cost.
//! - [`noise`]: exploration noise correlated in time.
//! - [`rounds`]: the replacement-round driver (resampling conditions left short of valid rollouts).
//! - [`Sampler`] (here): the controller of each sample and the rollout itself — on a robot drawn
//!   from `[randomization]` when that is on —, seeded by (run seed, iteration, condition, sample).

pub mod conditions;
pub mod noise;
pub mod rounds;

pub use conditions::{initial_controller, start_state, step_cost, warmup_steps};
pub use noise::SmoothedNoise;
pub use rounds::{RoundRequest, SAMPLING_ROUNDS, min_valid_samples, sample_in_rounds};

use crate::config::TrainConfig;
use crate::controller::Controller;
use crate::controller::policy::{LinearGaussianController, PolicyController};
use crate::cost::StepCost;
use crate::linear_gaussian::LinearGaussian;
use crate::mlp::MlpPolicy;
use crate::obs::ObservationSpace;
use crate::params::ParamError;
use crate::rollout::{self, RandomizedSample, Rollout, RolloutOptions, SampleId};
use crate::sim::Simulator;
use crate::trajectory::TrajectoryBuffers;
use std::collections::HashMap;

/// A sample could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum SamplingError {
    #[error("condition {0} does not exist")]
    NoCondition(usize),
    #[error("condition {condition}: cannot start on base {base}: {source}")]
    Start {
        condition: usize,
        base: usize,
        #[source]
        source: ParamError,
    },
    #[error("the hand gait from condition {condition} blew up: {why}")]
    InitialGait { condition: usize, why: &'static str },
    #[error("condition {0} has no local controller for this iteration")]
    NoController(usize),
    #[error(
        "iteration {iteration}: conditions {short:?} have fewer than {need} valid rollouts after \
         {rounds} sampling rounds of {samples}"
    )]
    Short {
        iteration: usize,
        short: Vec<usize>,
        need: usize,
        rounds: usize,
        samples: usize,
    },
    #[error(transparent)]
    Config(#[from] ParamError),
}

/// What the samplers run for one iteration.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SamplingPlan {
    pub iteration: usize,
    /// Sample from the noisy global policy (after iteration 0, when `sample_on_policy`); otherwise
    /// from the local linear-Gaussian controllers.
    pub on_policy: bool,
    /// Completed iterations whose S-step produced the current policy (0 = untrained).
    pub policy_version: u64,
    /// Multiple of the policy's std added as exploration noise (policy source only).
    pub noise_scale: f64,
}

impl SamplingPlan {
    /// Whether this iteration's samples need the global policy: on-policy sampling, and after
    /// iteration 0 the warm-ups of "continue" conditions, which run it.
    pub fn needs_policy(&self) -> bool {
        self.on_policy || self.iteration > 0
    }
}

/// Draws the training samples of one run: holds the conditions' start states and runs each
/// sample's rollout. One per process; [`Self::prepare`] then [`Self::roll`] for each sample.
pub struct Sampler {
    config: TrainConfig,
    cost: StepCost,
    opts: RolloutOptions,
    /// Start states per (condition, policy version of its warm-up; None without warm-up).
    starts: HashMap<(usize, Option<u64>), Simulator>,
}

impl Sampler {
    pub fn new(config: &TrainConfig) -> Result<Self, SamplingError> {
        Ok(Self {
            cost: step_cost(config),
            opts: RolloutOptions {
                steps: config.horizon,
                obs_noise_std: config.obs_noise_std,
            },
            config: config.clone(),
            starts: HashMap::new(),
        })
    }

    pub fn config(&self) -> &TrainConfig {
        &self.config
    }
    pub fn observation_space(&self) -> &ObservationSpace {
        self.config.observation_space()
    }

    /// The key of condition `m`'s start state under `plan`: warm-ups after iteration 0 run the
    /// policy of `plan.policy_version`, so their start depends on it.
    fn start_key(&self, plan: &SamplingPlan, m: usize) -> (usize, Option<u64>) {
        let warm = plan.iteration > 0 && warmup_steps(&self.config, m) > 0;
        (m, warm.then_some(plan.policy_version))
    }

    /// Builds the start states `conditions` need under `plan` (in parallel), with `policy` the
    /// policy of `plan.policy_version`; forgets those of older policies.
    pub fn prepare(
        &mut self,
        plan: &SamplingPlan,
        policy: &MlpPolicy,
        conditions: &[usize],
    ) -> Result<(), SamplingError> {
        use rayon::prelude::*;
        self.starts
            .retain(|(_, version), _| version.is_none_or(|v| v == plan.policy_version));
        let missing: Vec<(usize, Option<u64>)> = conditions
            .iter()
            .map(|&m| self.start_key(plan, m))
            .filter(|k| !self.starts.contains_key(k))
            .collect();
        let warm_policy = (plan.iteration > 0).then_some(policy);
        let built = missing
            .par_iter()
            .map(|&(m, _)| start_state(&self.config, m, warm_policy))
            .collect::<Result<Vec<_>, _>>()?;
        self.starts.extend(missing.into_iter().zip(built));
        Ok(())
    }

    /// The controller of a sample of condition `m`: the noisy global policy (on-policy) or the
    /// condition's local controller, with exploration noise smoothed in time.
    pub fn controller(
        &self,
        plan: &SamplingPlan,
        m: usize,
        policy: &MlpPolicy,
        local: Option<&LinearGaussian>,
    ) -> Result<Box<dyn Controller>, SamplingError> {
        let a = self.config.noise_smoothing;
        Ok(if plan.on_policy {
            let c = PolicyController::with_noise(policy.clone(), plan.noise_scale);
            Box::new(SmoothedNoise::new(c, a))
        } else {
            let law = local.ok_or(SamplingError::NoController(m))?.clone();
            Box::new(SmoothedNoise::new(LinearGaussianController { law }, a))
        })
    }

    /// Sample `sample` of condition `m` under `plan`, written into `out` (T × dX, T × dU,
    /// T × dO, T), with the wall time its settle and rollout took. `prepare` must have built the
    /// condition's start.
    pub fn roll(
        &self,
        plan: &SamplingPlan,
        m: usize,
        sample: usize,
        controller: &mut dyn Controller,
        out: TrajectoryBuffers<'_>,
    ) -> RandomizedSample {
        let start = self
            .starts
            .get(&self.start_key(plan, m))
            .expect("Sampler::prepare builds every start state before its samples roll");
        let id = SampleId {
            run_seed: self.config.seed,
            iteration: plan.iteration as u64,
            condition: m as u64,
            sample: sample as u64,
        };
        // With `[randomization]` on, the sample runs a robot drawn from its own seed
        // (`SampleId::perturbation_seed`), so the draw too is independent of the worker count.
        let randomization = &self.config.randomization;
        let cost = &self.cost;
        let setting = Rollout::new(self.config.observation_space(), cost, self.opts).recording(out);
        rollout::sample_into_randomized(start, controller, setting, id, randomization)
    }
}
