use super::*;

fn example() -> LinearGaussian {
    let (t_, nx, nu) = (3, 4, 2);
    let gain = (0..t_)
        .map(|t| Mat::from_fn(nu, nx, |i, j| (t + 1) as f64 * 0.1 * (i as f64 - j as f64)))
        .collect();
    let bias = (0..t_)
        .map(|t| Col::from_fn(nu, |i| t as f64 + 0.5 * i as f64))
        .collect();
    let cov = (0..t_)
        .map(|t| Mat::from_fn(nu, nu, |i, j| if i == j { 2.0 + t as f64 } else { 0.5 }))
        .collect();
    LinearGaussian::from_parts(gain, bias, cov).unwrap()
}

#[test]
fn factors_stay_in_sync_through_every_way_in() {
    let lg = example();
    // The factors a producer computed are kept as they are …
    let kept = LinearGaussian::from_factors(
        lg.gain.clone(),
        lg.bias.clone(),
        lg.cov().to_vec(),
        lg.chol_cov().to_vec(),
        lg.inv_cov().to_vec(),
    )
    .unwrap();
    assert_eq!(kept.chol_cov(), lg.chol_cov());
    // … but factors of another matrix are refused.
    let mut other = lg.chol_cov().to_vec();
    other[1][(1, 1)] *= 1.5;
    let e = LinearGaussian::from_factors(
        lg.gain.clone(),
        lg.bias.clone(),
        lg.cov().to_vec(),
        other,
        lg.inv_cov().to_vec(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("t = 1"), "{e}");
    // A new Σ_t brings its own factors.
    let mut changed = lg.clone();
    changed
        .set_cov(2, Mat::from_fn(2, 2, |i, j| if i == j { 9.0 } else { 0.0 }))
        .unwrap();
    assert_eq!(changed.chol_cov()[2][(0, 0)], 3.0);
    assert_eq!(changed.inv_cov()[2][(1, 1)], 1.0 / 9.0);
    assert!(changed.set_cov(0, Mat::zeros(2, 2)).is_err());
}

#[test]
fn factors_reconstruct_covariance_and_inverse() {
    let lg = example();
    for t in 0..lg.horizon {
        let l = &lg.chol_cov[t];
        let llt = l * l.transpose();
        let eye = &lg.cov[t] * &lg.inv_cov[t];
        for i in 0..2 {
            for j in 0..2 {
                assert!((llt[(i, j)] - lg.cov[t][(i, j)]).abs() < 1e-12);
                let id = if i == j { 1.0 } else { 0.0 };
                assert!((eye[(i, j)] - id).abs() < 1e-12);
            }
        }
        assert_eq!(l[(0, 1)], 0.0, "factor must be lower triangular");
        let det: f64 = lg.cov[t][(0, 0)] * lg.cov[t][(1, 1)] - 0.25;
        assert!((lg.log_det_cov(t) - det.ln()).abs() < 1e-12);
    }
}

#[test]
fn act_is_gain_times_state_plus_bias_plus_factor_times_noise() {
    let lg = example();
    let x = [1.0, -2.0, 0.5, 3.0];
    let noise = [0.3, -1.2];
    let mut u = [0.0; 2];
    lg.act(1, &x, &noise, &mut u);
    for (i, ui) in u.iter().enumerate() {
        let mut want = lg.bias[1][i];
        for (j, xj) in x.iter().enumerate() {
            want += lg.gain[1][(i, j)] * xj;
        }
        for (j, nj) in noise.iter().enumerate() {
            want += lg.chol_cov[1][(i, j)] * nj;
        }
        assert!((ui - want).abs() < 1e-12);
    }
}

#[test]
fn constant_controller_has_zero_gain_and_isotropic_covariance() {
    let lg = LinearGaussian::constant(5, 3, 2, &[0.6, 0.7], 0.04);
    let mut u = [0.0; 2];
    lg.act(4, &[9.0, 9.0, 9.0], &[1.0, -1.0], &mut u);
    assert!((u[0] - 0.8).abs() < 1e-12 && (u[1] - 0.5).abs() < 1e-12);
    assert!((lg.inv_cov[2][(1, 1)] - 25.0).abs() < 1e-12);
}

#[test]
fn flat_round_trip_preserves_controller() {
    let lg = example();
    let mut flat = vec![0.0; LinearGaussian::flat_len(3, 4, 2)];
    assert_eq!(flat.len(), 3 * (8 + 2 + 4));
    lg.write_flat(&mut flat);
    // Row-major K: entry (1, 0) of K_0 sits at index 1·dX + 0.
    assert_eq!(flat[4], lg.gain[0][(1, 0)]);
    let back = LinearGaussian::from_flat(3, 4, 2, &flat).unwrap();
    for t in 0..3 {
        assert_eq!(back.gain[t], lg.gain[t]);
        assert_eq!(back.bias[t], lg.bias[t]);
        assert_eq!(back.cov[t], lg.cov[t]);
        assert!((&back.chol_cov[t] - &lg.chol_cov[t]).norm_max() < 1e-15);
    }
}

#[test]
fn from_flat_rejects_bad_input() {
    let lg = example();
    let mut flat = vec![0.0; LinearGaussian::flat_len(3, 4, 2)];
    lg.write_flat(&mut flat);
    assert!(matches!(
        LinearGaussian::from_flat(3, 4, 2, &flat[1..]),
        Err(LinearGaussianError::FlatLength { .. })
    ));
    let mut bad = flat.clone();
    bad[14 + 10] = -5.0; // Σ_1[0][0] < 0
    assert_eq!(
        LinearGaussian::from_flat(3, 4, 2, &bad).unwrap_err(),
        LinearGaussianError::NotPositiveDefinite { t: 1 }
    );
    let mut nan = flat;
    nan[30] = f64::NAN;
    assert_eq!(
        LinearGaussian::from_flat(3, 4, 2, &nan).unwrap_err(),
        LinearGaussianError::NonFinite { t: 2 }
    );
}
