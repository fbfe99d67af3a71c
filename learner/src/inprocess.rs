//! Sampling and training in one process: every condition's rollouts run with rayon on copies of
//! its start state, invalid rollouts are dropped and counted, and [`Mdgps::iterate`]
//! learns from the rest. Used by unit tests, tuning (`examples/train.rs`) and `tt4-cluster study`;
//! the multiprocess cluster runs the same iteration on samples gathered over shared memory.
//!
//! It also defines the conditions themselves, which the workers share: a condition's start state
//! ([`start_state`], with its warm-up), its initial local controller ([`initial_controller`]), the
//! cost it is trained on ([`TrainingCost`]) and the exploration noise filter ([`SmoothedNoise`]).

use crate::cost_expansion::{LocalCost, PointDerivatives};
use crate::mdgps::{IterationReport, Mdgps};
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
    /// seeded by (run seed, iteration, condition, sample), all in parallel.
    pub fn sample(&mut self, learner: &Mdgps) -> Result<IterationSamples> {
        let config = learner.config();
        let plan = learner.sampling_plan();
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
        let jobs: Vec<(usize, usize)> = (0..m_).flat_map(|m| (0..n).map(move |i| (m, i))).collect();
        let results: Vec<(usize, Trajectory, RolloutSummary)> = jobs
            .into_par_iter()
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
            .collect();
        let mut valid: Vec<Vec<Trajectory>> = (0..m_).map(|_| Vec::with_capacity(n)).collect();
        let mut distance = vec![0.0; m_];
        let mut rejected = 0;
        for (m, traj, summary) in results {
            if summary.invalid.is_some() {
                rejected += 1;
                continue;
            }
            distance[m] += summary.distance_m;
            valid[m].push(traj);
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
        let views: Vec<Vec<&dyn TrajectoryView>> = samples
            .valid
            .iter()
            .map(|v| v.iter().map(|t| t as &dyn TrajectoryView).collect())
            .collect();
        let report = learner.iterate(&views, samples.rejected)?;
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
pub(crate) mod tests {
    use super::*;
    use faer::Mat;

    /// 2 conditions × 3 samples × T = 10, a small network and short S-steps.
    pub(crate) fn tiny_config() -> TrainConfig {
        let mut c = TrainConfig {
            iterations: 2,
            horizon: 10,
            samples_per_condition: 3,
            conditions: vec![0, 5],
            warmup_steps: vec![],
            hidden: vec![16, 16],
            ..TrainConfig::default()
        };
        c.s_step.iterations = 200;
        c.dynamics.prior.max_clusters = 4;
        c.policy_prior.max_clusters = 4;
        c
    }

    /// Large enough for both GMM priors to be fitted (more points than their dimension + 2).
    pub(crate) fn small_config() -> TrainConfig {
        TrainConfig {
            horizon: 20,
            samples_per_condition: 8,
            ..tiny_config()
        }
    }

    fn deterministic_part(r: &IterationReport) -> String {
        let mut r = r.clone();
        r.seconds = Default::default();
        serde_json::to_string(&r).unwrap()
    }

    #[test]
    fn two_iterations_on_a_tiny_problem_report_finite_costs() {
        let config = tiny_config();
        let mut seen = 0;
        let result = train_in_process(&config, |s, learner| {
            seen += 1;
            assert_eq!(learner.iteration(), s.report.iteration + 1);
            Ok(())
        })
        .unwrap();
        assert_eq!(seen, 2);
        let reports: Vec<_> = result.iterations.iter().map(|s| &s.report).collect();
        assert!(!reports[0].on_policy && reports[1].on_policy);
        for r in reports {
            assert_eq!(r.cost.len(), 2);
            assert!(r.cost.iter().all(|c| c.is_finite()) && r.mean_cost.is_finite());
            assert!(
                r.kl.iter()
                    .all(|k| k.is_some_and(|k| k.is_finite() && k >= 0.0))
            );
            assert!(r.eta.iter().all(|e| e.is_finite() && *e > 0.0));
            assert!(r.s_step_loss.is_finite() && r.s_step_loss <= r.s_step_loss_start);
            assert_eq!(r.samples_used + r.samples_rejected, 6);
        }
        assert_eq!(result.learner.policy().iteration, 2);
    }

    #[test]
    fn the_same_config_gives_identical_reports() {
        let config = small_config();
        let run = || {
            let r = train_in_process(&config, |_, _| Ok(())).unwrap();
            let reports: Vec<String> = r
                .iterations
                .iter()
                .map(|s| deterministic_part(&s.report))
                .collect();
            (reports, r.learner.policy().flat_params().to_vec())
        };
        let (a, b) = (run(), run());
        assert_eq!(a.0, b.0);
        assert_eq!(a.1, b.1, "final policy parameters");
        let mut other = config.clone();
        other.seed = config.seed + 1;
        let c = train_in_process(&other, |_, _| Ok(())).unwrap();
        assert_ne!(
            deterministic_part(&c.iterations[0].report),
            a.0[0],
            "the seed matters"
        );
    }

    #[test]
    fn initial_controllers_replay_the_hand_gait_after_the_warm_up() {
        let mut config = tiny_config();
        config.warmup_steps = vec![0, 30];
        let nominal = config.sim.robot.nominal_rest_length_m();
        let lg = initial_controller(&config, 0).unwrap();
        assert!(lg.gain.iter().all(|k| k.norm_max() == 0.0));
        assert!((&lg.cov[3] - 0.01 * Mat::<f64>::identity(DU, DU)).norm_max() < 1e-15);
        // From base 0 the gait contracts cable 16 (0 → 5, tensegrity.md §5.1) at once.
        assert_eq!(lg.bias[0][16], config.sim.robot.rest_length_min_m);
        assert!(
            (0..DU)
                .filter(|&i| i != 16)
                .all(|i| lg.bias[0][i] == nominal)
        );
        // The warmed-up condition continues the same run of the gait.
        let mut sim = Simulator::settled_on(&config.sim, 5).unwrap();
        let (_, u) =
            run_open(&config, &mut sim, &mut HandEngineered::new(&config.sim), 40).unwrap();
        let lg = initial_controller(&config, 1).unwrap();
        for t in 0..10 {
            assert!(
                (0..DU).all(|i| lg.bias[t][i] == u[(30 + t) * DU + i]),
                "t = {t}"
            );
        }
    }

    #[test]
    fn warm_up_conditions_start_where_the_warm_up_ends() {
        let mut config = tiny_config();
        config.warmup_steps = vec![0, 30];
        let settled = Simulator::settled_on(&config.sim, 5).unwrap();
        assert_eq!(
            start_state(&config, 0, None).unwrap().com(),
            Simulator::settled_on(&config.sim, 0).unwrap().com()
        );
        let warm = start_state(&config, 1, None).unwrap();
        let moved = geometry_distance(warm.com(), settled.com());
        assert!(
            moved > 0.01,
            "the hand gait moved the robot {moved} m in 3 s"
        );
        let mut sim = settled.clone();
        run_open(&config, &mut sim, &mut HandEngineered::new(&config.sim), 30).unwrap();
        assert_eq!(warm.com(), sim.com());
    }

    fn geometry_distance(a: [f64; 3], b: [f64; 3]) -> f64 {
        (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
    }

    /// Writes the noise it is given as the action.
    struct Echo;
    impl Controller for Echo {
        fn name(&self) -> &str {
            "echo"
        }
        fn act(&mut self, _t: usize, _x: &[f64], _o: &[f64], noise: &[f64], u: &mut [f64]) {
            u.copy_from_slice(noise);
        }
    }

    #[test]
    fn smoothed_noise_has_unit_variance_and_the_set_correlation() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut c = SmoothedNoise::new(Echo, 0.7);
        let (n, mut u, mut prev) = (20_000, [0.0; 1], 0.0);
        let (mut var, mut lag) = (0.0, 0.0);
        c.reset();
        for t in 0..n {
            let e = [StandardNormal.sample(&mut rng)];
            c.act(t, &[], &[], &e, &mut u);
            var += u[0] * u[0] / n as f64;
            lag += u[0] * prev / n as f64;
            prev = u[0];
        }
        assert!((var - 1.0).abs() < 0.05, "variance {var}");
        assert!(
            (lag / var - 0.7).abs() < 0.03,
            "lag-1 correlation {}",
            lag / var
        );
    }

    #[test]
    fn training_cost_derivatives_match_finite_differences() {
        let mut config = tiny_config();
        config.lateral_velocity_weight = 3.0;
        config.cost.action_weight = 0.5;
        let cost = TrainingCost::new(&config);
        let x: Vec<f64> = (0..DX).map(|i| (i as f64 * 0.37).sin()).collect();
        let u: Vec<f64> = (0..DU).map(|i| 0.5 + 0.01 * i as f64).collect();
        let mut d = PointDerivatives::zeros(DX, DU);
        let l = cost.expand_at(0, &x, &u, &mut d);
        let h = 1e-6;
        for i in 0..DX {
            let mut xp = x.clone();
            xp[i] += h;
            let mut dp = PointDerivatives::zeros(DX, DU);
            let fd = (cost.expand_at(0, &xp, &u, &mut dp) - l) / h;
            assert!((fd - d.lx[i]).abs() < 1e-4, "lx[{i}]: {fd} vs {}", d.lx[i]);
            for j in 0..DX {
                let fd2 = (dp.lx[j] - d.lx[j]) / h;
                assert!((fd2 - d.lxx[(j, i)]).abs() < 1e-4, "lxx[{j},{i}]");
            }
        }
    }

    #[test]
    fn pigps_runs_without_dynamics() {
        let mut config = tiny_config();
        config.algorithm = tt4_shared::config::Algorithm::Pigps;
        let r = train_in_process(&config, |_, _| Ok(())).unwrap();
        for s in &r.iterations {
            assert!(s.report.kl.iter().all(Option::is_none));
            assert!(s.report.mean_cost.is_finite() && s.report.s_step_loss.is_finite());
        }
    }

    /// PI² keeps the gains it is given: zero stays zero (open loop); the policy's feedback law
    /// arrives in the local controllers and changes what the S-step teaches.
    #[test]
    fn pigps_feedback_gains_follow_the_setting() {
        use tt4_shared::config::{Algorithm, Pi2Feedback};
        let mut config = tiny_config();
        config.algorithm = Algorithm::Pigps;
        let max_gain = |feedback| {
            let mut c = config.clone();
            c.pi2.feedback = feedback;
            let r = train_in_process(&c, |_, _| Ok(())).unwrap();
            let gain = r.learner.local.iter().flat_map(|lg| &lg.gain);
            let max = gain.map(|k| k.norm_max()).fold(0.0, f64::max);
            (max, r.learner.policy().clone())
        };
        let (zero, zero_policy) = max_gain(Pi2Feedback::Zero);
        let (policy, policy_policy) = max_gain(Pi2Feedback::Policy);
        assert_eq!(zero, 0.0);
        assert!(policy > 1e-6, "policy feedback gains {policy}");
        assert_ne!(zero_policy.flat_params(), policy_policy.flat_params());
    }
}
