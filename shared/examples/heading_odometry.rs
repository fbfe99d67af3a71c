//! Whether the heading can be dead-reckoned from the six rod-axis accelerometers, behind
//! docs/results/low-runs.md ("Dead-reckoning the heading"). A robot that rolls over its edges
//! and never spins about the vertical turns only by tilting, so its yaw would follow from the
//! path of gravity in its own frame: each control step the estimate is turned by the smallest
//! rotation (times GAIN) that brings the measured gravity direction to the vertical. The body
//! frame is the rods' axes at the start; gravity in it is the least-squares fit of the six
//! readings (or, with `true-gravity`, the true vertical, the estimate's floor). Prints, per run of
//! the certificate's kind of robots (60 s, 0.25 σ, uncalibrated), the yaw the robot turned
//! (the best rotation of its rod axes) and the estimate's yaw error at the end.
//!
//! `cargo run --release -p tt4-shared --example heading_odometry -- POLICY ROBOTS GAIN
//! [true-gravity]`
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use rayon::prelude::*;
use tt4_shared::certificate::{CertificateConfig, RobotSet};
use tt4_shared::config::TrainConfig;
use tt4_shared::controller::policy::PolicyController;
use tt4_shared::evaluation::heading_cost;
use tt4_shared::geometry::BELT;
use tt4_shared::mlp::{DeploymentConfig, MlpPolicy};
use tt4_shared::rollout::{Rollout, RolloutOptions};
use tt4_shared::seed::rollout_rng;
use tt4_shared::sim::Simulator;
use tt4_shared::sim::sensors::{acc6_readings, sensing_axes};

/// The rods' axes (world frame).
fn axes(sim: &Simulator) -> [Vector3<f64>; 6] {
    sensing_axes(sim).map(|f| Vector3::from(f.axis))
}

/// The rotation that best maps `from[r]` onto `to[r]` (Kabsch).
fn fit_rotation(from: &[Vector3<f64>; 6], to: &[Vector3<f64>; 6]) -> Rotation3<f64> {
    let h: Matrix3<f64> = from.iter().zip(to).map(|(f, t)| t * f.transpose()).sum();
    Rotation3::from_matrix_eps(&h, 1e-12, 100, Rotation3::identity())
}

/// The rotation's turn about the vertical (rad).
fn yaw(r: &Rotation3<f64>) -> f64 {
    let m = r.matrix();
    (m[(1, 0)] - m[(0, 1)]).atan2(m[(0, 0)] + m[(1, 1)])
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let policy = MlpPolicy::load_saved(&a[1]).expect("a saved policy");
    let robots: usize = a[2].parse().expect("ROBOTS: a count");
    let gain: f64 = a[3].parse().expect("GAIN: a number");
    let true_gravity = a.get(4).is_some_and(|s| s == "true-gravity");
    let sim_cfg = TrainConfig::default().sim;
    let set = RobotSet::draw(
        &sim_cfg,
        &CertificateConfig::default(),
        &DeploymentConfig::none(),
        7,
        0x0d0,
        robots,
    )
    .unwrap();
    let obs = policy.obs_space().clone();
    let jobs: Vec<(usize, usize)> = (0..set.robots().len())
        .flat_map(|i| BELT.iter().map(move |&b| (i, b)))
        .collect();
    // Per run: cell, distance (m), yaw turned and the estimate's error at the end (degrees).
    let rows: Vec<(Option<usize>, f64, f64, f64)> = jobs
        .par_iter()
        .map(|&(i, base)| {
            let robot = set.robots()[i].robot.run(0);
            let settled = Simulator::settled_on(&sim_cfg, base).unwrap();
            let mut sim = robot.build(&settled);
            let cost = heading_cost(&sim_cfg);
            let opts = RolloutOptions {
                steps: 600,
                obs_noise_std: 0.0,
            };
            let mut rng = rollout_rng(3, u64::MAX, base as u64, i as u64);
            let mut ctl = PolicyController::with_noise(policy.clone(), 0.25);
            let start = axes(&sim);
            // The six readings are the start axes times the specific force in the start frame.
            let a0 = nalgebra::Matrix6x3::from_fn(|r, k| start[r][k]);
            let normal = (a0.transpose() * a0)
                .try_inverse()
                .expect("the rods span space");
            let (mut estimate, mut last) = (Rotation3::identity(), (0.0, 0.0));
            let up = Vector3::z();
            let mut observe = |t: usize, s: &Simulator| {
                if t == 0 {
                    return;
                }
                let truth = fit_rotation(&start, &axes(s));
                let gravity = if true_gravity {
                    truth.inverse() * up
                } else {
                    normal * a0.transpose() * nalgebra::Vector6::from(acc6_readings(s))
                };
                let v = estimate * gravity.normalize();
                if let Some(axis) = Unit::try_new(v.cross(&up), 1e-9) {
                    let angle = v.cross(&up).norm().atan2(v.z) * gain;
                    estimate = Rotation3::from_axis_angle(&axis, angle) * estimate;
                }
                last = (yaw(&truth), yaw(&(truth * estimate.inverse())));
            };
            let summary = Rollout::new(&obs, &cost, opts)
                .on_robot(&robot)
                .observed(&mut observe)
                .run(&mut sim, &mut ctl, &mut rng);
            let cell = set.robots()[i].cell;
            (
                cell,
                summary.distance_m,
                last.0.to_degrees(),
                last.1.to_degrees(),
            )
        })
        .collect();
    for r in &rows {
        println!(
            "cell {:?} distance {:6.2} m  yaw turned {:7.1}°  error at 60 s {:7.1}°",
            r.0, r.1, r.2, r.3
        );
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "median over {} runs: |yaw turned| {:.1}°, |estimate's error| {:.1}°",
        rows.len(),
        median(rows.iter().map(|r| r.2.abs()).collect()),
        median(rows.iter().map(|r| r.3.abs()).collect())
    );
}
