//! The physics step against the model, behind docs/BENCHMARKS.md ("The physics step"): for each
//! step size, the settled statics on the six belt bases against 1 ms (largest node offset, mm;
//! largest cable tension difference, % of the 1-ms tension), the hand gait (nominal window, as
//! `up` evaluates it) and a saved policy (its own robot profile) over 60 s from each base, and
//! the physics steps per second of one core.
//!
//! `cargo run --release -p tt4-shared --example step_size -- POLICY [DT_MS ...]`
//! (default step sizes 0.5, 1, 2 and 2.5 ms).

use std::time::Instant;
use tt4_shared::controller::hand::HandEngineered;
use tt4_shared::evaluation::{Deployment, controller_on_robot, policy_on_robot};
use tt4_shared::geometry::BELT;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::{Perturbation, RandomizationConfig};
use tt4_shared::sim::Simulator;

fn with_step(mut config: SimConfig, dt_ms: f64) -> SimConfig {
    config.sim.dt_s = dt_ms * 1e-3;
    config
}

/// Settled nodes (m) and tensions (N) on each belt base.
fn statics(config: &SimConfig) -> Vec<(Vec<[f64; 3]>, Vec<f64>)> {
    BELT.iter()
        .map(|&base| {
            let sim = Simulator::settled_on(config, base).expect("settles");
            (sim.nodes().to_vec(), sim.tensions().to_vec())
        })
        .collect()
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let Some(path) = a.get(1) else {
        eprintln!("usage: step_size POLICY [DT_MS ...]");
        std::process::exit(2);
    };
    let policy = MlpPolicy::load_saved(path).expect("a saved policy");
    let steps_ms: Vec<f64> = if a.len() > 2 {
        a[2..]
            .iter()
            .map(|s| s.parse().expect("DT_MS: a step in ms"))
            .collect()
    } else {
        vec![0.5, 1.0, 2.0, 2.5]
    };
    let trained = policy.profile.as_ref().map_or_else(
        || tt4_shared::config::TrainConfig::default().sim,
        |p| p.sim.clone(),
    );
    let baselines = SimConfig::default().for_baselines();
    let reference = statics(&with_step(trained.clone(), 1.0));
    let obs = ObservationSpace::acc6();
    let nominal = Perturbation::draw(&RandomizationConfig::default(), 0);
    println!(
        "dt (ms) | node offset (mm) | tension diff (%) | hand (m, faces) | policy (m, faces) | steps/s"
    );
    for dt_ms in steps_ms {
        let config = with_step(trained.clone(), dt_ms);
        let (mut offset_mm, mut tension_pct) = (0.0f64, 0.0f64);
        for ((nodes, tensions), (ref_nodes, ref_tensions)) in
            statics(&config).iter().zip(&reference)
        {
            for (p, q) in nodes.iter().zip(ref_nodes) {
                let d = (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>().sqrt();
                offset_mm = offset_mm.max(1e3 * d);
            }
            for (t, r) in tensions.iter().zip(ref_tensions) {
                tension_pct = tension_pct.max(100.0 * (t - r).abs() / r.max(1.0));
            }
        }
        let hand_config = with_step(baselines.clone(), dt_ms);
        let (mut hand_m, mut hand_faces, mut policy_m, mut policy_faces) = (0.0, 0.0, 0.0, 0.0);
        let n = BELT.len() as f64;
        let started = Instant::now();
        for &base in &BELT {
            let mut hand = HandEngineered::new(&hand_config);
            let s = controller_on_robot(&hand_config, &mut hand, &obs, base, 60.0, 0, &nominal)
                .expect("settles");
            hand_m += s.distance_m / n;
            hand_faces += s.transitions() as f64 / n;
            let s = policy_on_robot(
                &config,
                &policy,
                base,
                60.0,
                0,
                &nominal,
                &Deployment::default(),
            )
            .expect("runs");
            policy_m += s.distance_m / n;
            policy_faces += s.transitions() as f64 / n;
        }
        let steps = 2.0 * n * (60.0 + config.sim.settle_s) / config.sim.dt_s;
        let per_s = steps / started.elapsed().as_secs_f64();
        println!(
            "{dt_ms:>7} | {offset_mm:>16.2} | {tension_pct:>16.2} | {hand_m:>6.2} {hand_faces:>5.1}   | {policy_m:>6.2} {policy_faces:>5.1}     | {per_s:>7.0}"
        );
    }
}
