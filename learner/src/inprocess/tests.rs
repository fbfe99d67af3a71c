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
    // From base 0 the gait contracts cable 16 (0 → 5 in the lookup table of shared::controller::hand) at once.
    assert_eq!(lg.bias[0][16], config.sim.robot.rest_length_min_m);
    assert!(
        (0..DU)
            .filter(|&i| i != 16)
            .all(|i| lg.bias[0][i] == nominal)
    );
    // The warmed-up condition continues the same run of the gait.
    let mut sim = Simulator::settled_on(&config.sim, 5).unwrap();
    let (_, u) = run_open(&config, &mut sim, &mut HandEngineered::new(&config.sim), 40).unwrap();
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
