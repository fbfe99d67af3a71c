use super::*;
use crate::params::SimConfig;
use crate::randomization::RandomizationConfig;

/// A robot with 5 % cable offsets, read with 0.05 m/s² of noise: its offsets come back to
/// well under a fifth of their size, and a reading set without every face is refused.
#[test]
fn the_offsets_of_an_asymmetric_robot_are_recovered_from_its_readings() {
    let config = SimConfig::tt4_hardware();
    let command = config.robot.nominal_rest_length_m();
    let calibrator = Calibrator::new(&config, command).unwrap();
    let sv = calibrator.singular_values();
    assert_eq!(sv.len(), CABLES);
    assert!(
        sv[CABLES - 1] > 0.5 && sv[CABLES - 2] > 5.0,
        "J has full rank: {sv:?}"
    );
    let ranges = RandomizationConfig {
        asymmetry: 0.05,
        ..Default::default()
    };
    // The asymmetric part of the estimate's error (the common part is pinned, see
    // `estimate`), against the asymmetric part of the offsets.
    let assert_recovered = |robot: &Perturbation, readings: &StaticReadings| {
        let truth = robot.rest_offsets_m(command);
        let error = calibrator
            .estimate(readings)
            .unwrap()
            .asymmetry_error_m(&truth);
        let size = Calibration::none().asymmetry_error_m(&truth);
        assert!(
            error < 0.2 * size,
            "error {error} m for offsets of {size} m"
        );
    };
    let robot = Perturbation::draw(&ranges, 7);
    let readings = measure(&config, &robot, command, 0.05, 1).unwrap();
    assert_eq!(
        readings,
        measure(&config, &robot, command, 0.05, 1).unwrap()
    );
    assert_recovered(&robot, &readings);
    let mut short = readings.clone();
    short.faces.pop();
    assert!(calibrator.estimate(&short).is_err());
    // A robot on which the chord step from a = 0 overshoots (its residual triples): the
    // halved steps still find its offsets (34 cm RMS off without them).
    let three = RandomizationConfig {
        asymmetry: 0.05,
        motor_spread: 0.2,
        latency_ms: [100.0, 100.0],
        ..Default::default()
    };
    let robot = Perturbation::draw(&three, crate::seed::rollout_seed(1, 10, 1, 0));
    let noise_seed = crate::seed::rollout_seed(1, 10, 1, 1);
    let readings = calibrator.measure(&robot, 0.05, noise_seed).unwrap();
    assert_recovered(&robot, &readings);
    // The estimate explains the readings to about their noise (0.05 m/s² per step, averaged
    // over HOLD_STEPS); no correction leaves the asymmetry's tilt in them.
    let estimate = calibrator.estimate(&readings).unwrap();
    let (fitted, n) = calibrator.residual_rms(&readings, &estimate).unwrap();
    let none = Calibration::none();
    let (uncorrected, _) = calibrator.residual_rms(&readings, &none).unwrap();
    assert_eq!(n, CLOSED_FACES.len() * RODS);
    assert!(
        fitted < 0.03 && uncorrected > 10.0 * fitted,
        "{fitted} vs {uncorrected}"
    );
    // The readings know their noise (0.05 m/s² per step over HOLD_STEPS frames), and the fit
    // is explained by it; two faces' readings swapped are explained by nothing.
    let noise = readings.reading_noise_m_per_s2().unwrap();
    let expected = 0.05 / (HOLD_STEPS as f64).sqrt();
    assert!(
        (noise - expected).abs() < 0.3 * expected,
        "{noise} vs {expected}"
    );
    assert_eq!(FitCheck::of(fitted, noise), FitCheck::Explained);
    let mut swapped = readings.clone();
    let (a, b) = (swapped.faces[3].2, swapped.faces[4].2);
    (swapped.faces[3].2, swapped.faces[4].2) = (b, a);
    let misfit = calibrator.estimate(&swapped).unwrap();
    let (residual, _) = calibrator.residual_rms(&swapped, &misfit).unwrap();
    assert_eq!(
        FitCheck::of(residual, noise),
        FitCheck::Unexplained,
        "{residual}"
    );
}

/// The fit's verdict: the readings' noise widens what is explained; NaN explains nothing.
#[test]
fn a_fit_is_judged_beyond_three_times_the_readings_noise() {
    assert_eq!(FitCheck::of(0.02, 0.0), FitCheck::Explained);
    assert_eq!(FitCheck::of(0.2, 0.0), FitCheck::Suspect);
    assert_eq!(FitCheck::of(0.2, 0.05), FitCheck::Explained);
    assert_eq!(FitCheck::of(1.5, 0.0), FitCheck::Unexplained);
    assert_eq!(FitCheck::of(1.5, 0.2), FitCheck::Suspect);
    assert_eq!(FitCheck::of(f64::NAN, 0.0), FitCheck::Unexplained);
}

