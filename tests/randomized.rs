//! Domain-randomized training as real processes: every sample's robot is drawn from its own seed,
//! so the metrics do not depend on how the samples are spread over workers — and they differ from
//! the nominal run's, so the draws reach the rollouts.

use serde_json::Value;
use std::path::Path;

mod common;

use common::{metrics, reports, run_ok, tiny_config, up_with};

fn train(cfg: &Path, run: &Path, workers: &str) -> Vec<Value> {
    run_ok(up_with(cfg, run, &["--workers", workers, "--no-eval"]));
    reports(&metrics(run))
}

#[test]
fn randomized_runs_are_identical_with_1_2_or_6_workers() {
    let tmp = tempfile::tempdir().unwrap();
    let nominal_cfg = tiny_config(
        tmp.path(),
        2,
        "[randomization]\nasymmetry = 0.0\nmotor_spread = 0.0\nlatency_ms = [0.0, 0.0]\n",
    );
    let nominal = train(&nominal_cfg, &tmp.path().join("nominal"), "2");
    let dir = tmp.path().join("r");
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = tiny_config(
        &dir,
        2,
        "[randomization]\nasymmetry = 0.05\nmotor_spread = 0.2\nrod_mass = 0.1\nfriction = [0.5, 1.0]\nlatency_ms = [0.0, 50.0]\n",
    );
    let runs: Vec<Vec<Value>> = ["1", "2", "6"]
        .iter()
        .map(|w| train(&cfg, &tmp.path().join(format!("run{w}")), w))
        .collect();
    assert_eq!(runs[0].len(), 2);
    assert_eq!(runs[0], runs[1], "1 vs 2 workers");
    assert_eq!(runs[0], runs[2], "1 vs 6 workers");
    assert_ne!(runs[0], nominal, "the randomized robots reach the rollouts");
}
