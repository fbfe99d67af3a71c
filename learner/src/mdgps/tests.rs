use super::steps::prior_is_proper;
use super::*;
use crate::c_step::{CStepConfig, StepRule};
use crate::cost_expansion::QuadraticCost;
use crate::dynamics::DynamicsPriorConfig;
use crate::pi2::{Pi2Config, Pi2Temperature};
use crate::policy_fit::PolicyPriorConfig;
use crate::samples::SampleStore;
use crate::sstep::SStepConfig;
use tt4_shared::state::STATE_DIM as DX;
use tt4_shared::trajectory::Trajectory;

/// The kernels take the configuration's settings types as they are; `TrainConfig::default` keeps
/// their (reference) defaults except for its documented deviations.
#[test]
fn train_config_defaults_are_the_kernels_but_for_the_documented_deviations() {
    let c = TrainConfig::default();
    let c_step = CStepConfig {
        kl_step: 1.0,
        min_step_mult: 0.5,
        max_step_mult: 1.0,
        ..CStepConfig::default()
    };
    assert_eq!(c.c_step, c_step);
    assert_eq!(c.c_step.step_rule, StepRule::Laplace);
    assert_eq!(c.s_step, SStepConfig::default());
    assert_eq!((c.s_step.iterations, c.s_step.weight_decay), (5000, 0.005));
    assert_eq!(c.pi2, Pi2Config::default());
    assert_eq!(c.pi2.temperature, Pi2Temperature::KlDual);
    let dynamics_prior = DynamicsPriorConfig {
        max_samples: 5,
        max_clusters: 20,
        min_samples_per_cluster: 40,
        ..DynamicsPriorConfig::default()
    };
    assert_eq!(c.dynamics.prior, dynamics_prior);
    let policy_prior = PolicyPriorConfig {
        max_samples: 100,
        ..PolicyPriorConfig::default()
    };
    assert_eq!(c.policy_prior, policy_prior);
    // The kernels' own defaults are cbfinn/gps's (docs/algorithm.md, "Settings and defaults").
    let k = CStepConfig::default();
    let step = (k.kl_step, k.min_step_mult, k.max_step_mult);
    assert_eq!(step, (0.2, 0.01, 10.0));
    let p = PolicyPriorConfig::default();
    let prior = (p.max_samples, p.max_clusters, p.min_samples_per_cluster);
    assert_eq!((prior, p.strength), ((20, 50, 20), 1.0));
    assert_eq!(p, DynamicsPriorConfig::default());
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
    let (t_, d_o, n) = (config.horizon, learner.observation_space().dim(), 3);
    let mut store = SampleStore::new(t_, d_o);
    for i in 0..n {
        let mut s = Trajectory::zeros(t_, d_o);
        let at = |k: usize, d: usize| (i * t_ * d + k) as f64;
        s.o = (0..t_ * d_o).map(|k| (at(k, d_o) * 0.37).sin()).collect();
        s.u = (0..t_ * DU).map(|k| (at(k, DU) * 0.11).cos()).collect();
        store.push(&s).unwrap();
    }
    // Sample 1 is cheapest at every step.
    let cs: Vec<f64> = (0..n * t_).map(|r| [1.0, -2.0, 0.5][r / t_]).collect();
    let b = ConditionBatch {
        samples: &store,
        quadratic: QuadraticCost::zeros(0, DX, DU),
        cs,
        mc_cost: 0.0,
    };
    let pi = learner.policy_means(&b);
    let noise = |row: usize, j: usize| store.u()[row * DU + j] - pi[(row, j)];
    let greedy = learner.pi2_shift(&b, &vec![1e-9; t_]).delta;
    let flat = learner.pi2_shift(&b, &vec![1e12; t_]).delta;
    for t in 0..t_ {
        for j in 0..DU {
            assert!((greedy[(t, j)] - noise(t_ + t, j)).abs() < 1e-12);
            let mean = (0..n).map(|i| noise(i * t_ + t, j)).sum::<f64>() / n as f64;
            assert!((flat[(t, j)] - mean).abs() < 1e-9);
        }
    }
}

/// With the previous command in the planning state, the C-step's controllers read it: after an
/// iteration they are 120-d and some of their gain sits on the command.
#[test]
fn the_previous_command_is_part_of_the_local_controllers_state() {
    let mut config = crate::inprocess::tests::tiny_config();
    config.iterations = 2;
    config.dynamics.previous_command = true;
    let r = crate::inprocess::train_in_process(&config, |_, _| Ok(())).unwrap();
    let lg = r.learner.local_controller(0);
    assert_eq!(lg.dim_x, DX + DU);
    let on_command: f64 = lg
        .gain
        .iter()
        .map(|k| k.as_ref().subcols(DX, DU).norm_l2())
        .sum();
    assert!(on_command > 0.0, "no gain on the previous command");
}

/// `c_step.worst_fraction` keeps each condition's costliest samples (the share rounded up, at
/// least two, the earlier on a tie) and nothing when the share is all of them.
#[test]
fn the_c_step_plans_for_the_costliest_share_of_the_samples() {
    let mut config = crate::inprocess::tests::tiny_config();
    let (t_, n) = (config.horizon, 5);
    let d_o = config.observation_space().dim();
    let mut store = SampleStore::new(t_, d_o);
    for i in 0..n {
        let mut s = Trajectory::zeros(t_, d_o);
        s.u = vec![i as f64; t_ * DU];
        store.push(&s).unwrap();
    }
    let totals = [3.0, -1.0, 7.0, 3.0, 0.5];
    let cs: Vec<f64> = (0..n * t_).map(|r| totals[r / t_] / t_ as f64).collect();
    let b = ConditionBatch {
        samples: &store,
        quadratic: QuadraticCost::zeros(0, DX, DU),
        cs,
        mc_cost: 0.0,
    };
    let kept = |config: &TrainConfig| {
        let learner = Mdgps::new(config).unwrap();
        learner.worst_samples(std::slice::from_ref(&b)).map(|w| {
            let w = &w[0];
            (0..w.len())
                .map(|i| w.u_of(i)[0] as usize)
                .collect::<Vec<_>>()
        })
    };
    assert_eq!(kept(&config), None);
    config.c_step.worst_fraction = 0.5;
    assert_eq!(kept(&config), Some(vec![0, 2, 3]));
    config.c_step.worst_fraction = 0.01;
    assert_eq!(kept(&config), Some(vec![0, 2]));
}

/// Planning for the costliest share trains other local controllers than planning for all, and
/// still trains (8 samples a condition, of which the C-step sees 6: enough for the priors).
#[test]
fn a_risk_averse_c_step_trains_other_controllers() {
    let mut config = crate::inprocess::tests::small_config();
    config.iterations = 2;
    let all = crate::inprocess::train_in_process(&config, |_, _| Ok(())).unwrap();
    config.c_step.worst_fraction = 0.75;
    let worst = crate::inprocess::train_in_process(&config, |_, _| Ok(())).unwrap();
    let k = |r: &crate::inprocess::TrainResult| r.learner.local_controller(0).bias[0].clone();
    assert_ne!(k(&all), k(&worst));
    let report = |r: &crate::inprocess::TrainResult, i: usize| r.iterations[i].report.clone();
    assert!((0..2).all(|i| report(&worst, i).mean_cost.is_finite()));
    assert_eq!(report(&worst, 1).samples_used, report(&all, 1).samples_used);
}
