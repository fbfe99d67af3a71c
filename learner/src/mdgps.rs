//! One MDGPS / PIGPS iteration, top to bottom, as the paper's Algorithm 1 (cbfinn/gps
//! `AlgorithmMDGPS.iteration`, gps-math §1; PIGPS §4c):
//!
//! 1. evaluate the cost of the samples and its quadratic model, per condition;
//! 2. fit the dynamics (MDGPS): GMM prior over the recent samples of all conditions, then one
//!    linear-Gaussian fit per condition;
//! 3. iteration 0 only: an S-step onto the initial local controllers, so that the global policy
//!    "catches up" before it is linearised;
//! 4. linearise the global policy around each condition's samples (MDGPS);
//! 5. adjust ε from the predicted and actual improvement of the last iteration (MDGPS, after
//!    iteration 0; the reference does this before the C-step so the new ε is used at once);
//! 6. C-step per condition, in parallel: KL-constrained LQG against the linearised policy (MDGPS)
//!    or PI² on the sample costs (PIGPS);
//! 7. S-step: train the global policy on the new local controllers at the samples' states.
//!
//! Decisions:
//! - **Initial local controllers**: K = 0, k_t = the actions of an open-loop gait from that base
//!   (by default the hand-engineered punctuated-rolling gait run once for T steps), Σ = init_var·I.
//!   This is the counterpart of Zhang et al.'s `init_superball` (hand-designed open-loop gaits).
//! - **Priors are refitted from scratch every iteration** (the reference warm-starts its GMMs): the
//!   dynamics prior on the stored window of the last `max_samples` trajectories per condition, the
//!   policy prior on the current samples ('replace' mode), each seeded from (run seed, iteration,
//!   condition). The training state is then exactly what [`crate::checkpoint`] saves — no hidden
//!   GMM or RNG state — and a resumed run repeats an uninterrupted one bit for bit.
//! - **One policy prior for all conditions**, like the dynamics prior: a GMM over [x; π(x)] of
//!   every condition's current samples (the reference keeps one per condition). With 15 samples
//!   per condition a per-condition GMM has 750 points for a 120-d mixture; pooled it has 4500.
//! - A GMM prior is skipped while its NIW pseudo-count n0 = (points − 2 − D)/points (gps-math
//!   §3c), negative below D + 2 points, would leave the fit less than one sample's worth
//!   (N + n0 < 1) and can make the posterior covariance indefinite.
//! - Every random draw (network init, GMM seeds, S-step shuffles) derives from the run seed and the
//!   iteration; the S-step's Adam state lives within one S-step, as in `sstep`.

use crate::c_step::{self, CStepConfig, CStepProblem, StepAdjustCosts, StepRule};
use crate::cost_expansion::{LocalCost, PointDerivatives, QuadraticCost, Samples, expand_cost};
use crate::dynamics::{ConditionSamples, DynamicsPrior, DynamicsPriorConfig, SampleRef};
use crate::dynamics::{LinearDynamics, fit_dynamics_conditions};
use crate::pi2::{Pi2Config, Pi2Problem, Pi2Temperature, pi2_update_conditions};
use crate::policy_fit::{PolicyPrior, PolicyPriorConfig, fit_policy_linearisation};
use crate::sstep::{self, SStepConfig, SStepReport};
use anyhow::{Context, Result, bail};
use faer::{Mat, MatRef};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::time::Instant;
use tt4_shared::config::{self as cfg, Algorithm, InitGait, TrainConfig};
use tt4_shared::controller::Controller;
use tt4_shared::controller::hand::HandEngineered;
use tt4_shared::controller::policy::PolicyController;
use tt4_shared::cost::StepCost;
use tt4_shared::linear_gaussian::LinearGaussian;
use tt4_shared::mlp::{MlpPolicy, MlpScratch};
use tt4_shared::obs::ObservationSpace;
use tt4_shared::rollout::{self, RolloutOptions, RolloutSummary, Trajectory, TrajectoryView};
use tt4_shared::seed::rollout_seed;
use tt4_shared::sim::Simulator;
use tt4_shared::sim::start::HEADING;
use tt4_shared::state::{ACTION_DIM as DU, NODES, STATE_DIM as DX, VEL_OFFSET};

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

/// Control steps that condition `m` runs before its samples start (`warmup_steps`, 0 if absent).
pub fn warmup_steps(config: &TrainConfig, m: usize) -> usize {
    config.warmup_steps.get(m).copied().unwrap_or(0)
}

