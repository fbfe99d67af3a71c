//! The hand-engineered gait under control delay, behind docs/results/sim-to-real.md ("Levers on the
//! latency"): its 60-s distance and faces rolled (mean over the six belt bases) at a fixed delay
//! of 0–200 ms, in the nominal rest-length window where it rolls (as `up` evaluates it).
//!
//! `cargo run --release -p tt4-shared --example hand_latency`

use tt4_shared::controller::hand::HandEngineered;
use tt4_shared::evaluation::controller_on_robot;
use tt4_shared::geometry::BELT;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::{Perturbation, RandomizationConfig};

fn main() {
    let config = SimConfig::default().for_baselines();
    let obs = ObservationSpace::acc6();
    println!("delay (ms) | distance (m) | faces rolled");
    for latency_ms in [0.0, 50.0, 100.0, 150.0, 200.0] {
        let randomization = RandomizationConfig {
            latency_ms: [latency_ms, latency_ms],
            ..Default::default()
        };
        let robot = Perturbation::draw(&randomization, 0);
        let (mut distance_m, mut faces) = (0.0, 0.0);
        for &base in &BELT {
            let mut hand = HandEngineered::new(&config);
            let s = controller_on_robot(&config, &mut hand, &obs, base, 60.0, 0, &robot)
                .expect("settles");
            distance_m += s.distance_m / BELT.len() as f64;
            faces += s.transitions() as f64 / BELT.len() as f64;
        }
        println!("{latency_ms:>10} | {distance_m:>12.2} | {faces:>12.1}");
    }
}
