use super::*;
use crate::bench::dynamics::{SyntheticLinearSystem, extend_window, relative_fm_error};

type Batch = Vec<Vec<(Mat<f64>, Mat<f64>)>>;

/// The window of the default prior over `batch`.
fn window(batch: &Batch) -> SampleWindow {
    let mut w = SampleWindow::new(batch.len(), DynamicsPriorConfig::default().max_samples);
    extend_window(&mut w, batch);
    w
}

fn fit(
    batch: &Batch,
    m: usize,
    prior: &DynamicsPrior,
    reg: f64,
) -> Result<LinearDynamics, DynamicsError> {
    let x: Vec<_> = batch[m].iter().map(|(x, _)| x.as_ref()).collect();
    let u: Vec<_> = batch[m].iter().map(|(_, u)| u.as_ref()).collect();
    fit_dynamics(&x, &u, prior, m, reg)
}

#[test]
fn conditional_fit_matches_scalar_hand_computation() {
    // Points (a, b) with a prior: every step of gauss_fit_joint_prior done by hand in 1 + 1 D.
    let pts = Mat::from_fn(3, 2, |i, j| [[0.0, 1.0], [1.0, 2.5], [2.0, 5.5]][i][j]);
    let prior = NiwPrior {
        mu0: Col::from_fn(2, |i| [1.5, 2.0][i]),
        phi: Mat::from_fn(2, 2, |i, j| [[2.0, 0.5], [0.5, 1.0]][i][j]),
        m: 0.5,
        n0: 1.5,
    };
    let mut fit = ConditionalFit::new(3, 2, 1);
    fit.fit(pts.as_ref(), Some(&prior), 0.1).unwrap();
    let (gain, bias, cov) = (&fit.gain, &fit.bias, &fit.cov);
    let (ma, mb) = (1.0, 3.0);
    let (saa, sab, sbb) = (2.0 / 3.0, 4.5 / 3.0, 10.5 / 3.0);
    let w = 3.0 * 0.5 / 3.5;
    let (da, db) = (ma - 1.5, mb - 2.0);
    let aa = (3.0 * saa + 2.0 + w * da * da) / 4.5 + 0.1;
    let ab = (3.0 * sab + 0.5 + w * da * db) / 4.5;
    let bb = (3.0 * sbb + 1.0 + w * db * db) / 4.5;
    assert!((gain[(0, 0)] - ab / aa).abs() < 1e-12);
    assert!((bias[0] - (mb - ab / aa * ma)).abs() < 1e-12);
    assert!((cov[(0, 0)] - (bb - ab * ab / aa)).abs() < 1e-12);
}

#[test]
fn fit_recovers_linear_system_with_error_falling_in_n() {
    let sys = SyntheticLinearSystem::random(4, 2, 0.05, 1);
    let errors: Vec<(f64, f64)> = [6, 24, 96]
        .iter()
        .map(|&n| {
            let batch = sys.sample_conditions(1, n, 10, 1.0, n as u64);
            let mut prior = DynamicsPrior::new(DynamicsPriorConfig::default(), 2);
            prior.update(&window(&batch)).unwrap();
            let dynamics = fit(&batch, 0, &prior, 1e-6).unwrap();
            let fv_err = dynamics.fv[..9]
                .iter()
                .map(|f| (f - &sys.c).norm_l2())
                .sum::<f64>()
                / 9.0;
            (relative_fm_error(&dynamics, sys.fm().as_ref()), fv_err)
        })
        .collect();
    assert!(
        errors[0].0 > errors[1].0 && errors[1].0 > errors[2].0,
        "F errors {errors:?}"
    );
    assert!(errors[0].1 > errors[2].1, "f errors {errors:?}");
    assert!(
        errors[2].0 < 0.05 && errors[2].1 < 0.05,
        "errors {errors:?}"
    );
}

#[test]
fn prior_keeps_fit_with_fewer_samples_than_dimensions_well_posed() {
    let (dx, du, n) = (6, 2, 3);
    let sys = SyntheticLinearSystem::random(dx, du, 0.01, 4);
    // Condition 1 has many samples, condition 0 only n < dX + dU.
    let mut batch = sys.sample_conditions(2, 20, 12, 1.0, 5);
    batch[0].truncate(n);
    let unfitted = DynamicsPrior::new(DynamicsPriorConfig::default(), 6);
    assert!(matches!(
        fit(&batch, 0, &unfitted, 0.0),
        Err(DynamicsError::NotPositiveDefinite { t: 0 })
    ));
    let mut prior = DynamicsPrior::new(DynamicsPriorConfig::default(), 6);
    prior.update(&window(&batch)).unwrap();
    let dynamics = fit(&batch, 0, &prior, 0.0).unwrap();
    let err = relative_fm_error(&dynamics, sys.fm().as_ref());
    assert!(err < 0.1, "F error with prior {err}");
    for s in &dynamics.dyn_covar[..11] {
        assert!((0..dx).all(|i| s[(i, i)] > 0.0) && (s - s.transpose()).norm_max() < 1e-12);
    }
}