/// Runs `controller` on `sim` for `steps` control steps without noise; returns the summary and
/// the applied actions (steps × dU, row-major).
fn run_open(
    config: &TrainConfig,
    sim: &mut Simulator,
    controller: &mut dyn Controller,
    steps: usize,
) -> Result<(RolloutSummary, Vec<f64>)> {
    let obs = config.observation_space()?;
    let mut traj = Trajectory::zeros(steps, obs.dim());
    let opts = RolloutOptions {
        steps,
        obs_noise_std: 0.0,
    };
    let mut rng = tt4_shared::seed::rollout_rng(config.seed, u64::MAX, 0, 0);
    let cost = step_cost(config);
    let summary = rollout::run(
        sim,
        controller,
        &obs,
        &cost,
        opts,
        &mut rng,
        Some(traj.buffers()),
    );
    Ok((summary, traj.u))
}

/// The start state of condition `m`: its base face settled (belt heading +x), then
/// [`warmup_steps`] control steps of the hand gait (`policy` None: before the first S-step) or of
/// the policy's mean action — Zhang et al.'s "continue from the previous state" conditions, made
/// deterministic so that any process can rebuild them from the policy alone. A warm-up that blows
/// up falls back to the settled base.
pub fn start_state(
    config: &TrainConfig,
    m: usize,
    policy: Option<&MlpPolicy>,
) -> Result<Simulator> {
    let base = *config.conditions.get(m).context("condition index")?;
    let settled = Simulator::settled_on(&config.sim, base)
        .with_context(|| format!("start on base {base}"))?;
    let steps = warmup_steps(config, m);
    if steps == 0 {
        return Ok(settled);
    }
    let mut sim = settled.clone();
    let summary = match policy {
        None => {
            run_open(
                config,
                &mut sim,
                &mut HandEngineered::new(&config.sim),
                steps,
            )?
            .0
        }
        Some(p) => {
            run_open(
                config,
                &mut sim,
                &mut PolicyController::new(p.clone()),
                steps,
            )?
            .0
        }
    };
    Ok(if summary.invalid.is_some() {
        settled
    } else {
        sim
    })
}

/// The cost of every condition (the heading is world +x from every base).
pub fn step_cost(config: &TrainConfig) -> StepCost {
    StepCost {
        params: config.cost.clone(),
        heading: HEADING,
        u_nominal: config.sim.robot.nominal_rest_length_m(),
    }
}

/// The training cost: the paper's [`StepCost`] plus `lateral_velocity_weight`·(v_com · ŷ)², a
/// penalty on CoM velocity across the heading (world y) that favours straight rolling: the global
/// policy cannot observe its heading, so it can only keep it by not turning.
#[derive(Clone, Debug)]
pub struct TrainingCost {
    pub step: StepCost,
    /// Weight of the squared lateral CoM velocity (cost per (m/s)²).
    pub lateral_weight: f64,
}

impl TrainingCost {
    pub fn new(config: &TrainConfig) -> Self {
        Self {
            step: step_cost(config),
            lateral_weight: config.lateral_velocity_weight,
        }
    }
}

impl LocalCost for TrainingCost {
    fn expand_at(&self, t: usize, x: &[f64], u: &[f64], d: &mut PointDerivatives) -> f64 {
        let l = self.step.expand_at(t, x, u, d);
        if self.lateral_weight == 0.0 {
            return l;
        }
        // v_y is the mean of the 12 node y-velocities: a linear function e·x with e = 1/12 there.
        let vy = StepCost::com_velocity(x)[1];
        let e = 1.0 / NODES as f64;
        let w = self.lateral_weight;
        for i in 0..NODES {
            let a = VEL_OFFSET + 3 * i + 1;
            d.lx[a] += 2.0 * w * vy * e;
            for j in 0..NODES {
                d.lxx[(a, VEL_OFFSET + 3 * j + 1)] += 2.0 * w * e * e;
            }
        }
        l + w * vy * vy
    }
}

