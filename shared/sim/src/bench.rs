//! `tt4-cluster bench sim`: physics steps per second on one core for the TT-4 on flat and rough
//! ground, against a bare rapier world of the same six capsules without cables, measured in one run.

use crate::controller::Controller;
use crate::controller::hand::HandEngineered;
use crate::params::{SimConfig, TerrainKind};
use crate::sim::Simulator;
use crate::state::STATE_DIM;
use std::time::Instant;

/// Steps/s figures of one run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SimBenchReport {
    pub flat_steps_per_s: f64,
    pub rough_steps_per_s: f64,
    pub bare_steps_per_s: f64,
    /// bare / flat: the cost of our cables, motors, kinematics and checks on top of rapier.
    pub overhead_ratio: f64,
    /// Flat ground with the cables anchored on the rod axes (`cable_anchor_radius_m = 0`, the
    /// model before the end-cap anchors), and flat / this: what the anchors cost.
    pub flat_axis_steps_per_s: f64,
    pub anchor_speed_ratio: f64,
    pub physics_steps: usize,
    pub repeats: usize,
}

/// Runs the hand-engineered gait for `steps` physics steps; returns steps/s.
fn gait_steps_per_s(config: &SimConfig, steps: usize) -> f64 {
    let mut sim = Simulator::settled_on(config, 0).expect("valid default config");
    let mut hand = HandEngineered::new(config);
    let substeps = config.sim.substeps();
    let mut x = [0.0; STATE_DIM];
    let mut u = [0.0; 24];
    let t0 = Instant::now();
    for s in 0..steps {
        if s % substeps == 0 {
            sim.write_state(&mut x);
            hand.act(s / substeps, &x, &[], &[0.0; 24], &mut u);
            sim.set_targets(&u);
        }
        sim.step_physics();
    }
    assert!(sim.invalid().is_none(), "benchmark rollout blew up");
    steps as f64 / t0.elapsed().as_secs_f64()
}

/// The same six capsules dropped at the settled pose, stepped by rapier alone.
fn bare_steps_per_s(config: &SimConfig, steps: usize) -> f64 {
    let mut sim = Simulator::settled_on(config, 0).expect("valid default config");
    sim.clear_user_forces();
    let t0 = Instant::now();
    for _ in 0..steps {
        sim.step_rapier_only();
    }
    steps as f64 / t0.elapsed().as_secs_f64()
}

/// Best of `repeats` runs of `steps` physics steps each, per configuration, interleaved so that
/// machine noise hits all four alike.
pub fn run(steps: usize, repeats: usize) -> SimBenchReport {
    let flat = SimConfig::default();
    let mut rough = SimConfig::default();
    rough.sim.terrain.kind = TerrainKind::Rough;
    let mut axis = SimConfig::default();
    axis.robot.cable_anchor_radius_m = 0.0;
    let (mut f, mut r, mut b, mut a) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for _ in 0..repeats {
        f = f.max(gait_steps_per_s(&flat, steps));
        a = a.max(gait_steps_per_s(&axis, steps));
        r = r.max(gait_steps_per_s(&rough, steps));
        b = b.max(bare_steps_per_s(&flat, steps));
    }
    SimBenchReport {
        flat_steps_per_s: f,
        rough_steps_per_s: r,
        bare_steps_per_s: b,
        overhead_ratio: b / f,
        flat_axis_steps_per_s: a,
        anchor_speed_ratio: f / a,
        physics_steps: steps,
        repeats,
    }
}