#[test]
fn chunked_grouped_priors_equal_one_inference_per_step() {
    let sys = SyntheticLinearSystem::random(3, 2, 0.05, 20);
    let batch = sys.sample_conditions(2, 6, 12, 0.5, 21);
    let mut prior = DynamicsPrior::new(DynamicsPriorConfig::default(), 22);
    prior.update(&window(&batch)).unwrap();
    let (n, steps) = (6, 11);
    let pts = Mat::from_fn(n * steps, 8, |r, j| {
        let (x, u) = &batch[0][r % n];
        let mut row = Col::zeros(8);
        write_transition(x.as_ref(), u.as_ref(), r / n, row.as_mut());
        row[j]
    });
    let mut priors = ScaledPriors::new(prior.gmm(), pts.as_ref(), n, 2.0).unwrap();
    let mut prior2 = prior.clone();
    prior2.config.strength = 2.0;
    for t in [0, 3, 10, 9, 1] {
        let one = prior2.eval(pts.as_ref().subrows(t * n, n)).unwrap();
        let grouped = priors.get(t).unwrap();
        assert!(
            (&one.mu0 - &grouped.mu0).norm_max() < 1e-12,
            "μ0 at t = {t}"
        );
        assert!(
            (&one.phi - &grouped.phi).norm_max() < 1e-10 * one.phi.norm_max(),
            "Φ at t = {t}"
        );
        assert_eq!((one.m, one.n0), (grouped.m, grouped.n0));
    }
}

#[test]
fn initial_state_is_the_niw_posterior_of_this_condition() {
    let sys = SyntheticLinearSystem::random(3, 1, 0.01, 8);
    let batch = sys.sample_conditions(2, 5, 4, 0.3, 9);
    let mut prior = DynamicsPrior::new(DynamicsPriorConfig::default(), 1);
    prior.update(&window(&batch)).unwrap();
    let dynamics = fit(&batch, 1, &prior, 1e-6).unwrap();
    let x0: Vec<_> = batch[1].iter().map(|(x, _)| x.as_ref()).collect();
    let (mean, var) = initial_moments(&x0);
    assert!((&dynamics.x0_mean - &mean).norm_max() < 1e-15);
    // The stored x_0's are this batch, so μ0 = mean and Φ = n0·S: x0_cov = S.
    for i in 0..3 {
        assert!((dynamics.x0_cov[(i, i)] / var[i] - 1.0).abs() < 1e-12);
    }
    let unfitted = DynamicsPrior::new(DynamicsPriorConfig::default(), 1);
    let plain = fit(&batch, 1, &unfitted, 1e-6).unwrap();
    assert!((&plain.x0_cov - &dynamics.x0_cov).norm_max() < 1e-12);
}

#[test]
fn the_window_keeps_the_most_recent_max_samples_per_condition() {
    let sys = SyntheticLinearSystem::random(2, 1, 0.01, 3);
    let batch = sys.sample_conditions(2, 7, 5, 0.1, 4);
    let config = DynamicsPriorConfig {
        max_samples: 5,
        min_samples_per_cluster: 10,
        ..Default::default()
    };
    let mut window = SampleWindow::new(2, config.max_samples);
    let (early, late) = batch[1].split_at(2);
    extend_window(&mut window, &[batch[0].clone(), early.to_vec()]);
    assert_eq!((window.count(0), window.count(1)), (5, 2));
    let mut prior = DynamicsPrior::new(config, 0);
    prior.update(&window).unwrap();
    for (x, u) in late {
        window.push(1, x.clone(), u.clone());
    }
    assert_eq!((window.count(0), window.count(1)), (5, 5));
    prior.update(&window).unwrap();
    // 10 trajectories × 4 transitions / 10 per cluster.
    assert_eq!(prior.gmm().num_clusters(), 4);
    let p0 = prior.initial_state(0).unwrap();
    let newest: Vec<_> = batch[0][2..].iter().map(|(x, _)| x.as_ref()).collect();
    assert!((&p0.mu0 - initial_moments(&newest).0).norm_max() < 1e-15);
}

#[test]
fn conditions_in_parallel_equal_sequential_fits() {
    let sys = SyntheticLinearSystem::random(5, 2, 0.02, 10);
    let batch = sys.sample_conditions(3, 8, 6, 0.5, 11);
    let mut prior = DynamicsPrior::new(DynamicsPriorConfig::default(), 12);
    prior.update(&window(&batch)).unwrap();
    let xs: Vec<Vec<_>> = batch
        .iter()
        .map(|s| s.iter().map(|(x, _)| x.as_ref()).collect())
        .collect();
    let us: Vec<Vec<_>> = batch
        .iter()
        .map(|s| s.iter().map(|(_, u)| u.as_ref()).collect())
        .collect();
    let conds: Vec<_> = xs
        .iter()
        .zip(&us)
        .map(|(x, u)| ConditionSamples { x, u })
        .collect();
    let all = fit_dynamics_conditions(&conds, &prior, 1e-6).unwrap();
    for (m, d) in all.iter().enumerate() {
        let one = fit(&batch, m, &prior, 1e-6).unwrap();
        assert!(d.fm.iter().zip(&one.fm).all(|(a, b)| a == b));
        assert_eq!(d.x0_cov, one.x0_cov);
    }
    assert!(matches!(
        fit_dynamics(&xs[0][..1], &us[0][..1], &prior, 0, 0.0),
        Err(DynamicsError::TooFewSamples(1))
    ));
}