/// The initial local controller of condition `m`: K = 0, k_t = the open-loop gait's actions
/// (for the hand gait: its actions after the condition's warm-up, in the same run).
pub fn initial_controller(config: &TrainConfig, m: usize) -> Result<LinearGaussian> {
    let t_ = config.horizon;
    let nominal = config.sim.robot.nominal_rest_length_m();
    let mut k = vec![nominal; t_ * DU];
    if config.init.gait == InitGait::Hand {
        let base = config.conditions[m];
        let mut sim = Simulator::settled_on(&config.sim, base)?;
        let warmup = warmup_steps(config, m);
        let mut hand = HandEngineered::new(&config.sim);
        let (summary, u) = run_open(config, &mut sim, &mut hand, warmup + t_)?;
        if let Some(why) = summary.invalid {
            bail!("hand gait from condition {m} blew up: {}", why.describe());
        }
        k.copy_from_slice(&u[warmup * DU..]);
    }
    let mut lg = LinearGaussian::constant(t_, DX, DU, &k[..DU], config.init.variance_m2);
    for (t, bias) in lg.bias.iter_mut().enumerate() {
        for i in 0..DU {
            bias[i] = k[t * DU + i];
        }
    }
    Ok(lg)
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
        let t_ = self.config.horizon;
        let mdgps = self.config.algorithm == Algorithm::Mdgps;
        let mut seconds = StepSeconds::default();
        let clock = Instant::now();
        let batch = self.evaluate_cost(samples)?;
        seconds.cost = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let dynamics = if mdgps {
            Some(self.fit_dynamics(&batch)?)
        } else {
            None
        };
        seconds.dynamics = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        if self.iteration == 0 {
            let initial = self.local.clone();
            self.s_step(&batch, &initial, 0);
        }
        seconds.s_step = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let linearised = if mdgps {
            Some(self.linearise_policy(&batch)?)
        } else {
            None
        };
        seconds.policy_fit = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let m_ = batch.len();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let mc: Vec<f64> = batch.iter().map(|b| b.mc_cost).collect();
        let mut kl = vec![None; m_];
        let mut converged = vec![true; m_];
        let new_local = match (&dynamics, &linearised) {
            (Some(dynamics), Some(linearised)) => {
                let laplace: Vec<f64> = (0..m_)
                    .into_par_iter()
                    .map(|m| {
                        c_step::laplace_cost(&linearised[m], &dynamics[m], &batch[m].quadratic)
                    })
                    .collect();
                self.adjust_step(mean(&laplace), mean(&mc));
                let problems: Vec<CStepProblem> = (0..m_)
                    .map(|m| CStepProblem {
                        target: &linearised[m],
                        dynamics: &dynamics[m],
                        cost: &batch[m].quadratic,
                        epsilon: self.c_step_config().epsilon(self.step_mult[m], t_),
                        eta_init: self.eta[m],
                    })
                    .collect();
                let results = c_step::c_step_conditions(&problems, &self.c_step_config());
                let mut out = Vec::with_capacity(m_);
                let mut predicted = Vec::with_capacity(m_);
                for (m, r) in results.into_iter().enumerate() {
                    let r = r.with_context(|| format!("C-step of condition {m}"))?;
                    (self.eta[m], kl[m], converged[m]) = (r.eta, Some(r.kl), r.converged);
                    predicted.push(r.expected_cost);
                    out.push(r.controller);
                }
                self.memory = Some(StepMemory {
                    prev_laplace: mean(&laplace),
                    prev_predicted: mean(&predicted),
                    prev_mc: mean(&mc),
                });
                out
            }
            _ => {
                let problems: Vec<Pi2Problem> = (0..m_)
                    .map(|m| Pi2Problem {
                        prev: &self.local[m],
                        samples: batch[m].samples(t_),
                        costs: &batch[m].cs,
                    })
                    .collect();
                let results = pi2_update_conditions(&problems, &self.pi2_config());
                let mut out = Vec::with_capacity(m_);
                for (m, r) in results.into_iter().enumerate() {
                    let r = r.with_context(|| format!("PI² update of condition {m}"))?;
                    self.eta[m] = mean(&r.temperatures);
                    out.push(r.controller);
                }
                out
            }
        };
        seconds.c_step = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let report = self.s_step(&batch, &new_local, 1);
        seconds.s_step += clock.elapsed().as_secs_f64();
        self.local = new_local;
        let iteration = self.iteration;
        self.iteration += 1;
        self.policy.iteration = self.iteration as u64;
        Ok(IterationReport {
            iteration,
            on_policy: self.on_policy(iteration),
            mean_cost: mean(&mc),
            cost: mc,
            kl,
            eta: self.eta.clone(),
            step_mult: self.step_mult.clone(),
            c_step_converged: converged,
            s_step_loss_start: report.loss_start,
            s_step_loss: report.loss_end,
            samples_used: batch.iter().map(|b| b.n).sum(),
            samples_rejected: rejected,
            seconds,
        })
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
        let seed = rollout_seed(
            self.config.seed ^ SEED_DYNAMICS_PRIOR,
            self.iteration as u64,
            0,
            0,
        );
        let mut prior = DynamicsPrior::new(self.dynamics_prior_config(), seed);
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
        let config = self.policy_prior_config();
        let seed = rollout_seed(
            self.config.seed ^ SEED_POLICY_PRIOR,
            self.iteration as u64,
            0,
            0,
        );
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
        let config = self.c_step_config();
        for s in &mut self.step_mult {
            *s = c_step::adjust_step_multiplier(*s, &costs, &config);
        }
    }

    /// Step 7 (and 3): fit the policy to μ = K_t x + k_t, precision Σ_t⁻¹ of `controllers` at every
    /// sample state. `pass` separates the seeds of the two S-steps of iteration 0.
    fn s_step(
        &mut self,
        batch: &[ConditionBatch],
        controllers: &[LinearGaussian],
        pass: u64,
    ) -> SStepReport {
        let (t_, d_o) = (self.config.horizon, self.obs.dim());
        let total: usize = batch.iter().map(|b| b.n * t_).sum();
        let mut obs = Mat::<f64>::zeros(total, d_o);
        let mut mean = Mat::<f64>::zeros(total, DU);
        let mut precision = Vec::with_capacity(total);
        let (zeros, mut u) = ([0.0; DU], [0.0; DU]);
        let mut r = 0;
        for (b, lg) in batch.iter().zip(controllers) {
            for i in 0..b.n {
                for t in 0..t_ {
                    let row = i * t_ + t;
                    lg.act(t, &b.x[row * DX..(row + 1) * DX], &zeros, &mut u);
                    for j in 0..DU {
                        mean[(r, j)] = u[j];
                    }
                    for j in 0..d_o {
                        obs[(r, j)] = b.o[row * d_o + j];
                    }
                    precision.push(lg.inv_cov[t].as_ref());
                    r += 1;
                }
            }
        }
        let seed = rollout_seed(
            self.config.seed ^ SEED_S_STEP,
            self.iteration as u64,
            pass,
            0,
        );
        let config = self.s_step_config();
        sstep::s_step(
            &mut self.policy,
            obs.as_ref(),
            mean.as_ref(),
            &precision,
            &config,
            seed,
        )
    }

    pub(crate) fn c_step_config(&self) -> CStepConfig {
        c_step_config(&self.config.c_step)
    }
    fn s_step_config(&self) -> SStepConfig {
        s_step_config(&self.config.s_step)
    }
    fn pi2_config(&self) -> Pi2Config {
        pi2_config(&self.config.pi2)
    }
    fn dynamics_prior_config(&self) -> DynamicsPriorConfig {
        let p = &self.config.dynamics.prior;
        DynamicsPriorConfig {
            max_samples: p.max_samples,
            max_clusters: p.max_clusters,
            min_samples_per_cluster: p.min_samples_per_cluster,
            strength: p.strength,
        }
    }
    fn policy_prior_config(&self) -> PolicyPriorConfig {
        let p = &self.config.policy_prior;
        PolicyPriorConfig {
            max_samples: p.max_samples,
            max_clusters: p.max_clusters,
            min_samples_per_cluster: p.min_samples_per_cluster,
            strength: p.strength,
        }
    }
}

