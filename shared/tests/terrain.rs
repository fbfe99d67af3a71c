//! Every terrain kind builds, the start states settle on it, and the hand-engineered gait meets
//! its features without blowing up; rubble follows its seed; bad terrain values are named.

use tt4_shared::controller::Controller;
use tt4_shared::controller::hand::HandEngineered;
use tt4_shared::geometry::BELT;
use tt4_shared::params::{SimConfig, TerrainKind};
use tt4_shared::sim::Simulator;
use tt4_shared::sim::terrain::{GroundBox, START_PATCH_HALF_M, ground_boxes, ground_height_m};
use tt4_shared::state::{ACTION_DIM, STATE_DIM};

fn config(kind: TerrainKind) -> SimConfig {
    let mut c = SimConfig::default();
    c.sim.terrain.kind = kind;
    c
}

#[test]
fn terrain_every_kind_builds_its_boxes_outside_the_start_patch() {
    for kind in TerrainKind::ALL {
        let cfg = config(kind);
        cfg.validate().unwrap();
        let boxes = ground_boxes(&cfg.sim.terrain);
        assert_eq!(boxes.is_empty(), kind == TerrainKind::Flat, "{kind}");
        // Rough blocks centred on the patch's edge reach 0.25 m into it.
        for x in [-0.7, 0.0, 0.7] {
            for y in [-0.7, 0.0, 0.7] {
                assert_eq!(ground_height_m(&boxes, x, y), 0.0, "{kind} at ({x}, {y})");
            }
        }
        Simulator::settled_on(&cfg, 0).unwrap();
    }
    let t = &config(TerrainKind::Steps).sim.terrain;
    let steps = ground_boxes(t);
    let h = |x: f64| ground_height_m(&steps, x, 0.3);
    assert_eq!(
        (h(1.3), h(1.9), h(2.5)),
        (t.step_height_m, 0.0, t.step_height_m)
    );
    let t = &config(TerrainKind::Slope).sim.terrain;
    let ramp = ground_boxes(t);
    let rise = ground_height_m(&ramp, START_PATCH_HALF_M + 2.0, -1.0);
    let want = 2.0 * t.slope_deg.to_radians().tan();
    assert!(
        (rise - want).abs() < 1e-9,
        "slope rises {rise} m over 2 m, want {want}"
    );
    let t = &config(TerrainKind::Rubble).sim.terrain;
    let rubble = ground_boxes(t);
    assert!(rubble.len() > 1000, "{} rubble boxes", rubble.len());
    let tall = |b: &&GroundBox| 2.0 * b.half_extents_m[2];
    assert!(
        rubble
            .iter()
            .all(|b| tall(&b) <= t.rubble_max_height_m + 1e-12)
    );
    assert!(
        rubble.iter().any(|b| b.rotation_wxyz[3].abs() > 0.5),
        "rubble is yawed"
    );
}

#[test]
fn terrain_start_states_settle_on_every_kind_and_belt_base() {
    for kind in TerrainKind::ALL {
        let cfg = config(kind);
        for base in BELT {
            let sim = Simulator::settled_on(&cfg, base).unwrap();
            assert_eq!(sim.invalid(), None, "{kind} base {base}");
            assert_eq!(sim.ground_face(), base, "{kind}: settled on base {base}");
            let speed = sim
                .node_velocities()
                .iter()
                .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
                .fold(0.0, f64::max);
            assert!(
                speed < 0.2,
                "{kind} base {base}: still moving at {speed} m/s"
            );
            let com = sim.com();
            assert!(
                com[0].abs() < 0.3 && com[1].abs() < 0.3,
                "{kind} base {base}: {com:?}"
            );
        }
    }
}

