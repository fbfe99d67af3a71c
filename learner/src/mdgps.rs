//! One MDGPS / PIGPS iteration, top to bottom, as the paper's Algorithm 1 (cbfinn/gps
//! `AlgorithmMDGPS.iteration`; docs/algorithm.md, "Iteration" and "PIGPS iteration"):
//!
//! 1. evaluate the cost of the samples and its quadratic model, per condition (with
//!    `c_step.worst_fraction` < 1, also of the costliest samples, which steps 2–6 then plan for);
//! 2. fit the dynamics (MDGPS): GMM prior over the recent samples of all conditions, then one
//!    linear-Gaussian fit per condition;
//! 3. iteration 0 only: an S-step onto the initial local controllers, so that the global policy
//!    "catches up" before it is linearised;
//! 4. linearise the global policy around each condition's samples (MDGPS; PIGPS takes its
//!    feedback gains from it, see [`Pi2Feedback`]);
//! 5. adjust ε from the predicted and actual improvement of the last iteration (MDGPS, after
//!    iteration 0; the reference does this before the C-step so the new ε is used at once);
//! 6. C-step per condition, in parallel: KL-constrained LQG against the linearised policy (MDGPS)
//!    or PI² on the sample costs (PIGPS);
//! 7. S-step: train the global policy on the new local controllers at the samples' states (PIGPS:
//!    on its own mean moved by the PI² update, see [`Pi2Feedback`]).
//!
//! Decisions:
//! - **Initial local controllers**: K = 0, k_t = the actions of an open-loop gait from that base
//!   (by default the hand-engineered punctuated-rolling gait run once for T steps), Σ = init_var·I.
//!   This is the counterpart of Zhang et al.'s `init_superball` (hand-designed open-loop gaits).
//!   Warm-up conditions ("continue from the previous state") start after the gait's warm-up, or
//!   after the current policy's (see [`tt4_shared::sampling::start_state`]).
//! - **Priors are refitted from scratch every iteration** (the reference warm-starts its GMMs): the
//!   dynamics prior on the stored window of the last `max_samples` trajectories per condition, the
//!   policy prior on the current samples ('replace' mode), each seeded from (run seed, iteration).
//!   The training state is then exactly what [`crate::checkpoint`] saves — no hidden GMM or RNG
//!   state — and a resumed run repeats an uninterrupted one bit for bit.
//! - **One policy prior for all conditions**, like the dynamics prior: a GMM over [x; π(x)] of
//!   every condition's current samples (the reference keeps one per condition). With 15 samples
//!   per condition a per-condition GMM has 750 points for a 120-d mixture; pooled over the default
//!   12 conditions the prior keeps the last `policy_prior.max_samples` = 100 trajectories (5000
//!   points).
//! - A GMM prior is skipped while its NIW pseudo-count n0 = (points − 2 − D)/points
//!   (docs/algorithm.md, "GMM and NIW prior"), negative below D + 2 points, would leave the fit
//!   less than one sample's worth (N + n0 < 1) and can make the posterior covariance indefinite.
//! - Every random draw (network init, GMM seeds, S-step shuffles) derives from the run seed and the
//!   iteration; the S-step's Adam state lives within one S-step, as in `sstep`.

mod steps;

use crate::c_step::{self, CStepProblem, StepAdjustCosts};
use crate::dynamics::{LinearDynamics, SampleWindow};
use crate::pi2::{Pi2Problem, pi2_update_conditions};
use crate::samples::SampleStore;
use anyhow::{Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use steps::{ConditionBatch, PolicyShift, SEED_POLICY_INIT};
use tt4_shared::config::{Algorithm, Pi2Feedback, TrainConfig};
use tt4_shared::linear_gaussian::LinearGaussian;
use tt4_shared::mlp::{MlpPolicy, RobotProfile};
use tt4_shared::obs::ObservationSpace;
use tt4_shared::seed::rollout_seed;
use tt4_shared::state::ACTION_DIM as DU;

pub use crate::cost_expansion::TrainingCost;
/// The sampling side of an iteration lives in [`tt4_shared::sampling`], shared with the workers.
pub use tt4_shared::sampling::{SAMPLING_ROUNDS, SamplingPlan, initial_controller};

/// What one iteration did. Costs are the mean over samples of Σ_t l_t.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IterationReport {
    pub iteration: usize,
    /// The samples came from the global policy (else from the local controllers).
    pub on_policy: bool,
    pub cost: Vec<f64>,
    pub mean_cost: f64,
    /// KL(new local ‖ linearised policy) per condition (MDGPS only).
    pub kl: Vec<Option<f64>>,
    /// η of the C-step (MDGPS) or the mean PI² temperature (PIGPS), per condition.
    pub eta: Vec<f64>,
    pub step_mult: Vec<f64>,
    pub c_step_converged: Vec<bool>,
    /// Conditions whose LQG C-step found no positive-definite solution even at the largest η and
    /// kept the linearised policy as their local controller this iteration (a zero step).
    pub c_step_failed: Vec<bool>,
    /// Weighted S-step loss of the last S-step, before and after training.
    pub s_step_loss_start: f64,
    pub s_step_loss: f64,
    pub samples_used: usize,
    pub samples_rejected: usize,
    /// Wall time (s) of each step; not part of the deterministic results.
    pub seconds: StepSeconds,
}

