//! A run across hosts, on one machine: `up --listen` on loopback with one local worker, and
//! `join` with two workers standing for a second host (its own iceoryx2 prefix, its own
//! supervisor and bridge), the two talking over Zenoh on TCP.

use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;

use common::{EXE, assert_ok, metrics, reports, tiny_config, up_with};

/// A TCP port nobody listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn join(endpoint: &str, run_dir: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(EXE);
    c.args(["join", endpoint, "--run-dir"])
        .arg(run_dir)
        .args(args)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

/// Spawns `c` with its output captured and the bridges' admissions in their logs.
fn spawn(mut c: Command) -> Child {
    c.env("RUST_LOG", "warn,tt4_cluster::net=info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn finish(mut child: Child, timeout: Duration, what: &str) -> Output {
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > timeout {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "{what} did not finish in {timeout:?}\nstderr:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    child.wait_with_output().unwrap()
}

/// Every pid whose command line holds `needle`.
fn pids_with(needle: &str) -> Vec<i32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        if String::from_utf8_lossy(&cmd)
            .replace('\0', " ")
            .contains(needle)
        {
            out.push(pid);
        }
    }
    out
}

/// `up` with one local worker, listening on `endpoint`, plus `extra` flags.
fn up_listening(cfg: &Path, run: &Path, endpoint: &str, extra: &[&str]) -> Child {
    let mut args = vec!["--workers", "1", "--no-eval", "--listen", endpoint];
    args.extend_from_slice(extra);
    spawn(up_with(cfg, run, &args))
}

fn iterations(m: &[Value]) -> Vec<u64> {
    m.iter().map(|l| l["iteration"].as_u64().unwrap()).collect()
}

#[test]
fn one_local_and_two_joined_workers_train_exactly_as_three_local_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_config(tmp.path(), 2, "");
    let local = tmp.path().join("local3");
    let out = up_with(&cfg, &local, &["--workers", "3", "--no-eval"])
        .output()
        .unwrap();
    assert_ok(&out, "up --workers 3");

    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let run = tmp.path().join("spread");
    // Sampling starts only once the joined host's two workers take part, so both hosts roll
    // out every iteration.
    let up = up_listening(&cfg, &run, &endpoint, &["--wait-for-workers", "3"]);
    let joined = spawn(join(
        &endpoint,
        &tmp.path().join("host-b"),
        &["--workers", "2"],
    ));
    let up = finish(up, Duration::from_secs(300), "up --listen");
    assert_ok(&up, "up --listen");
    let joined = finish(joined, Duration::from_secs(60), "join");
    assert_ok(&joined, "join");
    assert_eq!(
        reports(&metrics(&run)),
        reports(&metrics(&local)),
        "1 local + 2 joined workers vs 3 local workers"
    );
    for line in metrics(&run) {
        assert_eq!(line["rollouts_reassigned"], 0);
        assert_eq!(line["hosts_lost"], 0);
    }
    let bridge = std::fs::read_to_string(run.join("logs/bridge.log")).unwrap();
    assert!(bridge.contains("host joined"), "{bridge}");
    // The joined host's workers were ids 1 and 2 and left on the learner's shutdown.
    for w in [1, 2] {
        assert!(
            tmp.path()
                .join(format!("host-b/logs/worker-{w}.log"))
                .exists()
        );
    }
}

