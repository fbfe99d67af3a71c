//! The cable calibration on an emulated robot, as real processes on loopback: `gateway
//! --controller rest` reads the robot at rest on each closed face, `calibrate` estimates its cable
//! offsets and IMU biases, and `gateway --calibration` drives it with the corrected commands.

use std::path::Path;
use std::process::Command;
use tt4_shared::calibration::Calibration;
use tt4_shared::config::TrainConfig;
use tt4_shared::geometry::CLOSED_FACES;
use tt4_shared::randomization::{Perturbation, RandomizationConfig};
use tt4_shared::seed::perturbation_seed;

// The `up` helpers are for the other tests.
#[allow(dead_code)]
mod common;

use common::{EXE, assert_ok, gateway_on_emulator};

/// `emulate-robot` with 5 % cable offsets and IMU biases of up to ±0.3 m/s² (seed 3) on `base`,
/// ten times faster than real time, beside one `gateway` run with `gateway_args`: the gateway's
/// output.
fn on_emulated_robot(dir: &Path, base: usize, gateway_args: &[&str]) -> std::process::Output {
    on_emulated_robot_for(dir, base, 5.0, gateway_args).0
}

/// [`on_emulated_robot`] for `seconds` of robot time: the gateway's output and the emulator's
/// JSON report.
fn on_emulated_robot_for(
    dir: &Path,
    base: usize,
    seconds: f64,
    gateway_args: &[&str],
) -> (std::process::Output, serde_json::Value) {
    let (config, robot) = (dir.join("hw.toml"), dir.join("robot.toml"));
    let (config, robot) = (config.to_str().unwrap(), robot.to_str().unwrap());
    let (base, seconds) = (base.to_string(), seconds.to_string());
    let emulator = [
        "--asymmetry",
        "0.05",
        "--seed",
        "3",
        "--base",
        &base,
        "--period-ms",
        "10",
        "--seconds",
        &seconds,
        "--json",
        "--config",
        robot,
    ];
    let gateway = [&["--period-ms", "10", "--config", config], gateway_args].concat();
    let (out, robot) = gateway_on_emulator(&emulator, &gateway);
    let report = serde_json::from_slice(&robot.stdout).unwrap_or(serde_json::Value::Null);
    (out, report)
}