/// Wall time of the steps of one iteration (s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepSeconds {
    pub cost: f64,
    pub dynamics: f64,
    pub policy_fit: f64,
    pub c_step: f64,
    pub s_step: f64,
}

/// The averaged costs of the last iteration that the ε rule compares against (docs/algorithm.md,
/// "ε adjustment").
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepMemory {
    pub prev_laplace: f64,
    pub prev_predicted: f64,
    pub prev_mc: f64,
}

/// The learner's whole training state; [`crate::checkpoint`] saves and restores every field.
pub struct Mdgps {
    pub(crate) config: TrainConfig,
    pub(crate) cost: TrainingCost,
    pub(crate) iteration: usize,
    pub(crate) policy: MlpPolicy,
    pub(crate) local: Vec<LinearGaussian>,
    pub(crate) eta: Vec<f64>,
    pub(crate) step_mult: Vec<f64>,
    pub(crate) memory: Option<StepMemory>,
    /// The last `dynamics.prior.max_samples` trajectories of each condition, which the dynamics
    /// prior is fitted to.
    pub(crate) window: SampleWindow,
}

/// The new local controllers of a C-step, with its KL (MDGPS) and convergence per condition.
#[derive(Default)]
struct CStepOutcome {
    controllers: Vec<LinearGaussian>,
    kl: Vec<Option<f64>>,
    converged: Vec<bool>,
    failed: Vec<bool>,
    /// PIGPS: per condition, the PI² shift Σ_j w_jt (u_jt − π(o_jt)) of the policy's mean.
    shift: Option<Vec<PolicyShift>>,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Runs `f`, adding its wall time (s) to `acc`.
fn timed<R>(acc: &mut f64, f: impl FnOnce() -> R) -> R {
    let start = Instant::now();
    let r = f();
    *acc += start.elapsed().as_secs_f64();
    r
}

impl Mdgps {
    /// A fresh learner: initial local controllers, an untrained policy, η = step_mult = 1.
    pub fn new(config: &TrainConfig) -> Result<Self> {
        config.validate()?;
        let obs = config.observation_space();
        let m = config.conditions.len();
        let local = (0..m)
            .into_par_iter()
            .map(|c| initial_controller(config, c))
            .collect::<Result<Vec<_>, _>>()?;
        let seed = rollout_seed(config.seed ^ SEED_POLICY_INIT, 0, 0, 0);
        let mut policy = MlpPolicy::new(obs.clone(), &config.hidden, DU, seed);
        policy.profile = Some(RobotProfile::of(&config.sim, &config.deployment));
        Ok(Self {
            cost: TrainingCost::new(config),
            config: config.clone(),
            iteration: 0,
            policy,
            local,
            eta: vec![1.0; m],
            step_mult: vec![1.0; m],
            memory: None,
            window: SampleWindow::new(m, config.dynamics.prior.max_samples),
        })
    }

    pub fn config(&self) -> &TrainConfig {
        &self.config
    }
    pub fn observation_space(&self) -> &ObservationSpace {
        self.config.observation_space()
    }
    /// Iterations completed.
    pub fn iteration(&self) -> usize {
        self.iteration
    }
    /// Dimension of the planning state x̃ of the dynamics, the policy linearisation and the
    /// local controllers (`dynamics.previous_command`, [`crate::samples`]).
    pub fn plan_dim(&self) -> usize {
        self.config.dynamics.plan_dim()
    }

    /// An empty sample store laid out for this learner's planning state.
    pub fn sample_store(&self) -> SampleStore {
        SampleStore::new(self.config.horizon, self.observation_space().dim())
            .planning(&self.config.dynamics)
    }

    pub fn local_controller(&self, m: usize) -> &LinearGaussian {
        &self.local[m]
    }
    pub fn policy(&self) -> &MlpPolicy {
        &self.policy
    }