/// What 20 s of the hand gait from base 0 saw: the highest ground under a node touching it (m),
/// the CoM rise (m) and the distance along +x (m).
fn hand_gait_20_s(kind: TerrainKind, seed: u64) -> (f64, f64, f64) {
    let mut cfg = config(kind);
    cfg.sim.terrain.seed = seed;
    let boxes = ground_boxes(&cfg.sim.terrain);
    let mut sim = Simulator::settled_on(&cfg, 0).unwrap();
    let mut hand = HandEngineered::new(&cfg);
    let (mut x, mut u) = ([0.0; STATE_DIM], [0.0; ACTION_DIM]);
    let com0 = sim.com();
    let mut touched: f64 = 0.0;
    let steps = (20.0 / cfg.sim.control_period_s).round() as usize;
    for t in 0..steps {
        sim.write_state(&mut x);
        hand.act(t, &x, &[], &[0.0; ACTION_DIM], &mut u);
        let invalid = sim.step_control(&u);
        assert_eq!(invalid, None, "{kind}: blew up at step {t}");
        for p in sim.nodes() {
            let g = ground_height_m(&boxes, p[0], p[1]);
            // A rod end resting on the ground sits within about a radius of it.
            if p[2] - g < cfg.robot.rod_radius_m + 0.01 {
                touched = touched.max(g);
            }
        }
    }
    let com = sim.com();
    (touched, com[2] - com0[2], com[0] - com0[0])
}

#[test]
fn terrain_hand_gait_meets_every_kind_for_20_s() {
    let (_, flat_rise, _) = hand_gait_20_s(TerrainKind::Flat, 0);
    for kind in TerrainKind::ALL {
        let (mut touched, rise, distance) = hand_gait_20_s(kind, 0);
        // The gait rolls a straight 2-m lane; on seed 0 it threads between the rubble, so the
        // rubble check takes the highest ground met on any of three layouts.
        if kind == TerrainKind::Rubble {
            for seed in 1..3 {
                touched = touched.max(hand_gait_20_s(kind, seed).0);
            }
        }
        eprintln!(
            "{kind}: touched ground at {touched:.3} m, CoM rise {rise:.3} m, {distance:.2} m"
        );
        assert!(distance > 0.5, "{kind}: only {distance} m along +x");
        if kind == TerrainKind::Flat {
            assert_eq!(touched, 0.0);
        } else {
            assert!(touched > 0.03, "{kind}: highest ground touched {touched} m");
        }
        // The CoM height also changes with the face stood on: compare with the same gait on flat.
        if kind == TerrainKind::Slope {
            assert!(
                rise > flat_rise,
                "slope: CoM rise {rise} m, on flat {flat_rise} m"
            );
        }
    }
}

#[test]
fn terrain_rubble_follows_its_seed() {
    let mut cfg = config(TerrainKind::Rubble);
    let a = ground_boxes(&cfg.sim.terrain);
    assert_eq!(a, ground_boxes(&cfg.sim.terrain));
    cfg.sim.terrain.seed = 1;
    let b = ground_boxes(&cfg.sim.terrain);
    assert_ne!(a, b);
}

#[test]
fn terrain_impossible_values_are_rejected_by_name() {
    let cases = [
        ("step_height_m = -1.0", "sim.terrain.step_height_m = -1"),
        ("step_run_m = 0.0", "sim.terrain.step_run_m = 0"),
        ("rubble_fill = 1.5", "sim.terrain.rubble_fill = 1.5"),
        (
            "rubble_max_height_m = -0.1",
            "sim.terrain.rubble_max_height_m",
        ),
        (
            "rubble_min_size_m = 0.5",
            "sim.terrain.rubble_min_size_m = 0.5",
        ),
        ("slope_deg = 60.0", "sim.terrain.slope_deg = 60"),
        ("slope_deg = -10.0", "sim.terrain.slope_deg = -10"),
        (
            "kind = \"steps\"\nextent_m = 1.5",
            "sim.terrain.extent_m = 1.5",
        ),
        (
            "kind = \"rubble\"\nrubble_max_size_m = 0.01\nrubble_min_size_m = 0.005",
            "rubble_max_size_m",
        ),
    ];
    for (toml, want) in cases {
        let e = SimConfig::from_toml_str(&format!("[sim.terrain]\n{toml}\n")).unwrap_err();
        assert!(e.contains(want), "{toml}: {e}");
    }
    let e = "stairs".parse::<TerrainKind>().unwrap_err().to_string();
    assert!(e.contains("stairs") && e.contains("rubble"), "{e}");
    for kind in TerrainKind::ALL {
        assert_eq!(kind.name().parse::<TerrainKind>().unwrap(), kind);
        let c = SimConfig::from_toml_str(&format!("[sim.terrain]\nkind = \"{kind}\"\n")).unwrap();
        assert_eq!(c.sim.terrain.kind, kind);
    }
}
