//! `study robustness` as a real process on a saved policy: every cell of the grid, the nominal
//! cell as the reference, perturbed cells that differ from it, and a resume that reuses the cells.

use std::path::Path;
use std::process::{Command, Output};

fn study(policy: &Path, out: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tt4-cluster"))
        .args(["study", "robustness", "--draws", "2", "--seconds", "3"])
        .arg("--policy")
        .arg(policy)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn the_robustness_study_writes_every_cell_and_resumes() {
    let policy =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("shared/tests/fixtures/policy-rods.safetensors");
    let tmp = tempfile::tempdir().unwrap();
    let out_dir = tmp.path().join("robust");
    let out = study(&policy, &out_dir, &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let json = std::fs::read_to_string(out_dir.join("study-robustness.json")).unwrap();
    let report: serde_json::Value = serde_json::from_str(&json).unwrap();
    let cells = report["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 14, "{json}");
    let nominal = &cells[0];
    assert_eq!(nominal["name"], "nominal");
    assert_eq!(nominal["mean_share"], 1.0);
    assert_eq!(nominal["per_draw_m"].as_array().unwrap().len(), 1);
    let nominal_m = nominal["mean_m"].as_f64().unwrap();
    assert!(nominal_m > 0.1, "the policy rolls in 3 s: {nominal_m} m");
    for c in &cells[1..] {
        let per_draw = c["per_draw_m"].as_array().unwrap();
        // A fixed latency or friction is one robot, rolled once; every other cell draws 2.
        let name = c["name"].as_str().unwrap();
        let fixed = name.starts_with("latency") || name.starts_with("friction");
        assert_eq!(per_draw.len(), if fixed { 1 } else { 2 }, "{c}");
        for d in c["per_base_m"].as_array().unwrap() {
            assert_eq!(d.as_array().unwrap().len(), 6);
        }
        let worst = c["worst_m"].as_f64().unwrap();
        assert!(worst <= c["mean_m"].as_f64().unwrap() + 1e-12, "{c}");
    }
    // A perturbed robot is a different robot: the 200-ms cell does not reproduce the nominal one.
    let slow = cells
        .iter()
        .find(|c| c["name"] == "latency 200 ms")
        .unwrap();
    assert_ne!(slow["mean_m"].as_f64().unwrap(), nominal_m);
    assert!(
        std::fs::metadata(out_dir.join("study-robustness.png"))
            .unwrap()
            .len()
            > 1000
    );
    let md = std::fs::read_to_string(out_dir.join("study-robustness.md")).unwrap();
    assert!(md.contains("| asymmetry 5 % |"), "{md}");
    // The nominal robot is its own reference: never below 70 % of itself.
    assert!(md.contains("| 100 % | 0 of 1 |"), "{md}");
    let counted = md.lines().filter(|l| l.ends_with(" of 2 |")).count();
    assert_eq!(counted, 9, "{md}");
    // Resumed: every cell kept as it was (their wall times too).
    let again = study(&policy, &out_dir, &["--resume"]);
    assert!(again.status.success());
    let json2 = std::fs::read_to_string(out_dir.join("study-robustness.json")).unwrap();
    assert_eq!(json, json2);
    assert!(
        md.contains("Bar (≥ 70 %") && md.contains("× the hand gait"),
        "{md}"
    );
    let hand = report["hand_gait_m"].as_f64().unwrap();
    assert!(
        hand > 0.05,
        "the hand gait rolls in 3 s in the nominal window: {hand} m"
    );

    // `--cells bar`: the nominal cell and the bar's four, on the same robots as in the full grid.
    let bar_dir = tmp.path().join("bar");
    let bar = study(&policy, &bar_dir, &["--cells", "bar"]);
    assert!(
        bar.status.success(),
        "{}",
        String::from_utf8_lossy(&bar.stderr)
    );
    let bar_json = std::fs::read_to_string(bar_dir.join("study-robustness.json")).unwrap();
    let bar_report: serde_json::Value = serde_json::from_str(&bar_json).unwrap();
    let bar_cells = bar_report["cells"].as_array().unwrap();
    let names: Vec<&str> = bar_cells
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "nominal",
            "latency 100 ms",
            "motor spread ±20 %",
            "asymmetry 5 %",
            "100 ms + ±20 % + 5 %"
        ]
    );
    for c in bar_cells {
        let full = cells.iter().find(|f| f["name"] == c["name"]).unwrap();
        assert_eq!(c["per_base_m"], full["per_base_m"], "{}", c["name"]);
    }
    let unknown = study(
        &policy,
        &tmp.path().join("x"),
        &["--cells", "lat100,latency"],
    );
    assert!(!unknown.status.success());
    let err = String::from_utf8_lossy(&unknown.stderr);
    assert!(
        err.contains("--cells") && err.contains("\"latency\""),
        "{err}"
    );
}

fn deployable() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/policy-deployable.safetensors")
}

