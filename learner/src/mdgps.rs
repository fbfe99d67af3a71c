//! One MDGPS / PIGPS iteration, top to bottom, as the paper's Algorithm 1 (cbfinn/gps
//! `AlgorithmMDGPS.iteration`, gps-math §1; PIGPS §4c):
//!
//! 1. evaluate the cost of the samples and its quadratic model, per condition;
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
//!   after the current policy's (see [`start_state`]).
//! - **Priors are refitted from scratch every iteration** (the reference warm-starts its GMMs): the
//!   dynamics prior on the stored window of the last `max_samples` trajectories per condition, the
//!   policy prior on the current samples ('replace' mode), each seeded from (run seed, iteration).
//!   The training state is then exactly what [`crate::checkpoint`] saves — no hidden GMM or RNG
//!   state — and a resumed run repeats an uninterrupted one bit for bit.
//! - **One policy prior for all conditions**, like the dynamics prior: a GMM over [x; π(x)] of
//!   every condition's current samples (the reference keeps one per condition). With 15 samples
//!   per condition a per-condition GMM has 750 points for a 120-d mixture; pooled it has 4500.
//! - A GMM prior is skipped while its NIW pseudo-count n0 = (points − 2 − D)/points (gps-math
//!   §3c), negative below D + 2 points, would leave the fit less than one sample's worth
//!   (N + n0 < 1) and can make the posterior covariance indefinite.
//! - Every random draw (network init, GMM seeds, S-step shuffles) derives from the run seed and the
//!   iteration; the S-step's Adam state lives within one S-step, as in `sstep`.

use crate::c_step::{self, CStepConfig, CStepProblem, StepAdjustCosts};
use crate::cost_expansion::{QuadraticCost, Samples, expand_cost};
use crate::dynamics::{ConditionSamples, DynamicsPrior, DynamicsPriorConfig, SampleRef};
use crate::dynamics::{LinearDynamics, fit_dynamics_conditions};
use crate::pi2::{Pi2Config, Pi2Problem, pi2_update_conditions};
use crate::policy_fit::{PolicyPrior, PolicyPriorConfig, fit_policy_linearisation};
use crate::sstep::{self, SStepConfig, SStepReport};
use anyhow::{Context, Result, bail};
use faer::{Mat, MatRef};
use rayon::prelude::*;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::time::Instant;
use tt4_shared::config::{Algorithm, Pi2Feedback, TrainConfig};
use tt4_shared::linear_gaussian::LinearGaussian;
use tt4_shared::mlp::{MlpPolicy, MlpScratch};
use tt4_shared::obs::ObservationSpace;
use tt4_shared::rollout::TrajectoryView;
use tt4_shared::seed::rollout_seed;
use tt4_shared::sim::Simulator;
use tt4_shared::state::{ACTION_DIM as DU, STATE_DIM as DX};

/// The conditions (start states with warm-ups, initial controllers, training cost) live with the
/// samplers in [`crate::inprocess`]; the workers use them from here too.
pub use crate::inprocess::{
    TrainingCost, initial_controller, start_state, step_cost, warmup_steps,
};

/// What the sampler must run for the next iteration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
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

/// What one iteration did. Costs are the mean over samples of Σ_t l_t.
#[derive(Clone, Debug, PartialEq, Serialize)]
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
    /// Weighted S-step loss of the last S-step, before and after training.
    pub s_step_loss_start: f64,
    pub s_step_loss: f64,
    pub samples_used: usize,
    pub samples_rejected: usize,
    /// Wall time (s) of each step; not part of the deterministic results.
    pub seconds: StepSeconds,
}

/// Wall time of the steps of one iteration (s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StepSeconds {
    pub cost: f64,
    pub dynamics: f64,
    pub policy_fit: f64,
    pub c_step: f64,
    pub s_step: f64,
}

/// The averaged costs of the last iteration that the ε rule compares against (gps-math §1d).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepMemory {
    pub prev_laplace: f64,
    pub prev_predicted: f64,
    pub prev_mc: f64,
}