#[test]
fn a_joined_host_killed_mid_run_has_its_rollouts_dealt_again_and_may_rejoin() {
    let tmp = tempfile::tempdir().unwrap();
    // Longer rollouts and more of them, so the kill lands while the joined host samples.
    let cfg = tiny_config(tmp.path(), 3, "");
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("horizon = 10", "horizon = 60")
        .replace("samples_per_condition = 3", "samples_per_condition = 9");
    std::fs::write(&cfg, text).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let run = tmp.path().join("run");
    let up = up_listening(&cfg, &run, &endpoint, &["--wait-for-workers", "3"]);
    let host_b = tmp.path().join("host-b");
    let mut joined = spawn(join(&endpoint, &host_b, &["--workers", "2"]));
    let t0 = Instant::now();
    while metrics(&run).is_empty() {
        assert!(
            t0.elapsed() < Duration::from_secs(180),
            "no first iteration"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // Into the second iteration's sampling (about 2 s of it on an idle machine).
    std::thread::sleep(Duration::from_millis(500));
    // The joined host's processes, all at once, as a power cut would.
    let needle = host_b.display().to_string();
    let victims = pids_with(&needle);
    assert!(victims.len() >= 3, "join and its two workers: {victims:?}");
    for pid in &victims {
        let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
    }
    let _ = joined.wait();
    // The host comes back (a new join, new host id) and takes part in later rounds.
    let rejoined = spawn(join(
        &endpoint,
        &tmp.path().join("host-b-again"),
        &["--workers", "2"],
    ));
    let up = finish(up, Duration::from_secs(300), "up --listen");
    assert_ok(&up, "up --listen after a joined host was killed");
    let rejoined = finish(rejoined, Duration::from_secs(60), "the second join");
    let m = metrics(&run);
    assert_eq!(iterations(&m), vec![0, 1, 2]);
    assert!(m.last().unwrap()["hosts_lost"].as_u64().unwrap() >= 1);
    let learner = std::fs::read_to_string(run.join("logs/learner.log")).unwrap();
    assert!(
        learner.contains("their rollouts are reassigned")
            || learner.contains("this round is dealt over the workers left"),
        "the learner logs the reassignment:\n{learner}"
    );
    let bridge = std::fs::read_to_string(run.join("logs/bridge.log")).unwrap();
    assert!(bridge.contains("host lost"), "{bridge}");
    // The second join either took part or arrived as the run ended; it never fails the run,
    // and if it took part it left cleanly on the shutdown.
    if bridge.matches("host joined").count() >= 2 {
        assert_ok(&rejoined, "the second join");
    }
    // Whoever rolled each sample out, the iterations learned the same as on one host.
    let local = tmp.path().join("local");
    let out = up_with(&cfg, &local, &["--workers", "1", "--no-eval"])
        .output()
        .unwrap();
    assert_ok(&out, "the same run on one host");
    assert_eq!(reports(&m), reports(&metrics(&local)));
}

#[test]
fn a_join_with_another_configuration_hash_is_refused_on_both_sides() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_config(tmp.path(), 30, "");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let run = tmp.path().join("run");
    let up = up_listening(&cfg, &run, &endpoint, &[]);
    // The bridge must be listening: retry while nothing answers at all.
    let t0 = Instant::now();
    let out = loop {
        let out = join(
            &endpoint,
            &tmp.path().join("host-b"),
            &["--workers", "1", "--config-hash", "00000000deadbeef"],
        )
        .output()
        .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        if stderr.contains("refused") || t0.elapsed() > Duration::from_secs(60) {
            break out;
        }
        std::thread::sleep(Duration::from_millis(300));
    };
    let _ = Command::new("kill")
        .args(["-TERM", &up.id().to_string()])
        .status();
    let _ = finish(up, Duration::from_secs(30), "up after SIGTERM");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a refused join must fail: {stderr}");
    assert!(
        stderr.contains("refused this host")
            && stderr.contains("configuration hash 00000000deadbeef"),
        "{stderr}"
    );
    let bridge = std::fs::read_to_string(run.join("logs/bridge.log")).unwrap();
    assert!(
        bridge.contains("join refused") && bridge.contains("00000000deadbeef"),
        "{bridge}"
    );
    // Nothing of the refused host's was started.
    assert!(!tmp.path().join("host-b/logs").exists());
}

#[test]
fn with_a_link_key_only_hosts_holding_it_take_part() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_config(tmp.path(), 1, "");
    let (key, other) = (tmp.path().join("link.key"), tmp.path().join("other.key"));
    for k in [&key, &other] {
        let out = Command::new(EXE).arg("keygen").arg(k).output().unwrap();
        assert_ok(&out, "keygen");
    }
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let run = tmp.path().join("run");
    let key_s = key.display().to_string();
    let up = up_listening(
        &cfg,
        &run,
        &endpoint,
        &["--link-key", &key_s, "--wait-for-workers", "2"],
    );
    let other_s = other.display().to_string();
    let out = join(
        &endpoint,
        &tmp.path().join("intruder"),
        &["--workers", "1", "--link-key", &other_s],
    )
    .output()
    .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a host with another key joined: {stderr}"
    );
    assert!(stderr.contains("the same --link-key"), "{stderr}");
    let joined = spawn(join(
        &endpoint,
        &tmp.path().join("host-b"),
        &["--workers", "1", "--link-key", &key_s],
    ));
    let up = finish(up, Duration::from_secs(120), "up --listen --link-key");
    assert_ok(&up, "up --listen --link-key");
    assert_ok(
        &finish(joined, Duration::from_secs(60), "join"),
        "join with the key",
    );
    assert_eq!(metrics(&run).len(), 1);
}
