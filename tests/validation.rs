//! Validation and selection end to end: the workers run each iterate on the validation set
//! while the learner computes, training is the same bit for bit with validation on or off and
//! with any number of workers, and `policy.safetensors` is the iterate the rule chooses.

use serde_json::Value;
use std::path::Path;

mod common;

use common::{metrics, reports, run_ok, tiny_config, up_with};

fn selection(run: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("selection.json")).unwrap()).unwrap()
}

fn validations(m: &[Value]) -> Vec<Value> {
    m.iter().map(|l| l["validation"].clone()).collect()
}

#[test]
fn validation_never_changes_training_and_is_the_same_with_1_2_or_6_workers() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_config(tmp.path(), 3, "validation.from_iteration = 0");
    // Warm-up conditions run the current policy first: workers must rebuild them identically
    // whatever validation runs they made before.
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        "conditions = [0, 5]\nwarmup_steps = []",
        "conditions = [0, 5, 0, 5]\nwarmup_steps = [0, 0, 10, 10]",
    );
    std::fs::write(&cfg, &text).unwrap();
    let off = tmp.path().join("off.toml");
    std::fs::write(
        &off,
        text.replace(
            "validation.robots_per_cell = 1",
            "validation.robots_per_cell = 0",
        ),
    )
    .unwrap();
    let mut runs = Vec::new();
    for workers in ["1", "2", "6"] {
        let run = tmp.path().join(format!("run{workers}"));
        run_ok(up_with(&cfg, &run, &["--workers", workers, "--no-eval"]));
        runs.push(run);
    }
    let run_off = tmp.path().join("run-off");
    run_ok(up_with(&off, &run_off, &["--workers", "2", "--no-eval"]));

    let training = reports(&metrics(&run_off));
    assert_eq!(training.len(), 3);
    for run in &runs {
        assert_eq!(
            reports(&metrics(run)),
            training,
            "{}: training changed",
            run.display()
        );
    }
    // Iteration k's line holds the validation of the policy it sampled (after iteration k − 1).
    let v = validations(&metrics(&runs[0]));
    assert!(v[0].is_null());
    for (k, line) in v.iter().enumerate().skip(1) {
        assert_eq!(line["policy_iteration"], k as u64 - 1, "{line}");
        assert_eq!(line["cells"].as_array().unwrap().len(), 4);
    }
    for run in &runs[1..] {
        assert_eq!(validations(&metrics(run)), v, "{}", run.display());
        assert_eq!(selection(run), selection(&runs[0]), "{}", run.display());
    }
    assert!(validations(&metrics(&run_off)).iter().all(Value::is_null));
    assert!(!run_off.join("selection.json").exists());

    // The choice follows the rule, and the files are the iterates they name.
    let s = selection(&runs[0]);
    let candidates = s["candidates"].as_array().unwrap();
    let ks: Vec<u64> = candidates
        .iter()
        .map(|c| c["policy_iteration"].as_u64().unwrap())
        .collect();
    assert_eq!(ks, [0, 1, 2]);
    let hand = s["hand_gait_m"].as_f64().unwrap();
    let eligible: Vec<&Value> = candidates
        .iter()
        .filter(|c| c["nominal_m"].as_f64().unwrap() >= 2.5 * hand)
        .collect();
    let chosen = s["chosen"].as_u64().unwrap() as usize;
    assert_eq!(s["eligible"].as_bool().unwrap(), !eligible.is_empty());
    if let Some(best) = eligible
        .iter()
        .map(|c| c["shortfall"].as_f64().unwrap())
        .reduce(f64::min)
    {
        let c = &candidates[chosen];
        assert_eq!(c["shortfall"].as_f64().unwrap(), best);
    } else {
        assert_eq!(chosen, 2);
    }
    let bytes = |p: &Path| std::fs::read(p).unwrap();
    let run = &runs[0];
    let iterate = |k: usize| run.join(format!("policies/policy-{k:03}.safetensors"));
    assert_eq!(
        bytes(&run.join("policy.safetensors")),
        bytes(&iterate(chosen))
    );
    assert_eq!(
        bytes(&run.join("policy-last.safetensors")),
        bytes(&iterate(2))
    );
    assert_eq!(
        bytes(&run_off.join("policy.safetensors")),
        bytes(&run_off.join("policy-last.safetensors"))
    );
}