/// The learner's whole training state; [`crate::checkpoint`] saves and restores every field.
pub struct Mdgps {
    pub(crate) config: TrainConfig,
    pub(crate) obs: ObservationSpace,
    pub(crate) cost: TrainingCost,
    pub(crate) iteration: usize,
    pub(crate) policy: MlpPolicy,
    pub(crate) local: Vec<LinearGaussian>,
    pub(crate) eta: Vec<f64>,
    pub(crate) step_mult: Vec<f64>,
    pub(crate) memory: Option<StepMemory>,
    /// (x: T × dX, u: T × dU) of the last `dynamics.prior.max_samples` samples per condition.
    pub(crate) window: Vec<VecDeque<(Mat<f64>, Mat<f64>)>>,
}

/// Seed domains, so that e.g. the S-step shuffle never equals a GMM seed.
const SEED_POLICY_INIT: u64 = 0x5eed_0001;
const SEED_DYNAMICS_PRIOR: u64 = 0x5eed_0002;
const SEED_POLICY_PRIOR: u64 = 0x5eed_0003;
const SEED_S_STEP: u64 = 0x5eed_0004;

/// Whether a GMM fitted to `rows` points of dimension `dim` gives a usable NIW prior for fits on
/// `n` samples: its pseudo-count n0 = strength·(rows − 2 − dim)/rows (gps-math §3c) is negative
/// below dim + 2 rows, and the posterior covariance (N·S + Φ + …)/(N + n0) is only meaningful
/// while N + n0 is worth at least one sample. Otherwise the fits use the samples and ridge alone.
fn prior_is_proper(rows: usize, dim: usize, n: usize, strength: f64) -> bool {
    let n0 = strength * (rows as f64 - 2.0 - dim as f64) / rows.max(1) as f64;
    n as f64 + n0 >= 1.0
}

/// The new local controllers of a C-step, with its KL (MDGPS) and convergence per condition.
#[derive(Default)]
struct CStepOutcome {
    controllers: Vec<LinearGaussian>,
    kl: Vec<Option<f64>>,
    converged: Vec<bool>,
    /// PIGPS: per condition, the T × dU PI² shift Σ_j w_jt (u_jt − π(o_jt)) of the policy's mean.
    shift: Option<Vec<Mat<f64>>>,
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

/// One condition's samples as contiguous row-major copies (row n·T + t), with the cost model.
struct ConditionBatch {
    n: usize,
    x: Vec<f64>,
    u: Vec<f64>,
    o: Vec<f64>,
    quadratic: QuadraticCost,
    /// True per-step costs, `cs[n·T + t]`.
    cs: Vec<f64>,
    /// Mean over samples of Σ_t l_t.
    mc_cost: f64,
}

impl ConditionBatch {
    fn samples(&self, t_: usize) -> Samples<'_> {
        Samples::new(self.n, t_, DX, DU, &self.x, &self.u)
    }
    fn x_refs(&self, t_: usize) -> Vec<MatRef<'_, f64>> {
        self.x
            .chunks_exact(t_ * DX)
            .map(|c| MatRef::from_row_major_slice(c, t_, DX))
            .collect()
    }
    fn u_refs(&self, t_: usize) -> Vec<MatRef<'_, f64>> {
        self.u
            .chunks_exact(t_ * DU)
            .map(|c| MatRef::from_row_major_slice(c, t_, DU))
            .collect()
    }
}

impl Mdgps {
    /// A fresh learner: initial local controllers, an untrained policy, η = step_mult = 1.
    pub fn new(config: &TrainConfig) -> Result<Self> {
        config.validate()?;
        let obs = config.observation_space()?;
        let m = config.conditions.len();
        let local = (0..m)
            .into_par_iter()
            .map(|c| initial_controller(config, c))
            .collect::<Result<Vec<_>>>()?;
        let seed = rollout_seed(config.seed ^ SEED_POLICY_INIT, 0, 0, 0);
        let policy = MlpPolicy::new(obs.name(), obs.dim(), &config.hidden, DU, seed);
        Ok(Self {
            cost: TrainingCost::new(config),
            config: config.clone(),
            obs,
            iteration: 0,
            policy,
            local,
            eta: vec![1.0; m],
            step_mult: vec![1.0; m],
            memory: None,
            window: vec![VecDeque::new(); m],
        })
    }

