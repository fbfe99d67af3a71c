//! End-to-end tests of `tt4-cluster up` as real processes (supervisor, learner, workers) talking
//! over iceoryx2 shared memory, on a tiny configuration.

use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;

use common::{EXE, kill9, metrics, pids_with, reports, run_ok, tiny_config, up, up_with};

fn wait_for_metrics(run: &Path, lines: usize, timeout: Duration) {
    let t0 = Instant::now();
    while metrics(run).len() < lines {
        assert!(
            t0.elapsed() < timeout,
            "no metrics line {lines} after {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn finish(child: Child, timeout: Duration) -> Output {
    let t0 = Instant::now();
    let mut child = child;
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            panic!("tt4-cluster up did not finish in {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn same_seed_gives_the_same_metrics_with_1_2_or_6_workers() {
    let tmp = tempfile::tempdir().unwrap();
    // Two of the four conditions "continue from the previous state": their start states run the
    // current policy first, which every worker must rebuild identically.
    let cfg = tiny_config(tmp.path(), 2, "");
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        "conditions = [0, 5]\nwarmup_steps = []",
        "conditions = [0, 5, 0, 5]\nwarmup_steps = [0, 0, 10, 10]",
    );
    std::fs::write(&cfg, text).unwrap();
    let mut runs = Vec::new();
    for workers in ["1", "2", "6"] {
        let run = tmp.path().join(format!("run{workers}"));
        run_ok(up_with(&cfg, &run, &["--workers", workers, "--no-eval"]));
        let m = metrics(&run);
        assert_eq!(m.len(), 2);
        runs.push(reports(&m));
    }
    assert_eq!(runs[0], runs[1], "1 vs 2 workers");
    assert_eq!(runs[0], runs[2], "1 vs 6 workers");
    // The same training in one process (`study` trains in process, seeds 0..K): the same costs,
    // bit for bit, so shared memory and the process split change nothing.
    let text = std::fs::read_to_string(&cfg).unwrap() + "seed = 0\n";
    std::fs::write(&cfg, text).unwrap();
    let run = tmp.path().join("run-seed0");
    run_ok(up_with(&cfg, &run, &["--workers", "2", "--no-eval"]));
    let cluster: Vec<f64> = reports(&metrics(&run))
        .iter()
        .map(|r| r["mean_cost"].as_f64().unwrap())
        .collect();
    let in_process = in_process_costs(&cfg, &tmp.path().join("study"));
    assert_eq!(cluster, in_process, "cluster vs in-process mean costs");
}

#[test]
fn a_killed_worker_is_restarted_and_the_run_completes() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    // Longer rollouts so the kill lands mid-iteration.
    let cfg = tiny_config(tmp.path(), 3, "horizon = 40");
    let cfg_text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("horizon = 10\n", "");
    std::fs::write(&cfg, cfg_text).unwrap();
    let child = {
        let mut c = up_with(&cfg, &run, &["--workers", "2", "--no-eval"]);
        c.stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    wait_for_metrics(&run, 1, Duration::from_secs(120));
    let run_s = run.display().to_string();
    let pid = *pids_with(&["worker", &run_s, "--worker-id 0"])
        .first()
        .expect("worker 0 is running");
    kill9(pid);
    let out = finish(child, Duration::from_secs(240));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains(&format!("worker 0 (pid {pid}) died")),
        "{stderr}"
    );
    let m = metrics(&run);
    assert_eq!(
        m.iter()
            .map(|l| l["iteration"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        vec![0, 1, 2]
    );
    assert!(m.last().unwrap()["worker_restarts"].as_u64().unwrap() >= 1);
    let restarts: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("restarts.json")).unwrap()).unwrap();
    assert_eq!(restarts[0]["pid"], pid as u64);
}

#[test]
fn a_killed_learner_resumes_from_its_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let cfg = tiny_config(tmp.path(), 3, "");
    let child = {
        let mut c = up_with(&cfg, &run, &["--workers", "2", "--no-eval"]);
        c.stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    wait_for_metrics(&run, 1, Duration::from_secs(120));
    let run_s = run.display().to_string();
    let pid = *pids_with(&["learner", &run_s])
        .first()
        .expect("the learner is running");
    kill9(pid);
    let out = finish(child, Duration::from_secs(60));
    assert!(!out.status.success(), "up must fail when its learner dies");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--resume"), "{stderr}");
    let done_before = metrics(&run).len();
    assert!((1..3).contains(&done_before));
    run_ok({
        let mut c = up(&["--workers", "2", "--no-eval", "--resume"]);
        c.arg(&run);
        c
    });
    let m = metrics(&run);
    let iters: Vec<u64> = m.iter().map(|l| l["iteration"].as_u64().unwrap()).collect();
    assert_eq!(
        iters,
        vec![0, 1, 2],
        "resumed run continues where the checkpoint left off"
    );
    // A resumed run reproduces the uninterrupted one.
    let straight = tmp.path().join("straight");
    run_ok(up_with(&cfg, &straight, &["--workers", "2", "--no-eval"]));
    assert_eq!(reports(&m), reports(&metrics(&straight)));
}

#[test]
fn bad_configuration_is_rejected_with_its_name() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("bad.toml");
    std::fs::write(&cfg, "iterations = 2\nhorizon = -3\n").unwrap();
    let out = up(&["--workers", "1"])
        .arg("--config")
        .arg(&cfg)
        .arg("--run-dir")
        .arg(tmp.path().join("r"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("bad.toml") && stderr.contains("horizon"),
        "{stderr}"
    );
    assert!(
        !tmp.path().join("r").join("run.json").exists(),
        "nothing half-written"
    );
    // `--print-config` shows what would train: the file's values, then the flags.
    let good = tiny_config(tmp.path(), 3, "[sim.sim.terrain]\nblock_height_m = 0.15");
    let out = run_ok({
        let mut c = up(&["--print-config", "--terrain", "rough", "--seed", "7"]);
        c.arg("--config").arg(&good);
        c
    });
    let printed: toml::Table = toml::from_str(&String::from_utf8_lossy(&out.stdout)).unwrap();
    assert_eq!(printed["iterations"].as_integer(), Some(3));
    assert_eq!(printed["seed"].as_integer(), Some(7));
    let terrain = &printed["sim"]["sim"]["terrain"];
    assert_eq!(terrain["kind"].as_str(), Some("rough"));
    assert_eq!(terrain["block_height_m"].as_float(), Some(0.15));
}

/// The nominal model's rest-length window (0.01–0.70 m), rather than the hardware's.
const NOMINAL_WINDOW: &str = "[sim.robot]\nrest_length_min_m = 0.01\nrest_length_max_m = 0.70\n";

#[test]
fn invalid_rollouts_are_excluded_from_every_fit_and_counted() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    // A tight strain limit: the most strained exploratory rollouts are flagged by the simulator
    // (a real blow-up check, not an injected fault), the rest train as usual. The nominal
    // window, where a cable may be reeled in to 0.01 m, strains cables most.
    let cfg = tiny_config(
        tmp.path(),
        2,
        &format!("{NOMINAL_WINDOW}[sim.sim]\nmax_cable_strain = 0.2"),
    );
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("horizon = 10", "horizon = 20")
        .replace("samples_per_condition = 3", "samples_per_condition = 8");
    std::fs::write(&cfg, text).unwrap();
    run_ok(up_with(&cfg, &run, &["--workers", "2", "--no-eval"]));
    let m = metrics(&run);
    assert_eq!(m.len(), 2);
    let mut rejected = 0;
    for line in &m {
        let r = line["rollouts_rejected"].as_u64().unwrap();
        assert_eq!(line["report"]["samples_rejected"].as_u64().unwrap(), r);
        assert_eq!(
            line["report"]["samples_used"].as_u64().unwrap() + r,
            16,
            "used + rejected = all"
        );
        rejected += r;
    }
    assert!(rejected > 0, "the strain limit flags some rollouts");
    let log = std::fs::read_to_string(run.join("logs/learner.log")).unwrap();
    assert!(log.contains("rollout rejected"), "rejections are logged");
}

