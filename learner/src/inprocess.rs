//! Sampling and training in one process: every condition's rollouts run with rayon on copies of
//! its start state, invalid rollouts are dropped and counted (with replacement rounds where a
//! condition is left short, as in the cluster), and [`Mdgps::iterate`]
//! learns from the rest. Used by unit tests, tuning (`examples/train.rs`) and `tt4-cluster study`;
//! the multiprocess cluster runs the same iteration on samples gathered over shared memory.
//!
//! It also defines the conditions themselves, which the workers share: a condition's start state
//! ([`start_state`], with its warm-up), its initial local controller ([`initial_controller`]), the
//! cost it is trained on ([`TrainingCost`]) and the exploration noise filter ([`SmoothedNoise`]).

use crate::cost_expansion::{LocalCost, PointDerivatives};
use crate::mdgps::{IterationReport, Mdgps, SAMPLING_ROUNDS};
use anyhow::{Context, Result, bail};
use rayon::prelude::*;
use serde::Serialize;
use tt4_shared::config::{InitGait, TrainConfig};
use tt4_shared::controller::Controller;
use tt4_shared::controller::hand::HandEngineered;
use tt4_shared::controller::policy::{LinearGaussianController, PolicyController};
use tt4_shared::cost::StepCost;
use tt4_shared::linear_gaussian::LinearGaussian;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::rollout::{
    self, RolloutOptions, RolloutSummary, SampleId, Trajectory, TrajectoryView,
};
use tt4_shared::sim::Simulator;
use tt4_shared::sim::start::HEADING;
use tt4_shared::state::{ACTION_DIM as DU, NODES, STATE_DIM as DX, VEL_OFFSET};

// ---- Conditions: start states (with warm-ups), initial local controllers, cost ----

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

/// Temporally correlated exploration: passes `inner` the AR(1) filter n_t = a·n_{t−1} +
/// √(1 − a²)·ε_t of the rollout's white noise ε (unit variance at every step, correlation time
/// ≈ 1/(1 − a) control steps). The reference smooths its noise too (a Gaussian filter, σ = 2 steps).
pub struct SmoothedNoise<C> {
    pub inner: C,
    pub a: f64,
    state: Vec<f64>,
    started: bool,
}

impl<C> SmoothedNoise<C> {
    pub fn new(inner: C, a: f64) -> Self {
        Self {
            inner,
            a,
            state: Vec::new(),
            started: false,
        }
    }
}

impl<C: Controller> Controller for SmoothedNoise<C> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn reset(&mut self) {
        self.started = false;
        self.inner.reset();
    }
    fn act(&mut self, t: usize, x: &[f64], o: &[f64], noise: &[f64], u: &mut [f64]) {
        if self.started {
            let b = (1.0 - self.a * self.a).sqrt();
            for (s, n) in self.state.iter_mut().zip(noise) {
                *s = self.a * *s + b * n;
            }
        } else {
            self.state.clear();
            self.state.extend_from_slice(noise);
            self.started = true;
        }
        self.inner.act(t, x, o, &self.state, u);
    }
}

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

/// Draws every sample of one iteration for `learner`'s current sampling plan.
pub struct Sampler {
    starts: Vec<Simulator>,
    obs: ObservationSpace,
    cost: StepCost,
    opts: RolloutOptions,
}

/// The samples of one iteration: `valid[m]` are condition m's valid trajectories.
pub struct IterationSamples {
    pub valid: Vec<Vec<Trajectory>>,
    pub rejected: usize,
    pub distance_m: Vec<f64>,
}

impl IterationSamples {
    /// The valid samples as the learner takes them ([`Mdgps::iterate`]).
    pub fn views(&self) -> Vec<Vec<&dyn TrajectoryView>> {
        self.valid
            .iter()
            .map(|v| v.iter().map(|t| t as &dyn TrajectoryView).collect())
            .collect()
    }
}