/// The study of the deployable fixture on one cell (`extra` flags added), as its JSON report.
fn deployable_study(out_dir: &Path, cell: &str, extra: &[&str]) -> serde_json::Value {
    let args: Vec<&str> = ["--cells", cell].iter().chain(extra).copied().collect();
    let out = study(&deployable(), out_dir, &args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = std::fs::read_to_string(out_dir.join("study-robustness.json")).unwrap();
    serde_json::from_str(&json).unwrap()
}

/// `--action-noise`: the policy samples its actions, reproducibly from the study's seed; a
/// noisy study is not resumed from a noise-free one; a negative scale is refused.
#[test]
fn action_noise_samples_the_policy_reproducibly() {
    let tmp = tempfile::tempdir().unwrap();
    let report =
        |dir: &str, extra: &[&str]| deployable_study(&tmp.path().join(dir), "lat100", extra);
    let mean = report("mean", &[]);
    let noisy = report("noisy", &["--action-noise", "0.5"]);
    let again = report("again", &["--action-noise", "0.5"]);
    assert_eq!(mean["action_noise"], 0.0);
    assert_eq!(noisy["action_noise"], 0.5);
    let distances = |r: &serde_json::Value| -> Vec<serde_json::Value> {
        let cells = r["cells"].as_array().unwrap();
        cells.iter().map(|c| c["per_base_m"].clone()).collect()
    };
    assert_eq!(distances(&noisy), distances(&again));
    assert_ne!(
        noisy["cells"][0]["per_base_m"],
        mean["cells"][0]["per_base_m"]
    );
    // Resuming the mean study's directory with noise reruns every cell.
    let resumed = report("mean", &["--action-noise", "0.5", "--resume"]);
    assert_eq!(
        resumed["cells"][0]["per_base_m"],
        noisy["cells"][0]["per_base_m"]
    );
    let md = std::fs::read_to_string(tmp.path().join("noisy/study-robustness.md")).unwrap();
    assert!(md.contains("white noise of 0.5 σ"), "{md}");
    let bad = study(
        &deployable(),
        &tmp.path().join("bad"),
        &["--action-noise=-1"],
    );
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("--action-noise = -1"), "{err}");
}

/// `--calibrate`: every drawn robot's cable offsets are estimated from its readings at rest and
/// the commands corrected; the estimate's error is recorded per draw, and a calibrated study
/// is not resumed from an uncalibrated one.
#[test]
fn calibrated_robots_record_their_calibration_error() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |extra: &[&str]| deployable_study(&tmp.path().join("cal"), "asym5", extra);
    let plain = run(&[]);
    let calibrated = run(&["--calibrate", "--resume"]);
    assert!(plain["cells"][1].get("calibration_error_m").is_none());
    assert_eq!(calibrated["calibration_noise"], 0.05);
    let asym = &calibrated["cells"][1];
    assert_eq!(asym["name"], "asymmetry 5 %");
    let errors = asym["calibration_error_m"].as_array().unwrap();
    assert_eq!(errors.len(), 2);
    // Offsets of up to 29 mm (5 % of 0.587 m), about 17 mm RMS: estimated to within 5 mm.
    for e in errors {
        let e = e.as_f64().unwrap();
        assert!(e > 0.0 && e < 0.005, "calibration error {e} m");
    }
    assert_ne!(asym["per_base_m"], plain["cells"][1]["per_base_m"]);
    let md = std::fs::read_to_string(tmp.path().join("cal/study-robustness.md")).unwrap();
    assert!(md.contains("Every robot is calibrated first"), "{md}");
    let bad = study(
        &deployable(),
        &tmp.path().join("bad"),
        &["--calibrate", "--calibration-noise=-1"],
    );
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--calibration-noise = -1"));
}

/// `--calibrate-imu-bias` on robots with biased IMUs: the joint fit recovers the biases and
/// keeps the offsets (none: the cell's robots are symmetric) near zero, where the offsets
/// fitted alone explain the biases as tilt; neither study is resumed from the other.
#[test]
fn the_imu_biases_are_fitted_with_the_offsets_on_request() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("imu");
    let run = |extra: &[&str]| deployable_study(&dir, "imu03", extra);
    let alone = run(&["--calibrate"]);
    let joint = run(&["--calibrate", "--calibrate-imu-bias", "--resume"]);
    assert_eq!(alone["imu_bias_fitted"], false);
    assert_eq!(joint["imu_bias_fitted"], true);
    let (a, j) = (&alone["cells"][1], &joint["cells"][1]);
    assert_eq!(j["name"], "IMU bias ±0.3 m/s²");
    assert!(a.get("imu_bias_error_m_per_s2").is_none(), "{a}");
    let floats = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let bias_errors = floats(&j["imu_bias_error_m_per_s2"]);
    assert_eq!(bias_errors.len(), 2);
    assert!(bias_errors.iter().all(|&e| e < 0.05), "{bias_errors:?}");
    for (alone_m, joint_m) in floats(&a["calibration_error_m"])
        .into_iter()
        .zip(floats(&j["calibration_error_m"]))
    {
        assert!(
            joint_m < 0.5 * alone_m,
            "offset error {joint_m} m fitted with the biases, {alone_m} m alone"
        );
    }
    assert_ne!(j["per_base_m"], a["per_base_m"]);
    let md = std::fs::read_to_string(dir.join("study-robustness.md")).unwrap();
    assert!(md.contains("The six IMU biases are fitted"), "{md}");
    let unrequested = study(
        &deployable(),
        &tmp.path().join("bad"),
        &["--calibrate-imu-bias"],
    );
    assert!(!unrequested.status.success());
    assert!(String::from_utf8_lossy(&unrequested.stderr).contains("--calibrate"));
}
