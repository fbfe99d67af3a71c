use super::train::{TrainingSet, Workspace, penalty};
use super::*;
use faer::Mat;
use rand::Rng;

/// Tuples with observations uniform in [-1, 1]³, an identity-like precision and the nonlinear
/// target map μ(o) = (sin 2o₀, o₁o₂, |o₀| − o₂², tanh(o₀ + o₁)).
fn nonlinear_tuples(n: usize, seed: u64) -> (Mat<f64>, Mat<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let obs = Mat::<f64>::from_fn(n, 3, |_, _| rng.random_range(-1.0..1.0));
    let mean = Mat::from_fn(n, 4, |i, k| {
        let o = |j| -> f64 { obs[(i, j)] };
        match k {
            0 => (2.0 * o(0)).sin(),
            1 => o(1) * o(2),
            2 => o(0).abs() - o(2) * o(2),
            _ => (o(0) + o(1)).tanh(),
        }
    });
    (obs, mean)
}

fn spd(dim: usize, rng: &mut ChaCha8Rng) -> Mat<f64> {
    let a = Mat::from_fn(dim, dim, |_, _| rng.random_range(-1.0..1.0));
    Mat::from_fn(dim, dim, |r, c| {
        (0..dim).map(|k| a[(r, k)] * a[(c, k)]).sum::<f64>() + if r == c { 0.5 } else { 0.0 }
    })
}

/// Three observations, the smallest space (`acc3`).
fn acc3() -> tt4_shared::obs::ObservationSpace {
    tt4_shared::obs::ObservationSpace::parse("acc3").unwrap()
}

#[test]
fn fits_a_known_nonlinear_map() {
    let (obs, mean) = nonlinear_tuples(2000, 1);
    let precision = Mat::<f64>::identity(4, 4);
    let precisions = vec![precision.as_ref(); 2000];
    let mut policy = MlpPolicy::new(acc3(), &[64, 64], 4, 2);
    let config = SStepConfig {
        iterations: 6000,
        weight_decay: 0.0,
        ..Default::default()
    };
    let report = s_step(
        &mut policy,
        obs.as_ref(),
        mean.as_ref(),
        &precisions,
        &config,
        3,
    );
    // Half the mean squared target is ~0.2; a fit must explain almost all of it.
    assert!(report.loss_start > 0.1, "{report:?}");
    assert!(report.loss_end < 0.01 * report.loss_start, "{report:?}");
    // Generalisation on fresh points.
    let (test_obs, test_mean) = nonlinear_tuples(500, 9);
    let mut scratch = tt4_shared::mlp::MlpScratch::new(&policy, 500);
    let mut predicted = Mat::<f64>::zeros(500, 4);
    policy.forward_batch(test_obs.as_ref(), &mut scratch, predicted.as_mut());
    let mse = (&predicted - &test_mean).squared_norm_l2() / 2000.0;
    assert!(mse < 5e-3, "test mse {mse}");
    assert!(policy.normalisation_fitted());
}

#[test]
fn zero_precision_dimension_is_ignored() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (obs, mean) = nonlinear_tuples(300, 4);
    let mut precision = spd(4, &mut rng);
    for j in 0..4 {
        precision[(2, j)] = 0.0;
        precision[(j, 2)] = 0.0;
    }
    let precisions = vec![precision.as_ref(); 300];
    let mut garbage = mean.clone();
    garbage
        .col_mut(2)
        .iter_mut()
        .for_each(|m| *m = rng.random_range(-1e3..1e3));
    let config = SStepConfig {
        iterations: 200,
        ..Default::default()
    };
    let start = MlpPolicy::with_init_std(acc3(), &[16, 8], 4, 0.3, 6);
    let (mut a, mut b) = (start.clone(), start.clone());
    let ra = s_step(&mut a, obs.as_ref(), mean.as_ref(), &precisions, &config, 7);
    let rb = s_step(
        &mut b,
        obs.as_ref(),
        garbage.as_ref(),
        &precisions,
        &config,
        7,
    );
    assert_eq!(ra, rb);
    assert_eq!(a.flat_params(), b.flat_params());
    assert_ne!(
        a.flat_params(),
        start.flat_params(),
        "training must move the parameters"
    );
    // A nonzero precision on that dimension would make the garbage matter.
    let precisions = vec![Mat::<f64>::identity(4, 4); 300];
    let refs: Vec<_> = precisions.iter().map(|p| p.as_ref()).collect();
    let mut c = start.clone();
    s_step(&mut c, obs.as_ref(), garbage.as_ref(), &refs, &config, 7);
    let mut d = start;
    s_step(&mut d, obs.as_ref(), mean.as_ref(), &refs, &config, 7);
    assert_ne!(c.flat_params(), d.flat_params());
}