impl Sampler {
    pub fn new(config: &TrainConfig) -> Result<Self> {
        let starts = (0..config.conditions.len())
            .into_par_iter()
            .map(|m| start_state(config, m, None))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            starts,
            obs: config.observation_space()?,
            cost: step_cost(config),
            opts: RolloutOptions {
                steps: config.horizon,
                obs_noise_std: config.obs_noise_std,
            },
        })
    }

    /// Runs `samples_per_condition` rollouts of every condition with the plan's controller,
    /// seeded by (run seed, iteration, condition, sample), all in parallel; then replacement
    /// rounds for conditions left with too few valid rollouts ([`Mdgps::short_conditions`]).
    pub fn sample(&mut self, learner: &Mdgps) -> Result<IterationSamples> {
        let config = learner.config();
        // Warm-up conditions start where the current policy's mean action takes them.
        if learner.warmup_policy().is_some() {
            let fresh = (0..self.starts.len())
                .into_par_iter()
                .map(|m| match warmup_steps(config, m) {
                    0 => Ok(None),
                    _ => learner.start_state(m).map(Some),
                })
                .collect::<Result<Vec<_>>>()?;
            for (s, f) in self.starts.iter_mut().zip(fresh) {
                if let Some(f) = f {
                    *s = f;
                }
            }
        }
        let (m_, n) = (self.starts.len(), config.samples_per_condition);
        let mut valid: Vec<Vec<Trajectory>> = (0..m_).map(|_| Vec::with_capacity(n)).collect();
        let mut distance = vec![0.0; m_];
        let mut rejected = 0;
        let mut conditions: Vec<usize> = (0..m_).collect();
        for round in 0..SAMPLING_ROUNDS {
            let jobs: Vec<(usize, usize)> = conditions
                .iter()
                .flat_map(|&m| (round * n..(round + 1) * n).map(move |i| (m, i)))
                .collect();
            for (m, traj, summary) in self.roll(learner, jobs) {
                if summary.invalid.is_some() {
                    rejected += 1;
                    continue;
                }
                distance[m] += summary.distance_m;
                valid[m].push(traj);
            }
            conditions = learner.short_conditions(&valid.iter().map(Vec::len).collect::<Vec<_>>());
            if conditions.is_empty() {
                break;
            }
        }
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
    ) -> Vec<(usize, Trajectory, RolloutSummary)> {
        let config = learner.config();
        let plan = learner.sampling_plan();
        jobs.into_par_iter()
            .map(|(m, i)| {
                let a = config.noise_smoothing;
                let mut controller: Box<dyn Controller> = if plan.on_policy {
                    let policy = learner.policy().clone();
                    let c = PolicyController::with_noise(policy, plan.noise_scale);
                    Box::new(SmoothedNoise::new(c, a))
                } else {
                    let law = learner.local_controller(m).clone();
                    Box::new(SmoothedNoise::new(LinearGaussianController { law }, a))
                };
                let id = SampleId {
                    run_seed: config.seed,
                    iteration: plan.iteration as u64,
                    condition: m as u64,
                    sample: i as u64,
                };
                let mut traj = Trajectory::zeros(self.opts.steps, self.obs.dim());
                let summary = rollout::sample_into(
                    &self.starts[m],
                    controller.as_mut(),
                    &self.obs,
                    &self.cost,
                    self.opts,
                    id,
                    traj.buffers(),
                );
                (m, traj, summary)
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
        let report = learner.iterate(&samples.views(), samples.rejected)?;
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

/// Runs `policy` with its mean action for `seconds` from each of `bases` (settled, heading +x),
/// in parallel: the evaluation of the paper's 60 s headline.
pub fn evaluate_policy(
    config: &TrainConfig,
    policy: &MlpPolicy,
    bases: &[usize],
    seconds: f64,
) -> Result<Vec<RolloutSummary>> {
    let obs = config.observation_space()?;
    let cost = step_cost(config);
    let opts = RolloutOptions {
        steps: (seconds / config.sim.sim.control_period_s).round() as usize,
        obs_noise_std: 0.0,
    };
    bases
        .par_iter()
        .map(|&base| {
            let mut sim = Simulator::settled_on(&config.sim, base)?;
            let mut controller = PolicyController::new(policy.clone());
            let mut rng = tt4_shared::seed::rollout_rng(config.seed, u64::MAX, base as u64, 0);
            Ok(rollout::run(
                &mut sim,
                &mut controller,
                &obs,
                &cost,
                opts,
                &mut rng,
                None,
            ))
        })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests;
