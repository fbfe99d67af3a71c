//! The rods turn with the structure, as on the TT-4, instead of spinning about their own axes like
//! ball casters: bounds on the axial spin and on the cable wind-up (twist) during a 60-s policy
//! rollout and the hand gait, the hand gait's advance per face transition, and the statics, each
//! checked against the on-axis anchors (`cable_anchor_radius_m = 0`) that break them.
//!
//! The bounds (derivation and measurements in docs/model.md, "Rod spin"):
//! - twist |φ| ≤ 25° at every physics step: the cables wind up against the rod and hold it; the
//!   restoring torque Σ T r_a sin θ sin φ (≈ 0.84 N m/rad at pretension for r_a = 8 mm) meets a
//!   ground-friction torque of at most μ N r (≈ 0.1–0.3 N m), so the rod stays within tens of
//!   degrees; on the axis nothing holds it and the twist runs through ±180°;
//! - mean axial spin over each 0.1-s control step ≤ 8 rad/s: the structure's own rotation (≤ 4 rad/s
//!   when it tips under a policy, 1.8 rad/s under the hand gait) plus a change of twist of at most
//!   2 × 0.2 rad within the step. Within a step the elastic twist rings at ω_n = √(κ/I) ≈ 150 rad/s,
//!   so instantaneous peaks of tens of rad/s are small-amplitude oscillations, not turning;
//! - median |ω·a| ≤ 2.5 rad/s: between tips a rod turns about as fast as the rolling body
//!   (v / CoM height ≈ 0.6 m/s / 0.43 m ≈ 1.4 rad/s at the policy's speed).

use tt4_shared::controller::Controller;
use tt4_shared::controller::hand::HandEngineered;
use tt4_shared::controller::policy::PolicyController;
use tt4_shared::geometry::BELT;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::mlp::checkpoint::CheckpointExpectation;
use tt4_shared::obs::{ObservationSpace, Observe};
use tt4_shared::params::SimConfig;
use tt4_shared::sim::Simulator;
use tt4_shared::state::{ACTION_DIM, STATE_DIM};

const MAX_TWIST_DEG: f64 = 25.0;
const MAX_STEP_SPIN_RAD_S: f64 = 8.0;
const MAX_MEDIAN_SPIN_RAD_S: f64 = 2.5;

/// What a rollout did to the rods, sampled at every physics step.
struct SpinReport {
    distance_m: f64,
    transitions: usize,
    max_spin: f64,
    median_spin: f64,
    max_twist_deg: f64,
    /// Largest mean axial spin over one control step (rad/s).
    max_step_spin: f64,
}

impl std::fmt::Display for SpinReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.2} m, {} transitions, max twist {:.1}°, max spin {:.1} rad/s, median {:.2} rad/s, \
             max mean over a control step {:.2} rad/s",
            self.distance_m,
            self.transitions,
            self.max_twist_deg,
            self.max_spin,
            self.median_spin,
            self.max_step_spin
        )
    }
}

fn drive(
    cfg: &SimConfig,
    base: usize,
    seconds: f64,
    controller: &mut dyn Controller,
    obs: &ObservationSpace,
) -> SpinReport {
    let mut sim = Simulator::settled_on(cfg, base).unwrap();
    let start = sim.com();
    let mut x = [0.0; STATE_DIM];
    let mut o = vec![0.0; obs.dim()];
    let mut u = [0.0; ACTION_DIM];
    let mut spins = Vec::new();
    let mut max_twist = 0.0f64;
    let mut max_step_spin = 0.0f64;
    let mut faces = vec![sim.ground_face()];
    controller.reset();
    for t in 0..(seconds / cfg.sim.control_period_s).round() as usize {
        sim.write_state(&mut x);
        obs.observe(&sim, &mut o);
        controller.act(t, &x, &o, &[0.0; ACTION_DIM], &mut u);
        sim.set_targets(&u);
        let mut turned = [0.0; 6];
        for _ in 0..cfg.sim.substeps() {
            sim.step_physics();
            let w = sim.rod_axial_spin();
            for r in 0..6 {
                turned[r] += w[r] * cfg.sim.dt_s;
            }
            spins.extend(w.map(f64::abs));
            max_twist = sim
                .rod_twist()
                .iter()
                .fold(max_twist, |m, v| m.max(v.abs()));
        }
        assert_eq!(sim.invalid(), None, "base {base} at {} s", sim.time_s());
        max_step_spin = turned.iter().fold(max_step_spin, |m, a| {
            m.max(a.abs() / cfg.sim.control_period_s)
        });
        let f = sim.ground_face();
        if tt4_shared::geometry::is_closed(f) && faces.last() != Some(&f) {
            faces.push(f);
        }
    }
    spins.sort_by(f64::total_cmp);
    SpinReport {
        distance_m: sim.com()[0] - start[0],
        transitions: faces.len() - 1,
        max_spin: *spins.last().unwrap(),
        median_spin: spins[spins.len() / 2],
        max_twist_deg: max_twist.to_degrees(),
        max_step_spin,
    }
}

