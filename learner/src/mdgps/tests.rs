use super::steps::prior_is_proper;
use super::*;
use crate::c_step::StepRule;
use crate::cost_expansion::QuadraticCost;
use crate::dynamics::DynamicsPriorConfig;
use crate::pi2::Pi2Temperature;
use crate::policy_fit::PolicyPriorConfig;
use crate::sstep::SStepConfig;
use tt4_shared::config as cfg;
use tt4_shared::state::STATE_DIM as DX;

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
