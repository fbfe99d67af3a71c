//! The deployable policy on a robot that is not its model, as real processes on loopback: the
//! gateway runs a policy trained by `up` on the hardware's sensors (`acc6`) inside the hardware's
//! rest-length window (`tests/fixtures/policy-deployable.safetensors`, see
//! `tests/fixtures/README.md`), against `emulate-robot` with 100 ms of loop latency, ±20 % motor
//! spread and ±5 % cable asymmetry, at real time (10 Hz) for 20 s.

use std::path::Path;
use std::process::Command;

// The `up` helpers are for the other tests.
#[allow(dead_code)]
mod common;

use common::{EXE, assert_ok, gateway_on_emulator};

/// The deployable fixture through `gateway` (its `extra` flags) on the emulated imperfect robot
/// for 20 s: the emulator's distance (m) and faces, as its JSON report.
fn roll_imperfect_robot(extra: &[&str]) -> (f64, usize, serde_json::Value) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let policy = root.join("tests/fixtures/policy-deployable.safetensors");
    let tmp = tempfile::tempdir().unwrap();
    let robot_cfg = tmp.path().join("tt4-hardware.toml");
    std::fs::write(
        &robot_cfg,
        "[sim.robot]\nrest_length_min_m = 0.50\nrest_length_max_m = 0.66\n",
    )
    .unwrap();
    let policy = policy.to_str().unwrap();
    let robot_cfg = robot_cfg.to_str().unwrap();
    // One-way 50 ms each way: the command answering a frame lands 100 ms after the frame left.
    let emulator = [
        "--latency-ms",
        "50",
        "--motor-spread",
        "0.2",
        "--asymmetry",
        "0.05",
        "--seed",
        "3",
        "--seconds",
        "20",
        "--json",
        "--config",
        robot_cfg,
    ];
    let gateway = [
        &[
            "--policy", policy, "--cycles", "200", "--json", "--config", robot_cfg,
        ],
        extra,
    ]
    .concat();
    let (gateway, robot) = gateway_on_emulator(&emulator, &gateway);
    assert_ok(&gateway, "gateway");
    assert_ok(&robot, "emulator");
    let report: serde_json::Value = serde_json::from_slice(&robot.stdout).unwrap();
    let distance = report["distance_m"].as_f64().unwrap();
    let faces = report["faces"].as_array().unwrap().len();
    println!("emulator ({extra:?}): {distance:.2} m over {faces} faces");
    (distance, faces, report)
}

/// The gateway's defaults: the policy sampled at `DEFAULT_ACTION_NOISE` (0.25 σ).
#[test]
fn the_deployable_policy_rolls_an_imperfect_robot_through_the_gateway() {
    let (distance, faces, report) = roll_imperfect_robot(&[]);
    // Rolling, not rocking: at least four face transitions' worth (≈ 0.49 m each on this model)
    // in 20 s, along the heading. This fixture makes 6.53 m over 15 faces here (2026-12-16,
    // 0.25 σ); the hand gait in its own window ≈ 2 m.
    assert!(distance > 2.0, "{distance} m in 20 s: {report}");
    assert!(faces >= 5, "faces {}", report["faces"]);
}

/// The same robot with the policy's mean action (`--action-noise 0`, as the evaluations run
/// it): still rolling, by the same threshold (7.2 m over 16 faces, 2026-12-16).
#[test]
fn the_mean_policy_rolls_the_imperfect_robot_too() {
    let (distance, faces, report) = roll_imperfect_robot(&["--action-noise", "0"]);
    assert!(distance > 2.0, "{distance} m in 20 s: {report}");
    assert!(faces >= 5, "faces {}", report["faces"]);
}

/// The same robot with the targets limited as the embedded defaults' deployment limits them
/// (`--target-speed-share 0.8`: the fixture predates the setting and runs unlimited by itself):
/// still rolling, by the same threshold.
#[test]
fn the_rate_limited_policy_rolls_the_imperfect_robot_too() {
    let (distance, faces, report) = roll_imperfect_robot(&["--target-speed-share", "0.8"]);
    assert!(distance > 2.0, "{distance} m in 20 s: {report}");
    assert!(faces >= 5, "faces {}", report["faces"]);
}

#[test]
fn the_shipped_configurations_are_valid() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for name in ["paper.toml", "nominal.toml"] {
        let out = Command::new(EXE)
            .args(["up", "--print-config", "--config"])
            .arg(root.join("configs").join(name))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        // Both train the nominal robot only, with the paper's 15 rollouts per condition.
        for line in [
            "samples_per_condition = 15",
            "asymmetry = 0.0",
            "motor_spread = 0.0",
            "latency_ms = [0.0, 0.0]",
        ] {
            assert!(text.contains(line), "{name} lacks {line}: {text}");
        }
        let paper = text.contains("obs_space = \"rods\"")
            && text.contains("lateral_velocity_weight = 0.0")
            && text.contains("rest_length_min_m = 0.01");
        let nominal = text.contains("obs_space = \"acc6\"")
            && text.contains("lateral_velocity_weight = 2.0")
            && text.contains("rest_length_min_m = 0.5");
        assert!(
            if name == "paper.toml" { paper } else { nominal },
            "{name}: {text}"
        );
    }
}