/// The learner's C-step settings from the configuration's mirror.
pub fn c_step_config(p: &cfg::CStepParams) -> CStepConfig {
    CStepConfig {
        min_eta: p.min_eta,
        max_eta: p.max_eta,
        max_iterations: p.max_iterations,
        kl_tolerance: p.kl_tolerance,
        eta_failure_delta: p.eta_failure_delta,
        eta_failure_limit: p.eta_failure_limit,
        max_ent: p.max_ent,
        kl_step: p.kl_step,
        min_step_mult: p.min_step_mult,
        max_step_mult: p.max_step_mult,
        min_mult: p.min_mult,
        max_mult: p.max_mult,
        step_rule: match p.step_rule {
            cfg::StepRule::Laplace => StepRule::Laplace,
            cfg::StepRule::MonteCarlo => StepRule::MonteCarlo,
        },
    }
}

/// The learner's S-step settings from the configuration's mirror.
pub fn s_step_config(p: &cfg::SStepParams) -> SStepConfig {
    SStepConfig {
        iterations: p.iterations,
        batch_size: p.batch_size,
        learning_rate: p.learning_rate,
        beta1: p.beta1,
        beta2: p.beta2,
        epsilon: p.epsilon,
        weight_decay: p.weight_decay,
        ent_reg: p.ent_reg,
    }
}

/// The learner's PI² settings from the configuration's mirror.
pub fn pi2_config(p: &cfg::Pi2Params) -> Pi2Config {
    Pi2Config {
        temperature: match p.temperature {
            cfg::Pi2Temperature::Fixed(eta) => Pi2Temperature::Fixed(eta),
            cfg::Pi2Temperature::KlDual => Pi2Temperature::KlDual,
        },
        kl_threshold: p.kl_threshold,
        min_temperature: p.min_temperature,
        covariance_damping: p.covariance_damping,
        variance_floor: p.variance_floor,
    }
}
