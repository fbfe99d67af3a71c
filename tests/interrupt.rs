//! Ctrl-C and SIGTERM stop every phase of `up`. In the final evaluation, where nothing but `up`
//! itself runs, it must exit at once, non-zero, say so, and leave no process, no shared memory
//! and no results of an evaluation that did not finish; during training, a second Ctrl-C exits
//! at once and still leaves nothing behind.

use std::io::{BufRead, BufReader};
use std::process::{Child, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

mod common;

use common::{assert_nothing_left, tiny_config, up_with};

/// `up` with a one-iteration tiny run and a 60-s evaluation, started and waited for until it
/// says it evaluates; the rest of its stderr arrives on the receiver.
fn up_until_it_evaluates(
    run: &std::path::Path,
    cfg: &std::path::Path,
) -> (Child, mpsc::Receiver<String>) {
    let mut child = up_with(cfg, run, &["--workers", "1", "--eval-seconds", "60"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let mut seen = Vec::new();
    let t0 = Instant::now();
    loop {
        let line = rx
            .recv_timeout(Duration::from_secs(120).saturating_sub(t0.elapsed()))
            .unwrap_or_else(|_| {
                let _ = child.kill();
                panic!("no evaluation after {:?}: {seen:#?}", t0.elapsed())
            });
        let evaluating = line.starts_with("evaluating the policy");
        seen.push(line);
        if evaluating {
            break;
        }
    }
    (child, rx)
}

fn signal_during_the_evaluation(signal: i32) {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let cfg = tiny_config(tmp.path(), 1, "");
    let (mut child, stderr) = up_until_it_evaluates(&run, &cfg);
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: kill(2) on the child this test spawned.
    unsafe { libc::kill(child.id() as i32, signal) };
    let t0 = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if t0.elapsed() > Duration::from_secs(3) {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "signal {signal}: up still evaluating {:?} after it",
                t0.elapsed()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stderr: Vec<String> = stderr.iter().collect();
    assert!(
        !status.success(),
        "signal {signal}: up exited {status}: {stderr:#?}"
    );
    assert!(
        stderr
            .iter()
            .any(|l| l.starts_with("interrupted during the final evaluation")),
        "{stderr:#?}"
    );
    assert!(
        run.join("policy.safetensors").exists(),
        "the trained policy is kept"
    );
    assert!(
        !run.join("results.json").exists(),
        "results of an unfinished evaluation"
    );
    assert_nothing_left(&run);
}

#[test]
fn ctrl_c_during_the_final_evaluation_stops_up_at_once() {
    signal_during_the_evaluation(libc::SIGINT);
}

#[test]
fn sigterm_during_the_final_evaluation_stops_up_at_once() {
    signal_during_the_evaluation(libc::SIGTERM);
}

/// A second Ctrl-C while the first stops the cluster exits at once; the children still stop
/// (their parent-death signal) and remove their shared memory.
#[test]
fn a_second_ctrl_c_during_training_exits_at_once_and_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let cfg = tiny_config(tmp.path(), 10_000, "");
    let mut child = up_with(&cfg, &run, &["--workers", "2", "--no-eval"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while std::fs::read_to_string(run.join("metrics.jsonl")).map_or(true, |t| t.is_empty()) {
        assert!(t0.elapsed() < Duration::from_secs(120), "no iteration");
        std::thread::sleep(Duration::from_millis(50));
    }
    for _ in 0..2 {
        // SAFETY: kill(2) on the child this test spawned.
        unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
        std::thread::sleep(Duration::from_millis(5));
    }
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(3) {
            let _ = child.kill();
            panic!("up still running {:?} after two Ctrl-C", t0.elapsed());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert_nothing_left(&run);
}