    /// The policy that warm-up conditions run before this iteration's samples: none (the hand
    /// gait) before the first S-step.
    pub fn warmup_policy(&self) -> Option<&MlpPolicy> {
        (self.iteration > 0).then_some(&self.policy)
    }

    /// The fewest valid rollouts a condition needs in an iteration
    /// ([`tt4_shared::sampling::min_valid_samples`]).
    pub fn min_valid_samples(&self) -> usize {
        tt4_shared::sampling::min_valid_samples(self.config.algorithm)
    }

    /// What to sample for the next iteration.
    pub fn sampling_plan(&self) -> SamplingPlan {
        SamplingPlan {
            iteration: self.iteration,
            on_policy: self.on_policy(self.iteration),
            policy_version: self.policy.iteration,
            noise_scale: self.config.policy_noise_scale,
        }
    }

    /// Steps 1–2 alone on `samples[m]`, the valid samples of condition m: the dynamics the
    /// C-step would use, fitted exactly as in [`Self::iterate`] (the window keeps the samples).
    /// For measuring the fit, see [`crate::bench::dynamics_error`].
    pub fn fit_dynamics_to(&mut self, samples: &[SampleStore]) -> Result<Vec<LinearDynamics>> {
        let batch = self.evaluate_cost(samples)?;
        self.fit_dynamics(&batch)
    }

    /// One iteration on `samples[m]`, the valid samples of condition m (`rejected` were dropped
    /// by the caller as invalid rollouts).
    pub fn iterate(&mut self, samples: &[SampleStore], rejected: usize) -> Result<IterationReport> {
        let mdgps = self.config.algorithm == Algorithm::Mdgps;
        let mut sec = StepSeconds::default();
        // 1. The cost of the samples and its quadratic model.
        let batch = timed(&mut sec.cost, || self.evaluate_cost(samples))?;
        // … and the samples steps 2–6 plan for: all, or the costliest share (CVaR).
        let worst = self.worst_samples(&batch);
        let worst_batch = match &worst {
            Some(w) => Some(timed(&mut sec.cost, || self.evaluate_cost(w))?),
            None => None,
        };
        let plan = worst_batch.as_deref().unwrap_or(&batch);
        // 2. Dynamics (MDGPS).
        let fit = || mdgps.then(|| self.fit_dynamics(plan)).transpose();
        let dynamics = timed(&mut sec.dynamics, fit)?;
        // 3. Iteration 0: the policy catches up with the initial controllers.
        if self.iteration == 0 {
            let dp = self.plan_dim();
            let initial: Vec<LinearGaussian> =
                self.local.iter().map(|lg| lg.extended_to(dp)).collect();
            timed(&mut sec.s_step, || self.s_step(&batch, &initial, None, 0));
        }
        // 4. The policy linearised around each condition's samples (MDGPS; PIGPS for its gains).
        let policy_gains = !mdgps && self.config.pi2.feedback == Pi2Feedback::Policy;
        let lin = || {
            (mdgps || policy_gains)
                .then(|| self.linearise_policy(plan))
                .transpose()
        };
        let linearised = timed(&mut sec.policy_fit, lin)?;
        // 5–6. ε, then the C-step.
        let c = timed(&mut sec.c_step, || match (&dynamics, &linearised) {
            (Some(d), Some(l)) => self.c_step_lqg(plan, d, l),
            (_, l) => self.c_step_pi2(plan, l.as_deref()),
        })?;
        // 7. The S-step onto the new local controllers.
        let shift = c.shift.as_deref();
        let s = timed(&mut sec.s_step, || {
            self.s_step(&batch, &c.controllers, shift, 1)
        });
        self.local = c.controllers;
        let iteration = self.iteration;
        self.iteration += 1;
        self.policy.iteration = self.iteration as u64;
        let cost: Vec<f64> = batch.iter().map(|b| b.mc_cost).collect();
        Ok(IterationReport {
            iteration,
            on_policy: self.on_policy(iteration),
            mean_cost: mean(&cost),
            cost,
            kl: c.kl,
            eta: self.eta.clone(),
            step_mult: self.step_mult.clone(),
            c_step_converged: c.converged,
            c_step_failed: c.failed,
            s_step_loss_start: s.loss_start,
            s_step_loss: s.loss_end,
            samples_used: batch.iter().map(ConditionBatch::n).sum(),
            samples_rejected: rejected,
            seconds: sec,
        })
    }