#[test]
fn an_emulated_robot_is_calibrated_from_its_readings_at_rest() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let window = "[sim.robot]\nrest_length_min_m = 0.50\nrest_length_max_m = 0.66\n";
    std::fs::write(dir.join("hw.toml"), window).unwrap();
    let imu_bias = "\n[randomization]\nsensor_bias = 0.3\n";
    std::fs::write(dir.join("robot.toml"), format!("{window}{imu_bias}")).unwrap();
    let readings = dir.join("readings.json");
    let readings_arg = readings.to_str().unwrap();
    for face in CLOSED_FACES {
        let out = on_emulated_robot(
            dir,
            face,
            &[
                "--controller",
                "rest",
                "--face",
                &face.to_string(),
                "--readings",
                readings_arg,
            ],
        );
        assert!(
            out.status.success(),
            "face {face}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // The robot put on face 0 but said to be on face 5: refused, nothing written.
    let before = std::fs::read(&readings).unwrap();
    let wrong = on_emulated_robot(
        dir,
        0,
        &[
            "--controller",
            "rest",
            "--face",
            "5",
            "--readings",
            readings_arg,
        ],
    );
    assert!(!wrong.status.success());
    assert!(String::from_utf8_lossy(&wrong.stderr).contains("rests on face 0"));
    assert_eq!(std::fs::read(&readings).unwrap(), before);

    // `calibrate` on the readings with `extra` flags, into `out`: its stdout and the file read.
    let run_calibrate = |readings: &Path, extra: &[&str], out: &Path| {
        Command::new(EXE)
            .arg("calibrate")
            .args(extra)
            .arg("--readings")
            .arg(readings)
            .arg("--out")
            .arg(out)
            .arg("--config")
            .arg(dir.join("hw.toml"))
            .output()
            .unwrap()
    };
    let calibrate = |extra: &[&str], out: &Path| -> (String, Calibration) {
        let run = run_calibrate(&readings, extra, out);
        assert_ok(&run, "calibrate");
        let file = std::fs::read_to_string(out).unwrap();
        let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
        (stdout, serde_json::from_str(&file).unwrap())
    };
    let cal = dir.join("calibration.json");
    let (stdout, estimate) = calibrate(&[], &cal);
    // The emulated robot is the model with offsets: they explain its readings to about their
    // noise (the emulator adds none; the link carries f32).
    let residual: f64 = stdout
        .split("fitted to ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no residual in {stdout:?}"));
    assert!(residual < 0.05, "{stdout}");
    // The gateway recorded each face's frame spread: the readings know their noise.
    assert!(stdout.contains("their noise 0.0"), "{stdout}");
    // Two faces' readings swapped: the fit explains nothing, and nothing is written unless
    // asked for.
    let mut swapped: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&readings).unwrap()).unwrap();
    let faces = swapped["faces"].as_array_mut().unwrap();
    let third = faces[3][2].clone();
    faces[3][2] = faces[4][2].clone();
    faces[4][2] = third;
    let swapped_path = dir.join("swapped.json");
    std::fs::write(&swapped_path, swapped.to_string()).unwrap();
    let misfit = |extra: &[&str]| run_calibrate(&swapped_path, extra, &dir.join("misfit.json"));
    let refused = misfit(&[]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{stderr}");
    assert!(
        stderr.contains("swapped.json") && stderr.contains("explains nothing"),
        "{stderr}"
    );
    assert!(!dir.join("misfit.json").exists());
    let forced = misfit(&["--accept-residual"]);
    assert_ok(&forced, "calibrate --accept-residual");
    assert!(String::from_utf8_lossy(&forced.stderr).contains("warning:"));
    assert!(dir.join("misfit.json").exists());
    // The emulator's robot, drawn as it draws it.
    let ranges = RandomizationConfig {
        asymmetry: 0.05,
        sensor_bias: 0.3,
        ..Default::default()
    };
    let l0 = TrainConfig::default().sim.robot.nominal_rest_length_m();
    let robot = Perturbation::draw(&ranges, perturbation_seed(3));
    let truth = robot.rest_offsets_m(l0);
    for (e, t) in estimate.imu_bias_m_per_s2.iter().zip(robot.sensor_bias(6)) {
        assert!((e - t).abs() < 0.05, "IMU bias {e} m/s² estimated for {t}");
    }
    let size = Calibration::none().asymmetry_error_m(&truth);
    let error = estimate.asymmetry_error_m(&truth);
    println!(
        "offsets {:.1} mm RMS, estimated within {:.2} mm",
        1e3 * size,
        1e3 * error
    );
    // Offsets of 18.3 mm RMS, estimated within 0.8 mm on 2026-12-16 with the six IMU biases
    // (the default). The emulator settles on its own schedule (its draw's settle, then cycles)
    // rather than the model's, and frames may be late under load: allow 15 % of the offsets
    // (2.7 mm).
    assert!(
        error < 0.15 * size,
        "error {error} m for offsets of {size} m"
    );
    // Fitted alone, the offsets take the biases for tilt (6.4 mm off on 2026-12-16).
    let (_, alone) = calibrate(&["--offsets-only"], &dir.join("offsets-only.json"));
    let alone = alone.asymmetry_error_m(&truth);
    println!("offsets alone: within {:.2} mm", 1e3 * alone);
    assert!(
        alone > 2.0 * error,
        "{alone} m alone against {error} m with the biases"
    );

    let policy =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/policy-deployable.safetensors");
    let policy_arg = policy.to_str().unwrap();
    let cal_arg = cal.to_str().unwrap();
    // The default policy on the calibrated robot, sampling a quarter of its σ (the deployment
    // docs/RESULTS.md measures): rolling, by the threshold of tests/deploy.rs (> 2 m, ≥ 5 faces
    // in 20 s).
    let (drive, report) = on_emulated_robot_for(
        dir,
        0,
        20.0,
        &[
            "--policy",
            policy_arg,
            "--calibration",
            cal_arg,
            "--action-noise",
            "0.25",
            "--cycles",
            "200",
            "--json",
        ],
    );
    assert!(
        drive.status.success(),
        "{}",
        String::from_utf8_lossy(&drive.stderr)
    );
    let distance = report["distance_m"].as_f64().unwrap();
    let faces = report["faces"].as_array().unwrap().len();
    println!("calibrated robot: {distance:.2} m over {faces} faces in 20 s");
    assert!(distance > 2.0 && faces >= 5, "{report}");
    let missing = on_emulated_robot(
        dir,
        0,
        &["--policy", policy_arg, "--calibration", "nope.json"],
    );
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("nope.json"));
}