#[test]
fn analytic_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (obs, mean) = nonlinear_tuples(8, 12);
    let owned: Vec<Mat<f64>> = (0..8).map(|_| spd(4, &mut rng)).collect();
    let precisions: Vec<_> = owned.iter().map(|p| p.as_ref()).collect();
    let weights: Vec<f64> = (0..8).map(|i| 0.5 + 0.25 * i as f64).collect();
    let mut policy = MlpPolicy::with_init_std(acc3(), &[6, 5], 4, 0.6, 13);
    policy
        .network_params_mut()
        .iter_mut()
        .for_each(|b| *b += 0.1);
    fit_normalisation(&mut policy, obs.as_ref());
    let data = TrainingSet::new(&policy, obs.as_ref(), mean.as_ref(), &precisions, &weights);
    let indices = [0, 3, 4, 6, 7, 2];
    let decay = 0.05;
    let mut ws = Workspace::new(&policy, indices.len());
    data.gradient(&policy, &indices, decay, &mut ws);
    let analytic = ws.grad.clone();
    let h = 1e-3f32;
    let mut worst = 0.0f32;
    for p in 0..policy.network_len() {
        let theta = policy.network_params()[p];
        let mut at = |value: f32| {
            policy.network_params_mut()[p] = value;
            data.gradient(&policy, &indices, decay, &mut ws) + penalty(&policy, decay as f64)
        };
        let fd = ((at(theta + h) - at(theta - h)) / (2.0 * h as f64)) as f32;
        policy.network_params_mut()[p] = theta;
        let err = (fd - analytic[p]).abs() / (1e-2 + fd.abs().max(analytic[p].abs()));
        worst = worst.max(err);
    }
    assert!(worst < 1e-2, "worst relative gradient error {worst}");

    // The loss itself is the documented formula, with the full Λ_i weighted by w_i (TrainingSet
    // takes weights that s_step_weighted has already normalised).
    let mut scratch = tt4_shared::mlp::MlpScratch::new(&policy, 1);
    let mut f = vec![0.0; 4];
    let mut reference = 0.0;
    for &i in &indices {
        policy.forward(
            &obs.row(i).iter().copied().collect::<Vec<_>>(),
            &mut scratch,
            &mut f,
        );
        let e: Vec<f64> = (0..4).map(|k| mean[(i, k)] - f[k]).collect();
        let quad: f64 = (0..16)
            .map(|rc| e[rc / 4] * owned[i][(rc / 4, rc % 4)] * e[rc % 4])
            .sum();
        reference += weights[i] * quad / (2.0 * indices.len() as f64);
    }
    let loss = data.gradient(&policy, &indices, 0.0, &mut ws);
    assert!(
        (loss - reference).abs() < 1e-4 * reference,
        "{loss} vs {reference}"
    );
    assert!(
        analytic.iter().any(|g| g.abs() > 1e-2),
        "gradient must not be trivial"
    );
}

#[test]
fn variance_update_matches_hand_checked_case() {
    let l1 = faer::mat![[4.0, 1.0], [1.0, 2.0]];
    let l2 = faer::mat![[2.0, 0.0], [0.0, 6.0]];
    let precisions = [l1.as_ref(), l2.as_ref()];
    // Σw = 2: var = 2 / (4 + 2, 2 + 6) and with ent_reg 0.1, 2 / (6 + 0.4, 8 + 0.4).
    assert_eq!(
        variance_update(&precisions, 2.0, 0.0),
        vec![1.0 / 3.0, 0.25]
    );
    let v = variance_update(&precisions, 2.0, 0.1);
    assert!(
        (v[0] - 0.3125).abs() < 1e-15 && (v[1] - 2.0 / 8.4).abs() < 1e-15,
        "{v:?}"
    );
    // The S-step applies it with the normalised weights (both 1 here, whatever pol_wt is).
    let obs = faer::mat![[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]];
    let mean = faer::mat![[0.0, 0.0], [1.0, 1.0]];
    let mut policy = MlpPolicy::new(acc3(), &[3], 2, 0);
    let config = SStepConfig {
        iterations: 3,
        batch_size: 2,
        ..Default::default()
    };
    let weights = [0.01, 0.01];
    s_step_weighted(
        &mut policy,
        obs.as_ref(),
        mean.as_ref(),
        &precisions,
        &weights,
        &config,
        0,
    );
    assert_eq!(policy.variance(), &[1.0f32 / 3.0, 0.25]);
}