    /// Steps 5–6 of MDGPS: the ε rule, then the KL-constrained LQG C-step of every condition.
    fn c_step_lqg(
        &mut self,
        batch: &[ConditionBatch],
        dynamics: &[LinearDynamics],
        linearised: &[LinearGaussian],
    ) -> Result<CStepOutcome> {
        let m_ = batch.len();
        let mc: Vec<f64> = batch.iter().map(|b| b.mc_cost).collect();
        let laplace: Vec<f64> = (0..m_)
            .into_par_iter()
            .map(|m| c_step::laplace_cost(&linearised[m], &dynamics[m], &batch[m].quadratic))
            .collect();
        self.adjust_step(mean(&laplace), mean(&mc));
        let config = &self.config.c_step;
        let problems: Vec<CStepProblem> = (0..m_)
            .map(|m| CStepProblem {
                target: &linearised[m],
                dynamics: &dynamics[m],
                cost: &batch[m].quadratic,
                epsilon: config.epsilon(self.step_mult[m], self.config.horizon),
                eta_init: self.eta[m],
            })
            .collect();
        let mut out = CStepOutcome::default();
        let mut predicted = Vec::with_capacity(m_);
        for (m, r) in c_step::c_step_conditions(&problems, config)
            .into_iter()
            .enumerate()
        {
            let r = match r {
                Ok(r) => r,
                // cbfinn/gps raises here and ends the run. One badly conditioned fit (few
                // samples, a wild linearised policy) should cost one condition one iteration,
                // not the run: the condition keeps the linearised policy, a step of size zero.
                Err(e @ c_step::CStepError::EtaDiverged { .. }) => {
                    tracing::warn!(
                        condition = m,
                        "C-step failed ({e}); the condition keeps the linearised policy"
                    );
                    out.kl.push(Some(0.0));
                    out.converged.push(false);
                    out.failed.push(true);
                    predicted.push(laplace[m]);
                    out.controllers.push(linearised[m].clone());
                    continue;
                }
                Err(e) => return Err(e).with_context(|| format!("C-step of condition {m}")),
            };
            self.eta[m] = r.eta;
            out.kl.push(Some(r.kl));
            out.converged.push(r.converged);
            out.failed.push(false);
            predicted.push(r.expected_cost);
            out.controllers.push(r.controller);
        }
        self.memory = Some(StepMemory {
            prev_laplace: mean(&laplace),
            prev_predicted: mean(&predicted),
            prev_mc: mean(&mc),
        });
        Ok(out)
    }

    /// Step 6 of PIGPS: a PI² update of every condition's local controller on the sample costs.
    /// With `policy_gains` (the linearised policy), the local controllers take its K_t first.
    fn c_step_pi2(
        &mut self,
        batch: &[ConditionBatch],
        policy_gains: Option<&[LinearGaussian]>,
    ) -> Result<CStepOutcome> {
        if let Some(lin) = policy_gains {
            for (local, l) in self.local.iter_mut().zip(lin) {
                local.gain.clone_from(&l.gain);
            }
        }
        let problems: Vec<Pi2Problem> = (0..batch.len())
            .map(|m| Pi2Problem {
                prev: &self.local[m],
                samples: batch[m].samples.xu(),
                costs: &batch[m].cs,
            })
            .collect();
        let mut out = CStepOutcome::default();
        let mut shifts = Vec::new();
        for (m, r) in pi2_update_conditions(&problems, &self.config.pi2)
            .into_iter()
            .enumerate()
        {
            let r = r.with_context(|| format!("PI² update of condition {m}"))?;
            if policy_gains.is_some() {
                shifts.push(self.pi2_shift(&batch[m], &r.temperatures));
            }
            self.eta[m] = mean(&r.temperatures);
            out.kl.push(None);
            out.converged.push(true);
            out.failed.push(false);
            out.controllers.push(r.controller);
        }
        out.shift = policy_gains.map(|_| shifts);
        Ok(out)
    }

    /// The seed of one random draw of this iteration: (run seed, domain, iteration, index).
    fn seed(&self, domain: u64, index: u64) -> u64 {
        rollout_seed(self.config.seed ^ domain, self.iteration as u64, index, 0)
    }

    fn on_policy(&self, iteration: usize) -> bool {
        iteration > 0 && self.config.sample_on_policy
    }

    /// Step 5: the MDGPS ε rule, from the last iteration's memory and this iteration's costs.
    fn adjust_step(&mut self, cur_laplace: f64, cur_mc: f64) {
        let Some(mem) = self.memory else { return };
        let costs = StepAdjustCosts {
            prev_laplace: mem.prev_laplace,
            prev_mc: mem.prev_mc,
            prev_predicted: mem.prev_predicted,
            cur_laplace,
            cur_mc,
        };
        for s in &mut self.step_mult {
            *s = c_step::adjust_step_multiplier(*s, &costs, &self.config.c_step);
        }
    }
}

#[cfg(test)]
mod tests;