    pub fn config(&self) -> &TrainConfig {
        &self.config
    }
    pub fn observation_space(&self) -> &ObservationSpace {
        &self.obs
    }
    /// Iterations completed.
    pub fn iteration(&self) -> usize {
        self.iteration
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

    /// The start state of condition `m` for this iteration's samples ([`start_state`]).
    pub fn start_state(&self, m: usize) -> Result<Simulator> {
        start_state(&self.config, m, self.warmup_policy())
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

    /// One iteration on `samples[m]`, the valid samples of condition m (`rejected` were dropped
    /// by the caller as invalid rollouts).
    pub fn iterate(
        &mut self,
        samples: &[Vec<&dyn TrajectoryView>],
        rejected: usize,
    ) -> Result<IterationReport> {
        let mdgps = self.config.algorithm == Algorithm::Mdgps;
        let mut sec = StepSeconds::default();
        // 1. The cost of the samples and its quadratic model.
        let batch = timed(&mut sec.cost, || self.evaluate_cost(samples))?;
        // 2. Dynamics (MDGPS).
        let fit = || mdgps.then(|| self.fit_dynamics(&batch)).transpose();
        let dynamics = timed(&mut sec.dynamics, fit)?;
        // 3. Iteration 0: the policy catches up with the initial controllers.
        if self.iteration == 0 {
            let initial = self.local.clone();
            timed(&mut sec.s_step, || self.s_step(&batch, &initial, None, 0));
        }
        // 4. The policy linearised around each condition's samples (MDGPS; PIGPS for its gains).
        let policy_gains = !mdgps && self.config.pi2.feedback == Pi2Feedback::Policy;
        let lin = || {
            (mdgps || policy_gains)
                .then(|| self.linearise_policy(&batch))
                .transpose()
        };
        let linearised = timed(&mut sec.policy_fit, lin)?;
        // 5–6. ε, then the C-step.
        let c = timed(&mut sec.c_step, || match (&dynamics, &linearised) {
            (Some(d), Some(l)) => self.c_step_lqg(&batch, d, l),
            (_, l) => self.c_step_pi2(&batch, l.as_deref()),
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
            s_step_loss_start: s.loss_start,
            s_step_loss: s.loss_end,
            samples_used: batch.iter().map(|b| b.n).sum(),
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
        let config: CStepConfig = kernel_config(&self.config.c_step);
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
        for (m, r) in c_step::c_step_conditions(&problems, &config)
            .into_iter()
            .enumerate()
        {
            let r = r.with_context(|| format!("C-step of condition {m}"))?;
            self.eta[m] = r.eta;
            out.kl.push(Some(r.kl));
            out.converged.push(r.converged);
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
                samples: batch[m].samples(self.config.horizon),
                costs: &batch[m].cs,
            })
            .collect();
        let config: Pi2Config = kernel_config(&self.config.pi2);
        let mut out = CStepOutcome::default();
        let exact = policy_gains.is_some();
        let mut shifts = Vec::new();
        for (m, r) in pi2_update_conditions(&problems, &config)
            .into_iter()
            .enumerate()
        {
            let r = r.with_context(|| format!("PI² update of condition {m}"))?;
            if exact {
                shifts.push(self.pi2_shift(&batch[m], &r.temperatures));
            }
            self.eta[m] = mean(&r.temperatures);
            out.kl.push(None);
            out.converged.push(true);
            out.controllers.push(r.controller);
        }
        if exact {
            out.shift = Some(shifts);
        }
        Ok(out)
    }

    /// The seed of one random draw of this iteration: (run seed, domain, iteration, index).
    fn seed(&self, domain: u64, index: u64) -> u64 {
        rollout_seed(self.config.seed ^ domain, self.iteration as u64, index, 0)
    }

    fn on_policy(&self, iteration: usize) -> bool {
        iteration > 0 && self.config.sample_on_policy
    }

    /// Step 1: contiguous copies, the sample-averaged quadratic cost model and the true costs.
    fn evaluate_cost(&self, samples: &[Vec<&dyn TrajectoryView>]) -> Result<Vec<ConditionBatch>> {
        let (t_, d_o) = (self.config.horizon, self.obs.dim());
        if samples.len() != self.config.conditions.len() {
            bail!(
                "{} sample lists for {} conditions",
                samples.len(),
                self.config.conditions.len()
            );
        }
        let need = if self.config.algorithm == Algorithm::Mdgps {
            2
        } else {
            1
        };
        // Trajectory views need not be Sync (shared-memory samples): copy sequentially.
        let mut batch = Vec::with_capacity(samples.len());
        for (m, list) in samples.iter().enumerate() {
            if list.len() < need {
                bail!(
                    "condition {m} has {} valid samples; at least {need} needed",
                    list.len()
                );
            }
            let mut b = ConditionBatch {
                n: list.len(),
                x: Vec::with_capacity(list.len() * t_ * DX),
                u: Vec::with_capacity(list.len() * t_ * DU),
                o: Vec::with_capacity(list.len() * t_ * d_o),
                quadratic: QuadraticCost::zeros(0, DX, DU),
                cs: Vec::new(),
                mc_cost: 0.0,
            };
            for (i, s) in list.iter().enumerate() {
                let lens = (s.x().len(), s.u().len(), s.o().len());
                if lens != (t_ * DX, t_ * DU, t_ * d_o) {
                    bail!(
                        "condition {m} sample {i}: (x, u, o) lengths {lens:?} do not match \
                         T = {t_}, dO = {d_o}"
                    );
                }
                b.x.extend_from_slice(s.x());
                b.u.extend_from_slice(s.u());
                b.o.extend_from_slice(s.o());
            }
            batch.push(b);
        }
        batch.par_iter_mut().for_each(|b| {
            (b.quadratic, b.cs) = expand_cost(&self.cost, &b.samples(t_));
            b.mc_cost = b.cs.iter().sum::<f64>() / b.n as f64;
        });
        Ok(batch)
    }

    /// Step 2: refit the dynamics prior on the window, then fit each condition's dynamics.
    fn fit_dynamics(&mut self, batch: &[ConditionBatch]) -> Result<Vec<LinearDynamics>> {
        let t_ = self.config.horizon;
        let keep = self.config.dynamics.prior.max_samples;
        for (w, b) in self.window.iter_mut().zip(batch) {
            for (x, u) in b.x_refs(t_).into_iter().zip(b.u_refs(t_)) {
                w.push_back((x.to_owned(), u.to_owned()));
            }
            while w.len() > keep {
                w.pop_front();
            }
        }
        let refs: Vec<SampleRef> = self
            .window
            .iter()
            .enumerate()
            .flat_map(|(m, w)| {
                w.iter().map(move |(x, u)| SampleRef {
                    condition: m,
                    x: x.as_ref(),
                    u: u.as_ref(),
                })
            })
            .collect();
        let seed = self.seed(SEED_DYNAMICS_PRIOR, 0);
        let config: DynamicsPriorConfig = kernel_config(&self.config.dynamics.prior);
        let mut prior = DynamicsPrior::new(config, seed);
        let rows: usize = self.window.iter().map(|w| w.len() * (t_ - 1)).sum();
        let fewest = batch.iter().map(|b| b.n).min().unwrap_or(0);
        let strength = self.config.dynamics.prior.strength;
        if prior_is_proper(rows, 2 * DX + DU, fewest, strength) {
            prior.update(&refs).context("dynamics prior (GMM) update")?;
        }
        let xs: Vec<Vec<MatRef<'_, f64>>> = batch.iter().map(|b| b.x_refs(t_)).collect();
        let us: Vec<Vec<MatRef<'_, f64>>> = batch.iter().map(|b| b.u_refs(t_)).collect();
        let conds: Vec<ConditionSamples> = xs
            .iter()
            .zip(&us)
            .map(|(x, u)| ConditionSamples { x, u })
            .collect();
        fit_dynamics_conditions(&conds, &prior, self.config.dynamics.regularisation)
            .context("dynamics fit")
    }

    /// Step 4: π̄_m = the policy linearised around condition m's samples.
    fn linearise_policy(&self, batch: &[ConditionBatch]) -> Result<Vec<LinearGaussian>> {
        let (t_, d_o) = (self.config.horizon, self.obs.dim());
        let var = self.policy.variance();
        let pol_cov = Mat::from_fn(DU, DU, |i, j| if i == j { var[i] as f64 } else { 0.0 });
        let means: Vec<Mat<f64>> = batch
            .par_iter()
            .map(|b| {
                let rows = b.n * t_;
                let obs = MatRef::from_row_major_slice(&b.o, rows, d_o);
                let mut mu = Mat::<f64>::zeros(rows, DU);
                let mut scratch = MlpScratch::new(&self.policy, rows);
                self.policy.forward_batch(obs, &mut scratch, mu.as_mut());
                mu
            })
            .collect();
        let mus: Vec<Vec<MatRef<'_, f64>>> = batch
            .iter()
            .zip(&means)
            .map(|(b, mu)| (0..b.n).map(|i| mu.as_ref().subrows(i * t_, t_)).collect())
            .collect();
        let xs: Vec<Vec<MatRef<'_, f64>>> = batch.iter().map(|b| b.x_refs(t_)).collect();
        let config: PolicyPriorConfig = kernel_config(&self.config.policy_prior);
        let seed = self.seed(SEED_POLICY_PRIOR, 0);
        let mut prior = PolicyPrior::new(config, seed);
        let (all_x, all_mu) = (xs.concat(), mus.concat());
        let kept = all_x.len().min(config.max_samples);
        let fewest = batch.iter().map(|b| b.n).min().unwrap_or(0);
        if prior_is_proper(kept * t_, DX + DU, fewest, config.strength) {
            prior
                .update(&all_x, &all_mu)
                .context("policy prior (GMM) update")?;
        }
        (0..batch.len())
            .into_par_iter()
            .map(|m| {
                fit_policy_linearisation(&xs[m], &mus[m], pol_cov.as_ref(), &prior)
                    .with_context(|| format!("policy linearisation of condition {m}"))
            })
            .collect()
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
        let config: CStepConfig = kernel_config(&self.config.c_step);
        for s in &mut self.step_mult {
            *s = c_step::adjust_step_multiplier(*s, &costs, &config);
        }
    }

    /// π(o) of every sample row of a batch (rows n·T + t).
    fn policy_means(&self, b: &ConditionBatch) -> Mat<f64> {
        let (t_, d_o) = (self.config.horizon, self.obs.dim());
        let rows = b.n * t_;
        let obs = MatRef::from_row_major_slice(&b.o, rows, d_o);
        let mut out = Mat::<f64>::zeros(rows, DU);
        let mut scratch = MlpScratch::new(&self.policy, rows);
        self.policy.forward_batch(obs, &mut scratch, out.as_mut());
        out
    }

    /// The PI² update of the policy's mean at each step (T × dU): Δ_t = Σ_j p_jt (u_jt − π(o_jt)),
    /// the exploration noise of the samples weighted by the softmax of their cost-to-go at the
    /// temperatures PI² chose — exactly PI²'s feed-forward update, with no linearisation error.
    fn pi2_shift(&self, b: &ConditionBatch, temperatures: &[f64]) -> Mat<f64> {
        let t_ = self.config.horizon;
        let pi = self.policy_means(b);
        let ctg = crate::pi2::cost_to_go(&b.cs, b.n, t_);
        let (mut s, mut w) = (vec![0.0; b.n], vec![0.0; b.n]);
        let mut shift = Mat::<f64>::zeros(t_, DU);
        for t in 0..t_ {
            for n in 0..b.n {
                s[n] = ctg[n * t_ + t];
            }
            crate::pi2::softmax_weights(&s, temperatures[t], &mut w);
            for n in 0..b.n {
                let row = n * t_ + t;
                for j in 0..DU {
                    shift[(t, j)] += w[n] * (b.u[row * DU + j] - pi[(row, j)]);
                }
            }
        }
        shift
    }

    /// Step 7 (and 3): fit the policy to targets μ at every sample state with precision Σ_t⁻¹ of
    /// `controllers`: μ = K_t x + k_t of the controllers, or with `shift` (PIGPS) the policy's
    /// own mean moved by the PI² shift, μ = π(o) + Δ_t. `pass` separates the seeds of the two
    /// S-steps of iteration 0.
    fn s_step(
        &mut self,
        batch: &[ConditionBatch],
        controllers: &[LinearGaussian],
        shift: Option<&[Mat<f64>]>,
        pass: u64,
    ) -> SStepReport {
        let (t_, d_o) = (self.config.horizon, self.obs.dim());
        let total: usize = batch.iter().map(|b| b.n * t_).sum();
        let mut obs = Mat::<f64>::zeros(total, d_o);
        let mut mean = Mat::<f64>::zeros(total, DU);
        let mut precision = Vec::with_capacity(total);
        let (zeros, mut u) = ([0.0; DU], [0.0; DU]);
        let mut r = 0;
        for (m, (b, lg)) in batch.iter().zip(controllers).enumerate() {
            let shifted = shift.map(|s| (self.policy_means(b), &s[m]));
            for i in 0..b.n {
                for t in 0..t_ {
                    let row = i * t_ + t;
                    match &shifted {
                        Some((pi, delta)) => {
                            for j in 0..DU {
                                mean[(r, j)] = pi[(row, j)] + delta[(t, j)];
                            }
                        }
                        None => {
                            lg.act(t, &b.x[row * DX..(row + 1) * DX], &zeros, &mut u);
                            for j in 0..DU {
                                mean[(r, j)] = u[j];
                            }
                        }
                    }
                    for j in 0..d_o {
                        obs[(r, j)] = b.o[row * d_o + j];
                    }
                    precision.push(lg.inv_cov[t].as_ref());
                    r += 1;
                }
            }
        }
        let seed = self.seed(SEED_S_STEP, pass);
        let config: SStepConfig = kernel_config(&self.config.s_step);
        sstep::s_step(
            &mut self.policy,
            obs.as_ref(),
            mean.as_ref(),
            &precision,
            &config,
            seed,
        )
    }
}

/// A learner settings struct from its mirror in the configuration: the field names are the
/// same, so a serde round trip converts them (exactly: no floats are printed), and a field the
/// learner lacks is an error (both sides deny unknown fields).
pub fn kernel_config<P: Serialize, K: DeserializeOwned>(mirror: &P) -> K {
    serde_json::to_value(mirror)
        .and_then(serde_json::from_value)
        .expect("configuration mirrors match the learner's settings")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::c_step::StepRule;
    use crate::pi2::Pi2Temperature;
    use tt4_shared::config as cfg;

    #[test]
    fn learner_settings_convert_from_every_mirror() {
        let mut c = TrainConfig::default();
        c.c_step.kl_step = 0.3;
        c.c_step.step_rule = cfg::StepRule::MonteCarlo;
        c.s_step.iterations = 77;
        c.pi2.temperature = cfg::Pi2Temperature::Fixed(2.5);
        c.dynamics.prior.max_clusters = 9;
        c.policy_prior.strength = 0.5;
        let k: CStepConfig = kernel_config(&c.c_step);
        assert_eq!(
            (k.kl_step, k.step_rule, k.max_step_mult),
            (0.3, StepRule::MonteCarlo, 1.0)
        );
        let s: SStepConfig = kernel_config(&c.s_step);
        assert_eq!((s.iterations, s.weight_decay), (77, 0.005));
        let p: Pi2Config = kernel_config(&c.pi2);
        assert_eq!(p.temperature, Pi2Temperature::Fixed(2.5));
        let d: DynamicsPriorConfig = kernel_config(&c.dynamics.prior);
        assert_eq!((d.max_clusters, d.max_samples), (9, 5));
        let q: PolicyPriorConfig = kernel_config(&c.policy_prior);
        assert_eq!((q.strength, q.max_samples), (0.5, 100));
        // The mirrors' defaults are the learner's where the configuration does not deviate.
        let base: SStepConfig = kernel_config(&cfg::SStepParams::default());
        assert_eq!(base, SStepConfig::default());
        let pi2: Pi2Config = kernel_config(&cfg::Pi2Params::default());
        assert_eq!(pi2, Pi2Config::default());
    }

    #[test]
    fn a_prior_is_used_only_while_it_leaves_a_sample_s_worth() {
        // n0 = (rows − 2 − D)/rows: 4410 rows of 216-d give n0 ≈ 0.95.
        assert!(prior_is_proper(4410, 216, 15, 1.0));
        // 54 rows of 216-d: n0 ≈ −3.04, so 3 samples are worth less than nothing.
        assert!(!prior_is_proper(54, 216, 3, 1.0));
        assert!(prior_is_proper(54, 216, 5, 1.0));
        assert!(prior_is_proper(54, 216, 3, 0.5));
    }

    #[test]
    fn the_plan_samples_local_controllers_first_then_the_policy() {
        let mut config = crate::inprocess::tests::tiny_config();
        let fresh = Mdgps::new(&config).unwrap();
        let plan = fresh.sampling_plan();
        assert!(!plan.on_policy && plan.iteration == 0 && plan.policy_version == 0);
        assert!(fresh.warmup_policy().is_none());
        config.sample_on_policy = false;
        config.iterations = 1;
        let r = crate::inprocess::train_in_process(&config, |_, _| Ok(())).unwrap();
        let plan = r.learner.sampling_plan();
        assert!(!plan.on_policy && plan.iteration == 1 && plan.policy_version == 1);
        assert!(r.learner.warmup_policy().is_some());
    }

    /// Δ_t is the exploration noise u − π(o) of the best sample when the temperature is tiny,
    /// and its plain mean over samples when the temperature is huge.
    #[test]
    fn the_pi2_shift_weights_the_samples_exploration_noise() {
        let config = crate::inprocess::tests::tiny_config();
        let learner = Mdgps::new(&config).unwrap();
        let (t_, d_o, n) = (config.horizon, learner.obs.dim(), 3);
        let o: Vec<f64> = (0..n * t_ * d_o).map(|i| (i as f64 * 0.37).sin()).collect();
        let u: Vec<f64> = (0..n * t_ * DU).map(|i| (i as f64 * 0.11).cos()).collect();
        // Sample 1 is cheapest at every step.
        let cs: Vec<f64> = (0..n * t_).map(|r| [1.0, -2.0, 0.5][r / t_]).collect();
        let b = ConditionBatch {
            n,
            x: vec![0.0; n * t_ * DX],
            u,
            o,
            quadratic: QuadraticCost::zeros(0, DX, DU),
            cs,
            mc_cost: 0.0,
        };
        let pi = learner.policy_means(&b);
        let noise = |row: usize, j: usize| b.u[row * DU + j] - pi[(row, j)];
        let greedy = learner.pi2_shift(&b, &vec![1e-9; t_]);
        let flat = learner.pi2_shift(&b, &vec![1e12; t_]);
        for t in 0..t_ {
            for j in 0..DU {
                assert!((greedy[(t, j)] - noise(t_ + t, j)).abs() < 1e-12);
                let mean = (0..n).map(|i| noise(i * t_ + t, j)).sum::<f64>() / n as f64;
                assert!((flat[(t, j)] - mean).abs() < 1e-9);
            }
        }
    }
}
