//! What `tt4-cluster up` hands over, as real processes on a tiny configuration: metrics,
//! checkpoint, policy, results with plots and the rollout's pictures, and the certificate of the
//! policy in results.json, results.md and the policy file.

use serde_json::Value;
use std::process::Command;

mod common;

use common::{EXE, metrics, run_ok, tiny_config, up_with};

#[test]
fn up_trains_checkpoints_and_reports() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let cfg = tiny_config(tmp.path(), 2, "");
    let mut up = up_with(&cfg, &run, &["--workers", "2", "--eval-seconds", "3"]);
    up.env("RUST_LOG", "info");
    let out = run_ok(up);
    let m = metrics(&run);
    assert_eq!(m.len(), 2);
    for (k, line) in m.iter().enumerate() {
        assert_eq!(line["iteration"], k as u64);
        assert_eq!(line["env_steps"], ((k + 1) * 2 * 3 * 10) as u64);
        assert!(line["report"]["mean_cost"].as_f64().unwrap().is_finite());
        assert_eq!(line["rollouts_rejected"], 0);
        // The time budget: the workers' rollouts and settles are in it, and the workers' time
        // adds up to 2 × the interval (the checkpoint before it and the iteration).
        let b = &line["budget"];
        let s = |f: &str| {
            b[f].as_f64()
                .unwrap_or_else(|| panic!("budget.{f}: {line}"))
        };
        assert_eq!(b["workers"], 2, "{line}");
        assert!(s("rollout_s") > 0.0 && s("settle_s") > 0.0, "{line}");
        assert!(k == 0 || s("checkpoint_s") > 0.0, "{line}");
        let interval = s("checkpoint_s") + line["iteration_s"].as_f64().unwrap();
        assert!((s("interval_s") - interval).abs() < 1e-9, "{line}");
        let busy = s("warmup_s") + s("settle_s") + s("rollout_s") + s("validation_s");
        let idle = s("idle_s");
        assert!(busy <= 2.1 * interval, "{line}");
        assert!(
            (busy + idle - 2.0 * interval).abs() < 1e-6 * interval || idle == 0.0,
            "{line}"
        );
    }
    assert!(run.join("checkpoint").is_dir());
    assert!(run.join("policy.safetensors").is_file());
    let results: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("results.json")).unwrap()).unwrap();
    assert_eq!(results["iterations"], 2);
    assert!(results["wall_s"].as_f64().unwrap() > 0.0);
    for c in ["policy", "hand", "lqr"] {
        let r = &results["controllers"][c];
        assert!(r["mean_distance_m"].as_f64().unwrap().is_finite(), "{c}");
        assert_eq!(r["bases"].as_array().unwrap().len(), 6, "{c}");
    }
    assert!(results.get("ratio_vs_hand").is_some() && results.get("ratio_vs_lqr").is_some());
    // The certificate: four cells of one robot × six bases, in results.json, results.md and the
    // policy file, where the gateway reads it.
    let cert = &results["certificate"];
    let cells = cert["cells"].as_array().expect("a certificate");
    assert_eq!(cells.len(), 4, "{cert}");
    assert!(cells.iter().all(|c| c["runs"] == 6), "{cert}");
    assert_eq!(cert["nominal_runs"], 12);
    let policy_bytes = std::fs::read(run.join("policy.safetensors")).unwrap();
    let n = u64::from_le_bytes(policy_bytes[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&policy_bytes[8..8 + n]).unwrap();
    let meta = &header["__metadata__"];
    let in_file: Value = serde_json::from_str(meta["certificate"].as_str().unwrap()).unwrap();
    assert_eq!(&in_file, cert);
    // … and on the last line of metrics.jsonl, with how the low runs went.
    let m = metrics(&run);
    assert_eq!(&m[1]["certificate"], cert);
    assert!(m[0].get("certificate").is_none(), "{}", m[0]);
    assert!(cells.iter().all(|c| c["turned"].is_u64()), "{cert}");
    assert!(
        meta["profile"]
            .as_str()
            .unwrap()
            .contains("\"robot\":\"tt4\"")
    );
    assert!(meta["digest"].as_str().unwrap().starts_with("sha256:"));
    // The iterate handed over: the tiny run validates its last (iteration 1) alone.
    let selection = &results["selection"];
    assert_eq!(selection["chosen"], 1, "{selection}");
    assert_eq!(selection["candidates"].as_array().unwrap().len(), 1);
    assert!(run.join("policy-last.safetensors").is_file());
    for png in ["training_cost.png", "distance.png", "validation.png"] {
        let bytes = std::fs::read(run.join(png)).unwrap();
        assert_eq!(&bytes[..4], b"\x89PNG", "{png}");
    }
    let md = std::fs::read_to_string(run.join("results.md")).unwrap();
    assert!(md.contains("![rollout](rollout.gif)"), "{md}");
    assert!(
        md.contains("## Deployable?") && md.contains("Verdict: **"),
        "{md}"
    );
    assert!(
        md.contains("## Which iterate?") && md.contains("| 1 **chosen** |"),
        "{md}"
    );
    assert!(
        md.contains("## Where the time went") && md.contains("| policy linearisation |"),
        "{md}"
    );
    // The policy's rollout from base 0 over the evaluation's 3 s: one frame per control step.
    let gif = std::fs::read(run.join("rollout.gif")).unwrap();
    assert_eq!(&gif[..6], b"GIF89a");
    let mut d = gif::DecodeOptions::new().read_info(gif.as_slice()).unwrap();
    let mut frames = 0;
    while d.read_next_frame().unwrap().is_some() {
        frames += 1;
    }
    assert_eq!(frames, 30);
    assert_eq!(
        &std::fs::read(run.join("rollout.png")).unwrap()[..4],
        b"\x89PNG"
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("policy"));
    // Every process's log is plain text: no colour escapes in a file.
    for entry in std::fs::read_dir(run.join("logs")).unwrap() {
        let path = entry.unwrap().path();
        let log = std::fs::read_to_string(&path).unwrap();
        assert!(
            !log.is_empty() && !log.contains('\x1b'),
            "{}",
            path.display()
        );
    }
    // The saved policy evaluates on its own, with the same JSON shape as eval --controller.
    let out = run_ok({
        let mut c = Command::new(EXE);
        c.args(["eval", "--seconds", "2", "--json", "--policy"])
            .arg(run.join("policy.safetensors"));
        c
    });
    let e: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(e["bases"].as_array().unwrap().len(), 6);
    assert!(e["mean_distance_m"].as_f64().is_some());
}
