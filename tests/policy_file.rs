//! A policy file as every command reads it, through the real binary: its digest verified (a
//! flipped byte refused by every command that loads it), a file without one refused unless
//! accepted, its robot profile used and an explicit configuration that contradicts it refused,
//! and the gateway's word on its certificate.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

// The `up` helpers are for the other tests.
#[allow(dead_code)]
mod common;

use common::{EXE, assert_ok, gateway_on_emulator};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/policy-deployable.safetensors")
}

fn run(args: &[&str]) -> Output {
    Command::new(EXE).args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The fixture's bytes with `edit` applied, written to `dir/name`.
fn edited(dir: &Path, name: &str, edit: impl FnOnce(Vec<u8>) -> Vec<u8>) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, edit(std::fs::read(fixture()).unwrap())).unwrap();
    path
}

/// The file without its `digest` entry: a policy written before files carried one.
fn without_digest(bytes: Vec<u8>) -> Vec<u8> {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    header["__metadata__"]
        .as_object_mut()
        .unwrap()
        .remove("digest")
        .expect("the fixture carries a digest");
    let mut h = serde_json::to_vec(&header).unwrap();
    h.resize(h.len().next_multiple_of(8), b' ');
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(&bytes[8 + n..]);
    out
}

#[test]
fn a_flipped_weight_byte_is_refused_by_every_command_that_loads_the_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = edited(tmp.path(), "flipped.safetensors", |mut b| {
        let last = b.len() - 7;
        b[last] ^= 0x7f;
        b
    });
    let p = bad.to_str().unwrap();
    let out_dir = tmp.path().join("out");
    let gif = tmp.path().join("r.gif");
    let commands: [Vec<&str>; 5] = [
        vec!["eval", "--seconds", "1", "--policy", p],
        vec![
            "render",
            "--seconds",
            "1",
            "--policy",
            p,
            "--out",
            gif.to_str().unwrap(),
        ],
        vec![
            "study",
            "robustness",
            "--policy",
            p,
            "--draws",
            "1",
            "--seconds",
            "1",
        ],
        vec!["certify", "--policy", p, "--robots", "1", "--dry-run"],
        vec![
            "gateway",
            "--robot",
            "udp://127.0.0.1:9",
            "--insecure-no-key",
            "--policy",
            p,
        ],
    ];
    for args in commands {
        let mut args = args.clone();
        if args[0] == "study" {
            args.extend(["--out", out_dir.to_str().unwrap()]);
        }
        let o = run(&args);
        let e = stderr(&o);
        assert!(
            !o.status.success(),
            "{args:?} accepted a damaged policy: {e}"
        );
        assert!(
            e.contains("flipped.safetensors") && e.contains("does not match its digest"),
            "{args:?}: {e}"
        );
    }
    assert!(!gif.exists() && !out_dir.join("study-robustness.json").exists());
}