fn on_axis() -> SimConfig {
    let mut cfg = SimConfig::default();
    cfg.robot.cable_anchor_radius_m = 0.0;
    cfg
}

fn policy() -> (PolicyController, ObservationSpace) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/policy-rods.safetensors"
    );
    let expected = CheckpointExpectation {
        obs_space: ObservationSpace::parse("rods").unwrap(),
        action_dim: ACTION_DIM,
    };
    let p = MlpPolicy::load(path, &expected).unwrap();
    let obs = p.obs_space().clone();
    (PolicyController::new(p), obs)
}

fn within_bounds(r: &SpinReport) -> bool {
    // Printed with --nocapture: the figures docs/model.md quotes.
    eprintln!("{r}");
    r.max_twist_deg <= MAX_TWIST_DEG
        && r.max_step_spin <= MAX_STEP_SPIN_RAD_S
        && r.median_spin <= MAX_MEDIAN_SPIN_RAD_S
}

#[test]
fn under_a_policy_the_rods_turn_with_the_structure() {
    let (mut pi, obs) = policy();
    let cfg = SimConfig::default();
    for base in BELT {
        let r = drive(&cfg, base, 60.0, &mut pi, &obs);
        assert!(within_bounds(&r), "base {base}: {r}");
        assert!(
            r.distance_m > 5.0,
            "base {base}: the policy rolls: {} m",
            r.distance_m
        );
    }
    // The same policy on anchors on the axis spins its rods (the bound can fail).
    let r = drive(&on_axis(), 0, 60.0, &mut pi, &obs);
    assert!(!within_bounds(&r), "on-axis anchors: {r}");
}

#[test]
fn the_hand_gait_advances_like_a_rolling_body() {
    // A rigid icosahedron tipping closed → open → closed without slip moves 0.496 L = 0.512 m along
    // the belt per transition; the contracting cable shrinks the base triangle first, so a little
    // less. Rods spinning on their end spheres roll the loaded hinge backward and lose half of it.
    let cfg = SimConfig::default();
    let acc6 = ObservationSpace::acc6();
    for base in BELT {
        let r = drive(&cfg, base, 60.0, &mut HandEngineered::new(&cfg), &acc6);
        let per = r.distance_m / r.transitions as f64;
        assert!(
            r.transitions >= 10,
            "base {base}: {} transitions",
            r.transitions
        );
        assert!(
            (0.38..=0.512).contains(&per),
            "base {base}: {per:.3} m per transition"
        );
        assert!(within_bounds(&r), "base {base}: {r}");
    }
    let axis = on_axis();
    let r = drive(&axis, 0, 60.0, &mut HandEngineered::new(&axis), &acc6);
    assert!(
        r.distance_m / (r.transitions as f64) < 0.3,
        "on-axis anchors lose half the step: {} m over {} transitions",
        r.distance_m,
        r.transitions
    );
}

/// CoM height (m), mean parallel-rod spacing (m) and mean cable tension (N) after settling.
fn statics(cfg: &SimConfig) -> [f64; 3] {
    let s = tt4_shared::sim::statics::Statics::settled_on(cfg, 0).unwrap();
    [s.com_height_m, s.rod_spacing_m, s.tension_n[1]]
}

#[test]
fn surface_anchors_keep_the_statics_within_one_percent() {
    let now = statics(&SimConfig::default());
    let before = statics(&on_axis());
    // The on-axis figures agree with independent MuJoCo and rigid-rod models of the same robot.
    for (v, expect) in before.iter().zip([0.431, 0.489, 17.7]) {
        assert!(
            (v / expect - 1.0).abs() < 0.01,
            "on-axis statics {before:?}"
        );
    }
    for (i, name) in ["CoM height", "rod spacing", "mean tension"]
        .iter()
        .enumerate()
    {
        let rel = now[i] / before[i] - 1.0;
        assert!(
            rel.abs() <= 0.01,
            "{name}: {} vs {} ({:+.2} %)",
            now[i],
            before[i],
            100.0 * rel
        );
    }
    // At the full rod radius the spacing moves by more: the anchor radius is what the test pins.
    let mut rim = SimConfig::default();
    rim.robot.cable_anchor_radius_m = rim.robot.rod_radius_m;
    assert!(statics(&rim)[1] / before[1] - 1.0 > 0.01);
}