/// Mean cost per iteration of the in-process training of `cfg` (`study` trains in process).
fn in_process_costs(cfg: &Path, out: &Path) -> Vec<f64> {
    // `study obs` sets the observation space itself: the one `up` would train with.
    let printed = run_ok({
        let mut c = up(&["--print-config", "--config"]);
        c.arg(cfg);
        c
    });
    let resolved: toml::Table = toml::from_str(&String::from_utf8_lossy(&printed.stdout)).unwrap();
    let space = resolved["obs_space"].as_str().unwrap();
    let mut c = Command::new(EXE);
    c.args(["study", "obs", "--seeds", "1", "--only", space])
        .args([
            "--eval-seconds",
            "1",
            "--long-eval-seconds",
            "0",
            "--config",
        ])
        .arg(cfg)
        .arg("--out")
        .arg(out);
    run_ok(c);
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("study-obs.json")).unwrap())
            .unwrap();
    report["variants"][0]["costs"][0]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

#[test]
fn a_condition_left_short_of_valid_rollouts_gets_replacement_rounds() {
    let tmp = tempfile::tempdir().unwrap();
    // MDGPS needs 2 valid rollouts per condition; with 2 per round and a tight strain limit some
    // condition falls short, and the learner asks for 2 more (sample indices 2, 3) instead of
    // aborting.
    let cfg = tiny_config(
        tmp.path(),
        2,
        &format!("seed = 0\n{NOMINAL_WINDOW}[sim.sim]\nmax_cable_strain = 0.2"),
    );
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("horizon = 10", "horizon = 20")
        .replace("samples_per_condition = 3", "samples_per_condition = 2");
    std::fs::write(&cfg, text).unwrap();
    let run = tmp.path().join("run");
    run_ok(up_with(&cfg, &run, &["--workers", "2", "--no-eval"]));
    let log = std::fs::read_to_string(run.join("logs/learner.log")).unwrap();
    assert!(log.contains("replacement rollouts"), "{log}");
    let m = metrics(&run);
    let rolled: Vec<u64> = m
        .iter()
        .map(|l| {
            l["report"]["samples_used"].as_u64().unwrap() + l["rollouts_rejected"].as_u64().unwrap()
        })
        .collect();
    assert!(
        rolled.iter().any(|&n| n > 4),
        "a round beyond the first 2 × 2: {rolled:?}"
    );
    // The in-process sampler runs the same rounds with the same seeds.
    let cluster: Vec<f64> = reports(&m)
        .iter()
        .map(|r| r["mean_cost"].as_f64().unwrap())
        .collect();
    assert_eq!(cluster, in_process_costs(&cfg, &tmp.path().join("study")));
    // Sampling the local controllers (published once per iteration): workers keep them for the
    // iteration's replacement rounds.
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(&cfg, format!("sample_on_policy = false\n{text}")).unwrap();
    let run = tmp.path().join("run-local");
    run_ok(up_with(&cfg, &run, &["--workers", "2", "--no-eval"]));
    let log = std::fs::read_to_string(run.join("logs/learner.log")).unwrap();
    assert!(log.contains("replacement rollouts"), "{log}");
    // A limit no rollout survives ends the run after the last round, saying why.
    let hopeless = text.replace("max_cable_strain = 0.2", "max_cable_strain = 0.15");
    std::fs::write(&cfg, hopeless).unwrap();
    let out = up_with(
        &cfg,
        &tmp.path().join("run-hopeless"),
        &["--workers", "2", "--no-eval"],
    )
    .output()
    .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("fewer than 2 valid rollouts after 4 sampling rounds"),
        "{stderr}"
    );
}