#[test]
fn a_policy_without_a_digest_loads_only_when_accepted_and_then_with_a_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let old = edited(tmp.path(), "old.safetensors", without_digest);
    let p = old.to_str().unwrap();
    let o = run(&["eval", "--seconds", "1", "--policy", p]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("old.safetensors") && e.contains("--accept-undigested-policy"),
        "{e}"
    );
    let o = run(&[
        "eval",
        "--seconds",
        "1",
        "--policy",
        p,
        "--accept-undigested-policy",
    ]);
    assert_ok(&o, "eval --accept-undigested-policy");
    assert!(
        stderr(&o).contains("WARNING") && stderr(&o).contains("no digest"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_policy_runs_on_the_robot_of_its_profile_and_a_contradicting_config_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let p = fixture();
    let p = p.to_str().unwrap();
    // Without a configuration: the profile's window (0.50–0.66 m), where the policy rolls.
    let o = run(&["eval", "--seconds", "10", "--json", "--policy", p]);
    assert_ok(&o, "eval");
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let own = e["mean_distance_m"].as_f64().unwrap();
    // A configuration that only changes the terrain goes on top of the profile.
    let rough = tmp.path().join("rough.toml");
    std::fs::write(&rough, "[sim.sim.terrain]\nkind = \"rough\"\n").unwrap();
    let o = Command::new(EXE)
        .args([
            "eval",
            "--seconds",
            "10",
            "--json",
            "--policy",
            p,
            "--config",
        ])
        .arg(&rough)
        .output()
        .unwrap();
    assert_ok(&o, "eval on rough ground");
    // The nominal window contradicts the profile: refused, naming the file, the field and both.
    let nominal = tmp.path().join("nominal.toml");
    std::fs::write(
        &nominal,
        "[sim.robot]\nrest_length_min_m = 0.01\nrest_length_max_m = 0.70\n",
    )
    .unwrap();
    for cmd in [
        &["eval", "--seconds", "1"][..],
        &["render", "--seconds", "1", "--out", "x.gif"],
        &["certify", "--robots", "1", "--dry-run"],
    ] {
        let o = Command::new(EXE)
            .args(cmd)
            .args(["--policy", p, "--config"])
            .arg(&nominal)
            .current_dir(tmp.path())
            .output()
            .unwrap();
        assert!(!o.status.success(), "{cmd:?}");
        let e = stderr(&o);
        assert!(
            e.contains("nominal.toml")
                && e.contains("sim.robot.rest_length_min_m = 0.01 (the profile: 0.5)")
                && e.contains("policy-deployable.safetensors"),
            "{cmd:?}: {e}"
        );
    }
    assert!(
        own > 1.0,
        "the policy rolls in its own window: {own} m in 10 s"
    );
    let o = run(&[
        "emulate-robot",
        "--listen",
        "127.0.0.1:0",
        "--insecure-no-key",
        "--robot-of",
        p,
        "--seconds",
        "0.1",
        "--period-ms",
        "1",
    ]);
    assert_ok(&o, "emulate-robot --robot-of");
    assert!(
        stderr(&o).contains("rest lengths 0.5–0.66 m at 10 Hz"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn the_gateway_says_what_robot_the_policy_is_for_and_that_it_failed_its_certificate() {
    let p = fixture();
    let emulator = [
        "--robot-of",
        p.to_str().unwrap(),
        "--seconds",
        "1",
        "--period-ms",
        "10",
    ];
    let gateway = [
        "--policy",
        p.to_str().unwrap(),
        "--cycles",
        "5",
        "--period-ms",
        "10",
        "--target-speed-share",
        "0.8",
    ];
    let (gateway, robot) = gateway_on_emulator(&emulator, &gateway);
    assert_ok(&gateway, "gateway");
    assert_ok(&robot, "emulator");
    let e = stderr(&gateway);
    assert!(
        e.contains(
            "trained for tt4 (tt4-hardware): rest lengths 0.5–0.66 m at 10 Hz, targets unlimited"
        ),
        "{e}"
    );
    // A limit the certificate was not measured under is applied, and said so.
    assert!(
        e.contains("policy: targets at most 0.8 × the motor speed")
            && e.contains("WARNING: --target-speed-share 0.8")
            && e.contains("certificate does not cover this"),
        "{e}"
    );
    assert!(
        e.contains("WARNING") && e.contains("FAILED its certificate"),
        "{e}"
    );
}

#[test]
fn certify_measures_on_other_parameters_only_without_writing_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let copy = edited(tmp.path(), "p.safetensors", |b| b);
    let before = std::fs::read(&copy).unwrap();
    let step = tmp.path().join("step.toml");
    std::fs::write(&step, "[sim.sim]\ndt_s = 0.002\n").unwrap();
    let certify = |extra: &[&str]| {
        Command::new(EXE)
            .args(["certify", "--policy", copy.to_str().unwrap(), "--config"])
            .arg(&step)
            .args(extra)
            .output()
            .unwrap()
    };
    // A certificate measured off the profile never goes into the file.
    let o = certify(&[]);
    assert!(
        !o.status.success() && stderr(&o).contains("--dry-run"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read(&copy).unwrap(), before);
}

#[test]
fn certify_refuses_an_action_noise_out_of_bounds_naming_the_flag_and_leaves_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let copy = edited(tmp.path(), "p.safetensors", |b| b);
    let before = std::fs::read(&copy).unwrap();
    let o = run(&[
        "certify",
        "--policy",
        copy.to_str().unwrap(),
        "--action-noise=-0.5",
    ]);
    let e = stderr(&o);
    assert!(!o.status.success(), "{e}");
    assert!(e.contains("--action-noise = -0.5"), "{e}");
    assert_eq!(std::fs::read(&copy).unwrap(), before);
    let o = run(&[
        "certify",
        "--policy",
        copy.to_str().unwrap(),
        "--dry-run",
        "--target-speed-share",
        "9",
    ]);
    let e = stderr(&o);
    assert!(!o.status.success(), "{e}");
    assert!(
        e.contains("--target-speed-share 9: must be 0 (no limit) or in (0, 4]"),
        "{e}"
    );
}

#[test]
fn certify_writes_every_run_it_judged_and_refuses_a_missing_directory_before_measuring() {
    let tmp = tempfile::tempdir().unwrap();
    let copy = edited(tmp.path(), "p.safetensors", |b| b);
    let before = std::fs::read(&copy).unwrap();
    let p = copy.to_str().unwrap();
    let runs = tmp.path().join("runs.json");
    let quick = ["--robots", "1", "--seconds", "2", "--dry-run", "--runs-out"];
    let o = run(&[
        &["certify", "--policy", p][..],
        &quick,
        &[runs.to_str().unwrap()],
    ]
    .concat());
    assert_ok(&o, "certify --runs-out");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&runs).unwrap()).unwrap();
    let all = v["runs"].as_array().unwrap();
    // The nominal robot twice from each of the six bases, one robot of each of four cells once.
    assert_eq!(all.len(), 6 * 2 + 4 * 6, "{v}");
    assert_eq!(v["cells"].as_array().unwrap().len(), 4);
    let nominal: Vec<f64> = all
        .iter()
        .filter(|r| r["cell"].is_null())
        .map(|r| r["distance_m"].as_f64().unwrap())
        .collect();
    let mean = nominal.iter().sum::<f64>() / nominal.len() as f64;
    assert!((mean - v["nominal_m"].as_f64().unwrap()).abs() < 1e-9);
    assert!(all.iter().all(|r| r["faces"].as_u64().is_some()));
    // Short runs never go into the file, and a missing directory is refused at once.
    let o = run(&["certify", "--policy", p, "--robots", "1", "--seconds", "2"]);
    assert!(
        !o.status.success() && stderr(&o).contains("--dry-run"),
        "{}",
        stderr(&o)
    );
    let nowhere = tmp.path().join("no-such-dir").join("runs.json");
    let o = run(&[
        &["certify", "--policy", p][..],
        &quick,
        &[nowhere.to_str().unwrap()],
    ]
    .concat());
    let e = stderr(&o);
    assert!(
        !o.status.success() && e.contains("no-such-dir") && e.contains("--runs-out"),
        "{e}"
    );
    assert_eq!(std::fs::read(&copy).unwrap(), before);
}