/// A readings file written before the frames' spread was recorded still reads; its noise is
/// unknown.
#[test]
fn readings_without_their_spread_read_with_unknown_noise() {
    let old = r#"{"command_m": 0.587, "faces": [[0, 0, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]]]}"#;
    let readings: StaticReadings = serde_json::from_str(old).unwrap();
    assert!(readings.frame_std_m_per_s2.is_empty());
    assert_eq!(readings.reading_noise_m_per_s2(), None);
    assert_eq!(readings.faces_without_spread(), [0]);
    assert_eq!(StaticReadings::new(0.587).reading_noise_m_per_s2(), None);
}

/// IMU biases of up to ±0.3 m/s² on a 5 % robot: fitted alone, the offsets absorb them (the
/// estimate's error grows several-fold); fitted with them, the offsets come back as from an
/// unbiased robot and the biases to within 0.05 m/s².
#[test]
fn imu_biases_are_fitted_with_the_offsets() {
    let config = SimConfig::tt4_hardware();
    let command = config.robot.nominal_rest_length_m();
    let calibrator = Calibrator::new(&config, command).unwrap();
    let biased = RandomizationConfig {
        asymmetry: 0.05,
        sensor_bias: 0.3,
        ..Default::default()
    };
    let robot = Perturbation::draw(&biased, 3);
    let truth = robot.rest_offsets_m(command);
    let size = Calibration::none().asymmetry_error_m(&truth);
    let readings = calibrator.measure(&robot, 0.05, 1).unwrap();
    let alone = calibrator.estimate(&readings).unwrap();
    let both = calibrator.estimate_with_imu_bias(&readings).unwrap();
    let (e_alone, e_both) = (
        alone.asymmetry_error_m(&truth),
        both.asymmetry_error_m(&truth),
    );
    assert!(e_both < 0.15 * size, "{e_both} m for offsets of {size} m");
    assert!(
        e_alone > 3.0 * e_both,
        "offsets alone {e_alone} m, with biases {e_both} m"
    );
    assert_eq!(alone.imu_bias_m_per_s2, [0.0; RODS]);
    for (e, t) in both.imu_bias_m_per_s2.iter().zip(robot.sensor_bias(RODS)) {
        assert!((e - t).abs() < 0.05, "bias {e} for {t}");
    }
    let (fitted, _) = calibrator.residual_rms(&readings, &both).unwrap();
    let (offsets_only, _) = calibrator.residual_rms(&readings, &alone).unwrap();
    assert!(
        fitted < 0.03 && offsets_only > 2.0 * fitted,
        "{fitted} vs {offsets_only}"
    );
    // Without biases the joint fit finds none to speak of.
    let unbiased = RandomizationConfig {
        sensor_bias: 0.0,
        ..biased
    };
    let robot = Perturbation::draw(&unbiased, 3);
    let readings = calibrator.measure(&robot, 0.05, 1).unwrap();
    let both = calibrator.estimate_with_imu_bias(&readings).unwrap();
    assert!(
        both.imu_bias_m_per_s2.iter().all(|b| b.abs() < 0.05),
        "{both:?}"
    );
    assert!(both.asymmetry_error_m(&truth) < 0.15 * size);
}

/// The calibrated controller reads the observation without the IMU biases (only the IMU
/// entries) and commands through the offsets.
#[test]
fn a_calibrated_controller_reads_unbiased_imus() {
    struct Echo(Vec<f64>);
    impl Controller for Echo {
        fn name(&self) -> &str {
            "echo"
        }
        fn act(&mut self, _t: usize, _x: &[f64], o: &[f64], _n: &[f64], u: &mut [f64]) {
            self.0 = o.to_vec();
            u.fill(0.6);
        }
    }
    let space = ObservationSpace::acc6_motors();
    let mut calibration = Calibration::none();
    calibration.imu_bias_m_per_s2 = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6];
    calibration.rest_offset_m[2] = 0.01;
    let mut c = Calibrated::new(Echo(Vec::new()), calibration, space);
    let o = [1.0; 30];
    let mut u = [0.0; CABLES];
    c.act(0, &[], &o, &[], &mut u);
    let seen = &c.inner.0;
    assert!((seen[5] - 0.4).abs() < 1e-12 && (seen[0] - 0.9).abs() < 1e-12);
    assert!(
        seen[6..].iter().all(|&v| v == 1.0),
        "the encoders are not IMUs"
    );
    assert!((u[2] - 0.59).abs() < 1e-12 && u[3] == 0.6);
}