#[test]
fn weight_normalisation_matches_gps() {
    let mut w = vec![0.01, 0.01, 0.02, 0.0];
    normalise_weights(&mut w);
    assert_eq!(w, vec![1.0, 1.0, 2.0, 0.0]);
    let mut w = vec![1.0, 1.0, 1.0, 10.0];
    normalise_weights(&mut w);
    let expected = [1.0, 1.0, 1.0, 2.0];
    assert!(
        w.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-12),
        "{w:?}"
    );
}

#[test]
fn normalisation_is_fitted_once_then_frozen() {
    let (obs, mean) = nonlinear_tuples(100, 2);
    let precisions = vec![faer::Mat::<f64>::identity(4, 4); 100];
    let refs: Vec<_> = precisions.iter().map(|p| p.as_ref()).collect();
    let mut policy = MlpPolicy::new(acc3(), &[8], 4, 0);
    let config = SStepConfig {
        iterations: 10,
        ..Default::default()
    };
    s_step(&mut policy, obs.as_ref(), mean.as_ref(), &refs, &config, 0);
    let m0: f64 = obs.col(0).iter().sum::<f64>() / 100.0;
    assert!((policy.obs_mean()[0] as f64 - m0).abs() < 1e-6);
    let frozen = (policy.obs_mean().to_vec(), policy.obs_std().to_vec());
    let shifted = Mat::from_fn(100, 3, |i, j| 10.0 + 3.0 * obs[(i, j)]);
    s_step(
        &mut policy,
        shifted.as_ref(),
        mean.as_ref(),
        &refs,
        &config,
        1,
    );
    assert_eq!(
        (policy.obs_mean().to_vec(), policy.obs_std().to_vec()),
        frozen
    );
    let parsed: SStepConfig = serde_json::from_str(r#"{"iterations": 7}"#).unwrap();
    assert_eq!(
        parsed,
        SStepConfig {
            iterations: 7,
            ..SStepConfig::default()
        }
    );
}

#[test]
fn weight_decay_alone_leaves_no_subnormal_parameters() {
    // With zero precision only the weight decay drives Adam, the regime of dead ReLU units.
    let (obs, mean) = nonlinear_tuples(50, 3);
    let zero = Mat::<f64>::zeros(4, 4);
    let precisions = vec![zero.as_ref(); 50];
    let mut policy = MlpPolicy::new(acc3(), &[8], 4, 1);
    let config = SStepConfig {
        iterations: 3000,
        ..Default::default()
    };
    s_step(
        &mut policy,
        obs.as_ref(),
        mean.as_ref(),
        &precisions,
        &config,
        2,
    );
    let subnormal = policy
        .flat_params()
        .iter()
        .filter(|x| x.is_subnormal())
        .count();
    assert_eq!(subnormal, 0);
    assert!(
        policy
            .network_params()
            .iter()
            .all(|&x| x == 0.0 || x.abs() >= FLUSH)
    );
}

#[test]
fn shared_and_copied_precisions_train_identically() {
    // Tuples referencing one matrix (stored once) and tuples with their own copies.
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (obs, mean) = nonlinear_tuples(60, 5);
    let per_step: Vec<Mat<f64>> = (0..6).map(|_| spd(4, &mut rng)).collect();
    let shared: Vec<_> = (0..60).map(|i| per_step[i % 6].as_ref()).collect();
    let copies: Vec<Mat<f64>> = (0..60).map(|i| per_step[i % 6].clone()).collect();
    let copied: Vec<_> = copies.iter().map(|p| p.as_ref()).collect();
    let config = SStepConfig {
        iterations: 100,
        ..Default::default()
    };
    let start = MlpPolicy::with_init_std(acc3(), &[8], 4, 0.3, 1);
    let (mut a, mut b) = (start.clone(), start);
    let ra = s_step(&mut a, obs.as_ref(), mean.as_ref(), &shared, &config, 4);
    let rb = s_step(&mut b, obs.as_ref(), mean.as_ref(), &copied, &config, 4);
    assert_eq!((ra, a.flat_params()), (rb, b.flat_params()));
}
