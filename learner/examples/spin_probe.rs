//! The robot's spin about the vertical while a policy rolls it, behind the training cost's
//! `spin_weight` (docs/results/low-runs.md, "Charging the spin"): per belt base, 60 s of the
//! policy at 0.25 σ on the nominal robot of the embedded defaults, the spin ω_z = L_z / I_zz of
//! every control step ([`spin_about_vertical`]: its mean, its RMS, the RMS of its 1-s means and
//! its integral) beside the turn of the belt's heading over the run.
//!
//! `cargo run --release -p tt4-learner --example spin_probe -- POLICY`
use tt4_learner::cost_expansion::spin_about_vertical;
use tt4_shared::config::TrainConfig;
use tt4_shared::controller::policy::PolicyController;
use tt4_shared::evaluation::heading_cost;
use tt4_shared::geometry::BELT;
use tt4_shared::geometry::belt_heading;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::rollout::{Rollout, RolloutOptions};
use tt4_shared::seed::rollout_rng;
use tt4_shared::sim::Simulator;
use tt4_shared::state::node_positions;
use tt4_shared::state::{NODES, STATE_DIM};

fn main() {
    let path = std::env::args()
        .nth(1)
        .expect("POLICY: a saved policy file");
    let policy = MlpPolicy::load_saved(&path).expect("a saved policy");
    let sim_cfg = TrainConfig::default().sim;
    let obs = policy.obs_space().clone();
    for base in BELT {
        let mut sim = Simulator::settled_on(&sim_cfg, base).unwrap();
        let cost = heading_cost(&sim_cfg);
        let opts = RolloutOptions {
            steps: 600,
            obs_noise_std: 0.0,
        };
        let mut rng = rollout_rng(3, u64::MAX, base as u64, 0);
        let mut ctl = PolicyController::with_noise(policy.clone(), 0.25);
        let mut w = Vec::new();
        let mut yaws = Vec::new();
        let mut jac = [0.0; 2 * 3 * NODES];
        let mut x = [0.0; STATE_DIM];
        let mut observe = |_t: usize, s: &Simulator| {
            s.write_state(&mut x);
            w.push(spin_about_vertical(&x, &mut jac));
            let h = belt_heading(&node_positions(&x));
            yaws.push(h[1].atan2(h[0]));
        };
        let summary = Rollout::new(&obs, &cost, opts)
            .observed(&mut observe)
            .run(&mut sim, &mut ctl, &mut rng);
        let n = w.len() as f64;
        let mean = w.iter().sum::<f64>() / n;
        let rms = (w.iter().map(|v| v * v).sum::<f64>() / n).sqrt();
        // 1-s means of ω_z: the slow part.
        let slow: Vec<f64> = w
            .chunks(10)
            .map(|c| c.iter().sum::<f64>() / c.len() as f64)
            .collect();
        let slow_rms = (slow.iter().map(|v| v * v).sum::<f64>() / slow.len() as f64).sqrt();
        // The heading's steps, each wrapped into [−π, π).
        let (pi, tau) = (std::f64::consts::PI, std::f64::consts::TAU);
        let unwrapped: f64 = yaws
            .windows(2)
            .map(|p| (p[1] - p[0] + pi).rem_euclid(tau) - pi)
            .sum();
        println!(
            "base {base:2}: {:6.2} m  ω_z mean {mean:+.4} rms {rms:.3} 1-s rms {slow_rms:.3} rad/s  ∫ω dt {:+7.1}°  yaw turned {:+7.1}°",
            summary.distance_m,
            (mean * n * sim_cfg.sim.control_period_s).to_degrees(),
            unwrapped.to_degrees()
        );
    }
}
