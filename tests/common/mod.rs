//! What the end-to-end tests share: the binary, a tiny training configuration, the `up` command
//! line and a free loopback port.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

pub const EXE: &str = env!("CARGO_BIN_EXE_tt4-cluster");

/// The certificate and validation set of a tiny run: one robot per cell, 3-s and 2-s runs (the
/// real ones are 60 s).
#[allow(dead_code)] // not every test crate runs `up`
pub const TINY_CERTIFICATE: &str = "certificate.robots_per_cell = 1\ncertificate.seconds = 3.0\nvalidation.robots_per_cell = 1\nvalidation.runs_per_robot = 1\nvalidation.seconds = 2.0\n";

#[allow(dead_code)] // not every test crate runs `up`
/// 2 conditions, 3 rollouts, 1-s horizon, a small network, `iterations` iterations, plus `extra`
/// TOML lines (and [`TINY_CERTIFICATE`]); written into `dir`.
pub fn tiny_config(dir: &Path, iterations: usize, extra: &str) -> PathBuf {
    let path = dir.join("tiny.toml");
    let text = format!(
        "{TINY_CERTIFICATE}iterations = {iterations}\nhorizon = 10\nsamples_per_condition = 3\nconditions = [0, 5]\nwarmup_steps = []\nhidden = [32, 32]\n{extra}\n"
    );
    std::fs::write(&path, text).unwrap();
    path
}

#[allow(dead_code)] // not every test crate runs `up`
/// `tt4-cluster up ARGS`, logging warnings only.
pub fn up(args: &[&str]) -> Command {
    let mut c = Command::new(EXE);
    c.arg("up").args(args).env("RUST_LOG", "warn");
    c
}

#[allow(dead_code)] // not every test crate runs `up`
/// `up ARGS --config CFG --run-dir RUN`.
pub fn up_with(cfg: &Path, run: &Path, args: &[&str]) -> Command {
    let mut c = up(args);
    c.arg("--config").arg(cfg).arg("--run-dir").arg(run);
    c
}

/// Asserts that a finished command succeeded; the message names it and shows its stderr.
#[allow(dead_code)] // not every test crate runs commands to completion
pub fn assert_ok(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed: {}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs `c` to completion and asserts that it succeeded.
#[allow(dead_code)]
pub fn run_ok(mut c: Command) -> Output {
    let out = c.output().expect("spawn tt4-cluster");
    assert_ok(&out, "tt4-cluster");
    out
}

/// A UDP port on loopback that was free a moment ago (for an emulated robot).
#[allow(dead_code)] // for the tests that run the gateway
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `emulate-robot --listen <a free loopback port> --insecure-no-key EMULATOR_ARGS`, then, once
/// it listens, `gateway --robot udp://… --insecure-no-key GATEWAY_ARGS` to its end: the
/// gateway's output and the emulator's (which ends on its own `--seconds`).
#[allow(dead_code)] // for the tests that run the gateway
pub fn gateway_on_emulator(emulator_args: &[&str], gateway_args: &[&str]) -> (Output, Output) {
    let listen = format!("127.0.0.1:{}", free_udp_port());
    let mut emulator = Command::new(EXE)
        .args(["emulate-robot", "--listen", &listen, "--insecure-no-key"])
        .args(emulator_args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let log = wait_until_listening(&mut emulator);
    let robot = format!("udp://{listen}");
    let gateway = Command::new(EXE)
        .args(["gateway", "--robot", &robot, "--insecure-no-key"])
        .args(gateway_args)
        .output()
        .unwrap();
    let mut emulated = emulator.wait_with_output().unwrap();
    emulated.stderr = log.join().unwrap();
    (gateway, emulated)
}

/// Waits until the emulator `child` (its stderr piped, logging at info) says it listens: it
/// settles its robot first, which on a loaded machine takes longer than any fixed wait, and a
/// gateway that starts before it gets no frames. The thread goes on collecting its stderr.
#[allow(dead_code)] // for the tests that run the emulator
pub fn wait_until_listening(child: &mut std::process::Child) -> std::thread::JoinHandle<Vec<u8>> {
    let stderr = child.stderr.take().expect("the emulator's stderr is piped");
    let (ready, listening) = std::sync::mpsc::channel();
    let log = std::thread::spawn(move || {
        use std::io::BufRead;
        let mut all = Vec::new();
        for line in std::io::BufReader::new(stderr)
            .split(b'\n')
            .map_while(Result::ok)
        {
            if String::from_utf8_lossy(&line).contains("emulated TT-4 running") {
                let _ = ready.send(());
            }
            all.extend_from_slice(&line);
            all.push(b'\n');
        }
        all
    });
    let _ = listening.recv_timeout(Duration::from_secs(60));
    log
}

/// Every line of RUN/metrics.jsonl (none if it does not exist yet).
#[allow(dead_code)] // not every test crate reads metrics
pub fn metrics(run: &Path) -> Vec<Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The learner's reports without their wall-clock timings.
#[allow(dead_code)]
pub fn reports(m: &[Value]) -> Vec<Value> {
    m.iter()
        .map(|l| {
            let mut r = l["report"].clone();
            r.as_object_mut().unwrap().remove("seconds");
            r
        })
        .collect()
}

#[allow(dead_code)] // for the tests that watch processes
/// Pids of the processes whose command line contains every one of `needles`.
pub fn pids_with(needles: &[&str]) -> Vec<i32> {
    let mut pids = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        if needles.iter().all(|n| cmd.contains(n)) {
            pids.push(pid);
        }
    }
    pids
}

#[allow(dead_code)]
pub fn kill9(pid: i32) {
    // SAFETY: kill(2); at worst the process is already gone.
    unsafe { libc::kill(pid, libc::SIGKILL) };
}

#[allow(dead_code)]
/// Files under /dev/shm and iceoryx2's /tmp/iceoryx2 whose name contains `prefix`.
pub fn shm_files_of(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, found: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, prefix, found);
            } else if entry.file_name().to_string_lossy().contains(prefix) {
                found.push(path);
            }
        }
    }
    let mut found = Vec::new();
    walk(Path::new("/dev/shm"), prefix, &mut found);
    walk(Path::new("/tmp/iceoryx2"), prefix, &mut found);
    found
}

#[allow(dead_code)]
pub fn ipc_prefix(run: &Path) -> String {
    let spec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("run.json")).unwrap()).unwrap();
    spec["ipc_prefix"].as_str().unwrap().to_owned()
}

/// Within 2 s: no process whose command line names the run directory, no shared memory of its
/// prefix.
#[allow(dead_code)]
pub fn assert_nothing_left(run: &Path) {
    let (run_s, prefix) = (run.display().to_string(), ipc_prefix(run));
    let t0 = Instant::now();
    loop {
        let (pids, files) = (pids_with(&[&run_s]), shm_files_of(&prefix));
        if pids.is_empty() && files.is_empty() {
            return;
        }
        if t0.elapsed() > Duration::from_secs(2) {
            for &pid in &pids {
                kill9(pid);
            }
            panic!("left 2 s after the supervisor: processes {pids:?}, files {files:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