#[test]
fn up_with_gateway_drives_the_emulated_robot_with_the_runs_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    // Every block the gateway builds: the IMUs, the encoders and its own last command.
    let cfg = tiny_config(tmp.path(), 6, "obs_space = \"acc6+motors+command\"");
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("horizon = 10", "horizon = 30");
    std::fs::write(&cfg, text).unwrap();
    let port = 20_000 + std::process::id() % 20_000;
    let robot = format!("127.0.0.1:{port}");
    // The link is authenticated: both ends read the key `keygen` wrote.
    let key = tmp.path().join("robot.key");
    let keygen = Command::new(EXE)
        .args(["keygen", key.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(keygen.status.success(), "{keygen:?}");
    let key = key.to_str().unwrap();
    // The deployment that meets the sim-to-real bar: calibrated, a quarter of σ of noise.
    let calibration = tmp.path().join("calibration.json");
    std::fs::write(
        &calibration,
        format!("{{\"rest_offset_m\": [{}]}}", ["0.002"; 24].join(", ")),
    )
    .unwrap();
    let mut emulator = Command::new(EXE)
        .args(["emulate-robot", "--listen", &robot, "--key", key])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let gateway = format!("udp://{robot}");
    // A missing calibration is refused before anything starts, naming the file.
    let missing = tmp.path().join("no-such-calibration.json");
    let refused = up_with(
        &cfg,
        &tmp.path().join("refused"),
        &[
            "--workers",
            "1",
            "--gateway",
            &gateway,
            "--gateway-key",
            key,
            "--gateway-calibration",
            missing.to_str().unwrap(),
        ],
    )
    .output()
    .unwrap();
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(stderr.contains("no-such-calibration.json"), "{stderr}");
    assert!(!tmp.path().join("refused").exists(), "nothing written");
    let out = up_with(
        &cfg,
        &run,
        &[
            "--workers",
            "2",
            "--no-eval",
            "--gateway",
            &gateway,
            "--gateway-key",
            key,
            "--gateway-action-noise",
            "0.25",
            "--gateway-calibration",
            calibration.to_str().unwrap(),
        ],
    )
    .output()
    .unwrap();
    let _ = emulator.kill();
    let _ = emulator.wait();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let log = std::fs::read_to_string(run.join("logs/gateway.log")).unwrap();
    let received: u64 = log
        .lines()
        .find_map(|l| l.split("policies received ").nth(1))
        .and_then(|r| r.split(',').next())
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no follow report in the gateway log:\n{log}"));
    assert!(received >= 1, "{log}");
    assert!(
        log.contains("policy sampled at 0.25 σ, calibrated on"),
        "the gateway runs the deployment asked for:\n{log}"
    );
    let commands: u64 = log
        .lines()
        .find_map(|l| l.split(" cycles, ").nth(1))
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(
        commands > 0,
        "the robot was commanded by the run's policy:\n{log}"
    );
}
