//! A small `study obs` (1 seed, 2 iterations, 2 observation spaces) as real processes: the table,
//! JSON and plots it promises.

use std::path::Path;
use std::process::{Command, Output};

/// `study obs --seeds 1 --only SPACES --eval-seconds 2 --long-eval-seconds 4 EXTRA --config CFG
/// --out OUT`.
fn small_study(spaces: &str, extra: &[&str], cfg: &Path, out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tt4-cluster"))
        .args(["study", "obs", "--seeds", "1", "--only", spaces])
        .args(["--eval-seconds", "2", "--long-eval-seconds", "4"])
        .args(extra)
        .arg("--config")
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn small_observation_study_writes_its_table_and_plots() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("tiny.toml");
    std::fs::write(
        &cfg,
        "iterations = 2\nhorizon = 10\nsamples_per_condition = 3\nconditions = [0, 5]\nwarmup_steps = []\nhidden = [32, 32]\n",
    )
    .unwrap();
    let out_dir = tmp.path().join("study");
    let out = small_study("acc3,rods", &[], &cfg, &out_dir);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("study-obs.json")).unwrap())
            .unwrap();
    let variants = report["variants"].as_array().unwrap();
    assert_eq!(variants.len(), 2);
    for (v, name) in variants.iter().zip(["acc3", "rods"]) {
        assert_eq!(v["variant"], name);
        assert_eq!(
            v["costs"][0].as_array().unwrap().len(),
            2,
            "one cost per iteration"
        );
        assert!(v["mean_distance_m"].as_f64().unwrap().is_finite());
        assert_eq!(
            v["long_distance_m"].as_array().unwrap().len(),
            1,
            "one per seed"
        );
    }
    let table = std::fs::read_to_string(out_dir.join("study-obs.md")).unwrap();
    assert!(
        table.contains("| acc3 |") && table.contains("| rods |"),
        "{table}"
    );
    assert!(table.contains("distance in 4 s"), "{table}");
    for png in ["study-obs-cost.png", "study-obs-distance.png"] {
        assert_eq!(&std::fs::read(out_dir.join(png)).unwrap()[..4], b"\x89PNG");
    }
    // `--resume` keeps both finished variants (same configuration and evaluations) and trains a
    // new one only.
    let before = std::fs::read_to_string(out_dir.join("study-obs.json")).unwrap();
    let out = small_study("acc3,rods,acc6", &["--resume"], &cfg, &out_dir);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert_eq!(
        stderr.matches("kept from the previous run").count(),
        2,
        "{stderr}"
    );
    assert!(stderr.contains("acc6 seed 0 iteration 1"), "{stderr}");
    let after: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("study-obs.json")).unwrap())
            .unwrap();
    let before: serde_json::Value = serde_json::from_str(&before).unwrap();
    assert_eq!(after["variants"][0], before["variants"][0]);
    assert_eq!(after["variants"].as_array().unwrap().len(), 3);
    // An unknown observation space is rejected by name.
    let out = Command::new(env!("CARGO_BIN_EXE_tt4-cluster"))
        .args(["study", "obs", "--seeds", "1", "--only", "sonar"])
        .arg("--config")
        .arg(&cfg)
        .arg("--out")
        .arg(tmp.path().join("bad"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("sonar"));
}
