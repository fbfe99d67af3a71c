//! How IMU biases corrupt the cable calibration, and how fitting them with the offsets undoes it
//! (docs/model.md, "Calibrating the offsets"): robots with 5 % cable offsets and accelerometer
//! biases of up to ±B m/s² (uniform per IMU), read at rest on the eight closed faces with
//! 0.05 m/s² of noise per step; the asymmetric part of each estimate's offset error (mm RMS,
//! mean and worst over the robots) with the offsets fitted alone and with the biases.
//!
//! `cargo run --release -p tt4-shared --example imu_bias -- [ROBOTS]`

use tt4_shared::calibration::Calibrator;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::{Perturbation, RandomizationConfig};
use tt4_shared::state::RODS;

fn main() {
    let robots: u64 = std::env::args()
        .nth(1)
        .map(|a| a.parse().expect("ROBOTS: a count"))
        .unwrap_or(10);
    let config = SimConfig::default();
    let l0 = config.robot.nominal_rest_length_m();
    let calibrator = Calibrator::new(&config, l0).expect("the calibrator builds");
    println!(
        "IMU bias bound (m/s²) | offsets alone: mean / worst (mm) | with biases: mean / worst (mm) | bias error, worst (m/s²)"
    );
    for bound in [0.0, 0.05, 0.1, 0.3, 1.0] {
        let ranges = RandomizationConfig {
            asymmetry: 0.05,
            sensor_bias: bound,
            ..Default::default()
        };
        let (mut alone, mut joint, mut bias_error) = (Vec::new(), Vec::new(), 0.0f64);
        for seed in 0..robots {
            let robot = Perturbation::draw(&ranges, seed);
            let truth = robot.rest_offsets_m(l0);
            let readings = calibrator.measure(&robot, 0.05, seed).expect("readings");
            let only = calibrator.estimate(&readings).expect("estimate");
            let both = calibrator
                .estimate_with_imu_bias(&readings)
                .expect("estimate");
            alone.push(1e3 * only.asymmetry_error_m(&truth));
            joint.push(1e3 * both.asymmetry_error_m(&truth));
            let true_bias = robot.sensor_bias(RODS);
            for (e, t) in both.imu_bias_m_per_s2.iter().zip(&true_bias) {
                bias_error = bias_error.max((e - t).abs());
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let worst = |v: &[f64]| v.iter().fold(0.0f64, |m, &x| m.max(x));
        println!(
            "{bound:>21} | {:>14.2} / {:<14.2} | {:>12.2} / {:<13.2} | {bias_error:.3}",
            mean(&alone),
            worst(&alone),
            mean(&joint),
            worst(&joint)
        );
    }
}
