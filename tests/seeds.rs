//! `study seeds` as a real process: two seeds of a tiny configuration, each trained and put
//! through a robustness cell, one table; a resume keeps both policies and every cell.

use serde_json::Value;
use std::process::Command;

// The `up` helpers are for the other tests.
#[allow(dead_code)]
mod common;

use common::{EXE, assert_ok, tiny_config};

fn study(cfg: &std::path::Path, out: &std::path::Path, extra: &[&str]) -> std::process::Output {
    Command::new(EXE)
        .args([
            "study",
            "seeds",
            "--seeds",
            "2",
            "--draws",
            "2",
            "--seconds",
            "3",
        ])
        .args(["--cells", "three", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn every_seed_is_trained_studied_and_tabled_and_a_resume_keeps_them() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_config(tmp.path(), 1, "");
    let out = tmp.path().join("seeds");
    assert_ok(&study(&cfg, &out, &[]), "study seeds");
    let json = std::fs::read_to_string(out.join("study-seeds.json")).unwrap();
    let rows: Vec<Value> = serde_json::from_str(&json).unwrap();
    assert_eq!(rows.len(), 2, "{json}");
    for (s, r) in rows.iter().enumerate() {
        assert_eq!(r["seed"], s as u64);
        let cells = r["cells"].as_array().unwrap();
        assert_eq!(cells.len(), 1, "{r}");
        assert_eq!(cells[0][0], "100 ms + ±20 % + 5 %");
        assert_eq!(cells[0][3], 2, "two robots drawn");
        // Only the bar's cells give a verdict.
        assert!(r["bar_met"].is_null(), "{r}");
        let config = std::fs::read_to_string(out.join(format!("seed-{s}/config.toml"))).unwrap();
        assert!(config.contains(&format!("seed = {s}")), "{config}");
    }
    // Each seed is its own training.
    let policy = |s: u64| std::fs::read(out.join(format!("seed-{s}/policy.safetensors"))).unwrap();
    assert_ne!(policy(0), policy(1));
    let md = std::fs::read_to_string(out.join("study-seeds.md")).unwrap();
    assert!(
        md.contains("| 100 ms + ±20 % + 5 % |") && md.contains("of 2) |"),
        "{md}"
    );

    let before = std::fs::metadata(out.join("seed-1/policy.safetensors"))
        .unwrap()
        .modified()
        .unwrap();
    let again = study(&cfg, &out, &["--resume"]);
    assert_ok(&again, "study seeds --resume");
    assert!(String::from_utf8_lossy(&again.stderr).contains("seed 1: kept"));
    let after = std::fs::metadata(out.join("seed-1/policy.safetensors"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after, "the policy was kept, not retrained");
    let rows2: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(out.join("study-seeds.json")).unwrap())
            .unwrap();
    for (a, b) in rows.iter().zip(&rows2) {
        assert_eq!(a["cells"], b["cells"]);
        assert_eq!(a["nominal_m"], b["nominal_m"]);
    }
}
