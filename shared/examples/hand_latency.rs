//! The hand-engineered gait under control delay, behind docs/RESULTS.md ("Levers on the
//! latency"): its 60-s distance and faces rolled (mean over the six belt bases) at a fixed delay
//! of 0–200 ms, in the nominal rest-length window where it rolls (as `up` evaluates it).
//!
//! `cargo run --release -p tt4-shared --example hand_latency`

use tt4_shared::controller::hand::HandEngineered;
use tt4_shared::evaluation::heading_cost;
use tt4_shared::geometry::BELT;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::{Perturbation, RandomizationConfig};
use tt4_shared::rollout::{self, RolloutOptions};
use tt4_shared::seed::rollout_rng;
use tt4_shared::sim::Simulator;

fn main() {
    let config = SimConfig::default().for_baselines();
    let steps = (60.0 / config.sim.control_period_s).round() as usize;
    let obs = ObservationSpace::parse("acc6").expect("acc6 is a known space");
    println!("delay (ms) | distance (m) | faces rolled");
    for latency_ms in [0.0, 50.0, 100.0, 150.0, 200.0] {
        let randomization = RandomizationConfig {
            latency_ms: [latency_ms, latency_ms],
            ..Default::default()
        };
        let robot = Perturbation::draw(&randomization, 0);
        let (mut distance_m, mut faces) = (0.0, 0.0);
        for &base in &BELT {
            let mut sim = robot.build(&Simulator::settled_on(&config, base).expect("settles"));
            let mut hand = HandEngineered::new(&config);
            let mut rng = rollout_rng(0, u64::MAX, base as u64, 0);
            let opts = RolloutOptions {
                steps,
                obs_noise_std: 0.0,
            };
            let cost = heading_cost(&config);
            let s = rollout::run_perturbed(
                &mut sim, &mut hand, &obs, &cost, opts, &mut rng, &robot, None,
            );
            distance_m += s.distance_m / BELT.len() as f64;
            faces += s.transitions() as f64 / BELT.len() as f64;
        }
        println!("{latency_ms:>10} | {distance_m:>12.2} | {faces:>12.1}");
    }
}
