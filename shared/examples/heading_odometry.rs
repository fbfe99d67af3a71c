//! Whether the heading can be dead-reckoned from the six rod-axis accelerometers, behind
//! docs/results/certificate.md ("Dead-reckoning the heading"). A robot that rolls over its edges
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
use rayon::prelude::*;
use tt4_shared::certificate::{CertificateConfig, RobotSet};
use tt4_shared::config::TrainConfig;
use tt4_shared::controller::policy::PolicyController;
use tt4_shared::evaluation::heading_cost;
use tt4_shared::geometry::BELT;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::rollout::{Rollout, RolloutOptions};
use tt4_shared::seed::rollout_rng;
use tt4_shared::sim::Simulator;
use tt4_shared::sim::sensors::{acc6_readings, sensing_axes};

type M3 = [[f64; 3]; 3];
fn mul(a: &M3, b: &M3) -> M3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}
fn mv(a: &M3, v: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| (0..3).map(|k| a[i][k] * v[k]).sum())
}
fn tr(a: &M3) -> M3 {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    a.map(|x| x / n)
}
/// Rotation by `angle` about unit `k` (Rodrigues).
fn rot(k: [f64; 3], angle: f64) -> M3 {
    let (s, c) = angle.sin_cos();
    let kx: M3 = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
    let kk = mul(&kx, &kx);
    std::array::from_fn(|i| {
        std::array::from_fn(|j| (i == j) as u8 as f64 + s * kx[i][j] + (1.0 - c) * kk[i][j])
    })
}
/// The rotation that best maps `from[r]` onto `to[r]` (Kabsch via the polar iteration).
fn fit_rotation(from: &[[f64; 3]; 6], to: &[[f64; 3]; 6]) -> M3 {
    let mut h: M3 = [[0.0; 3]; 3];
    for r in 0..6 {
        for i in 0..3 {
            for j in 0..3 {
                h[i][j] += to[r][i] * from[r][j];
            }
        }
    }
    // Polar decomposition by Newton iteration: R = lim (X + X^-T)/2.
    let mut x = h;
    for _ in 0..30 {
        let inv_t = tr(&inv(&x));
        x = std::array::from_fn(|i| std::array::from_fn(|j| 0.5 * (x[i][j] + inv_t[i][j])));
    }
    x
}
fn inv(a: &M3) -> M3 {
    let c = |i: usize, j: usize| {
        a[(i + 1) % 3][(j + 1) % 3] * a[(i + 2) % 3][(j + 2) % 3]
            - a[(i + 1) % 3][(j + 2) % 3] * a[(i + 2) % 3][(j + 1) % 3]
    };
    let det = (0..3).map(|j| a[0][j] * c(0, j)).sum::<f64>();
    std::array::from_fn(|i| std::array::from_fn(|j| c(j, i) / det))
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let policy = MlpPolicy::load_saved(&a[1]).expect("a saved policy");
    let robots: usize = a[2].parse().expect("ROBOTS: a count");
    let gain: f64 = a[3].parse().expect("GAIN: a number");
    let true_gravity = a.get(4).is_some_and(|s| s == "true-gravity");
    let sim_cfg = TrainConfig::default().sim;
    let set = RobotSet::draw(&sim_cfg, &CertificateConfig::default(), 7, 0x0d0, robots).unwrap();
    let obs = ObservationSpace::parse(policy.obs_space()).unwrap();
    let jobs: Vec<(usize, usize)> = (0..set.robots().len())
        .flat_map(|i| BELT.iter().map(move |&b| (i, b)))
        .collect();
    let rows: Vec<(Option<usize>, f64, f64, f64, f64)> = jobs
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
            let a0: [[f64; 3]; 6] = sensing_axes(&sim).map(|f| f.axis);
            let mut r_est: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
            let mut worst = 0.0f64;
            let mut last = (0.0, 0.0);
            let mut observe = |t: usize, s: &Simulator| {
                if t == 0 {
                    return;
                }
                let acc = acc6_readings(s);
                // Least-squares specific force in the start frame: rows a0[r].
                let mut ata: M3 = [[0.0; 3]; 3];
                let mut atb = [0.0; 3];
                for r in 0..6 {
                    for i in 0..3 {
                        atb[i] += a0[r][i] * acc[r];
                        for j in 0..3 {
                            ata[i][j] += a0[r][i] * a0[r][j];
                        }
                    }
                }
                let now0: [[f64; 3]; 6] = sensing_axes(s).map(|f| f.axis);
                let f = if true_gravity {
                    mv(&tr(&fit_rotation(&a0, &now0)), [0.0, 0.0, 1.0])
                } else {
                    mv(&inv(&ata), atb)
                };
                let v = norm(mv(&r_est, norm(f)));
                let axis = cross(v, [0.0, 0.0, 1.0]);
                let s_ = dot(axis, axis).sqrt();
                if s_ > 1e-9 {
                    let angle = s_.atan2(v[2]) * gain;
                    r_est = mul(&rot(axis.map(|x| x / s_), angle), &r_est);
                }
                let now: [[f64; 3]; 6] = sensing_axes(s).map(|f| f.axis);
                let r_true = fit_rotation(&a0, &now);
                let d = mul(&r_true, &tr(&r_est));
                let e = (d[1][0] - d[0][1]).atan2(d[0][0] + d[1][1]);
                worst = worst.max(e.abs());
                last = (
                    e,
                    (r_true[1][0] - r_true[0][1]).atan2(r_true[0][0] + r_true[1][1]),
                );
            };
            let summary = Rollout::new(&obs, &cost, opts)
                .on_robot(&robot)
                .observed(&mut observe)
                .run(&mut sim, &mut ctl, &mut rng);
            (
                set.robots()[i].cell,
                summary.distance_m,
                last.1.to_degrees(),
                last.0.to_degrees(),
                worst.to_degrees(),
            )
        })
        .collect();
    for r in &rows {
        println!(
            "cell {:?} distance {:6.2} m  true yaw {:7.1}°  error at 60 s {:7.1}°  worst {:6.1}°",
            r.0, r.1, r.2, r.3, r.4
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
