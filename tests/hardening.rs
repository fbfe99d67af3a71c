//! `up` leaves nothing behind and overwrites nothing: however the supervisor ends (giving up on a
//! crashing worker, or killed itself), no process of the run and no shared-memory file of its
//! prefix survives it; a non-empty run directory is refused untouched; and one run directory has
//! one supervisor at a time. Nothing that lies is used: a damaged or inconsistent checkpoint, a
//! NaN policy, a value past its bound, or an unwritable run directory is refused up front,
//! naming the file, the tensor or the field.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;

use common::{assert_nothing_left, kill9, pids_with, tiny_config, up, up_with};

fn spawn_piped(mut c: Command) -> Child {
    c.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn resume(run: &Path) -> Command {
    let mut c = up(&["--workers", "1", "--no-eval", "--resume"]);
    c.arg(run);
    c
}

/// Waits until some line of `RUN/metrics.jsonl` exists (the whole cluster is up and sampling).
fn wait_for_first_iteration(run: &Path, timeout: Duration) {
    let t0 = Instant::now();
    while std::fs::read_to_string(run.join("metrics.jsonl")).map_or(true, |t| t.is_empty()) {
        assert!(t0.elapsed() < timeout, "no iteration after {timeout:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn wait_with_timeout(mut child: Child, timeout: Duration) -> Output {
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > timeout {
            let _ = child.kill();
            panic!("tt4-cluster up did not finish in {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn a_supervisor_that_gives_up_leaves_no_process_or_shared_memory() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let cfg = tiny_config(tmp.path(), 10_000, "");
    let child = spawn_piped(up_with(&cfg, &run, &["--workers", "2", "--no-eval"]));
    wait_for_first_iteration(&run, Duration::from_secs(120));
    // The budget of 2 workers is 16 restarts: kill worker 0 whenever it is back until `up` quits.
    let run_s = run.display().to_string();
    let mut child = child;
    let (mut killed, t0) = (Vec::new(), Instant::now());
    while child.try_wait().unwrap().is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "still up after {killed:?}"
        );
        for pid in pids_with(&["worker", &run_s, "--worker-id 0"]) {
            if !killed.contains(&pid) {
                kill9(pid);
                killed.push(pid);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = wait_with_timeout(child, Duration::from_secs(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("worker restarts: giving up"), "{stderr}");
    assert_nothing_left(&run);
}

#[test]
fn a_killed_supervisor_leaves_no_process_or_shared_memory() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let cfg = tiny_config(tmp.path(), 10_000, "");
    let child = spawn_piped(up_with(&cfg, &run, &["--workers", "2", "--no-eval"]));
    wait_for_first_iteration(&run, Duration::from_secs(120));
    kill9(child.id() as i32);
    wait_with_timeout(child, Duration::from_secs(1));
    assert_nothing_left(&run);
}

/// Every file under `dir` with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut files = BTreeMap::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for entry in std::fs::read_dir(&d).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                todo.push(path.clone());
                files.insert(path, Vec::new());
            } else {
                files.insert(path.clone(), std::fs::read(&path).unwrap());
            }
        }
    }
    files
}

#[test]
fn a_non_empty_run_directory_is_refused_and_left_untouched() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny_config(tmp.path(), 1, "");
    // A finished run, and a directory that holds something else.
    let run = tmp.path().join("run");
    let out = up_with(&cfg, &run, &["--workers", "1", "--no-eval"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let other = tmp.path().join("other");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "mine").unwrap();
    for dir in [&run, &other] {
        let before = snapshot(dir);
        let out = up_with(&cfg, dir, &["--workers", "1", "--no-eval"])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{stderr}");
        assert!(stderr.contains(&dir.display().to_string()), "{stderr}");
        assert_eq!(snapshot(dir), before, "{} changed", dir.display());
    }
    // An empty directory is fine.
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let out = up_with(&cfg, &empty, &["--workers", "1", "--no-eval"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_second_resume_of_a_running_run_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let cfg = tiny_config(tmp.path(), 10_000, "");
    let mut first = spawn_piped(up_with(&cfg, &run, &["--workers", "1", "--no-eval"]));
    wait_for_first_iteration(&run, Duration::from_secs(120));
    let spec_before = std::fs::read(run.join("run.json")).unwrap();
    // Refused at once; a second up that runs instead is stopped rather than waited for.
    let mut second = spawn_piped(resume(&run));
    let t0 = Instant::now();
    while second.try_wait().unwrap().is_none() && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let refused_at_once = second.try_wait().unwrap().is_some();
    let still_running = first.try_wait().unwrap().is_none();
    for up in [&mut second, &mut first] {
        let _ = up.kill();
        let _ = up.wait();
    }
    assert!(
        refused_at_once,
        "a second up --resume ran alongside the first"
    );
    let out = second.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(still_running, "the first up ended early");
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains(&run.display().to_string()), "{stderr}");
    assert!(stderr.contains(&format!("pid {}", first.id())), "{stderr}");
    assert_eq!(std::fs::read(run.join("run.json")).unwrap(), spec_before);
    assert_nothing_left(&run);
}

#[test]
fn a_bad_link_key_is_refused_before_anything_starts_or_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let cfg = tiny_config(tmp.path(), 1, "");
    let key = tmp.path().join("link.key");
    std::fs::write(&key, "0123\n").unwrap();
    let private = std::os::unix::fs::PermissionsExt::from_mode(0o600);
    std::fs::set_permissions(&key, private).unwrap();
    let listen = format!("tcp/127.0.0.1:{}", common::free_udp_port());
    let key_arg = key.display().to_string();
    let args = [
        "--workers",
        "1",
        "--no-eval",
        "--listen",
        &listen,
        "--link-key",
        &key_arg,
    ];
    let out = up_with(&cfg, &run, &args).output().unwrap();
    let stderr = stderr_of(&out);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("--link-key") && stderr.contains("link.key"),
        "{stderr}"
    );
    // Nothing started, nothing written: the directory is free for the run once the key is good.
    assert!(!run.exists(), "{stderr}");
}

fn stderr_of(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A finished one-iteration tiny run in `tmp/run`.
fn finished_run(tmp: &Path) -> PathBuf {
    let run = tmp.join("run");
    let cfg = tiny_config(tmp, 1, "");
    let out = up_with(&cfg, &run, &["--workers", "1", "--no-eval"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr_of(&out));
    run
}

/// `up --resume RUN`, which must fail at once (before any process starts).
fn refused_resume(run: &Path) -> String {
    let out = wait_with_timeout(spawn_piped(resume(run)), Duration::from_secs(30));
    let stderr = stderr_of(&out);
    assert!(!out.status.success(), "resumed: {stderr}");
    assert!(
        !stderr.contains("continue with"),
        "advises resuming a checkpoint that cannot load: {stderr}"
    );
    stderr
}

#[test]
fn resume_refuses_a_damaged_or_inconsistent_checkpoint_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let run = finished_run(tmp.path());
    let ckpt = run.join("checkpoint");
    // A manifest claiming more iterations than the run's configuration trains (1).
    let manifest = ckpt.join("checkpoint.json");
    let original = std::fs::read_to_string(&manifest).unwrap();
    let mut m: serde_json::Value = serde_json::from_str(&original).unwrap();
    m["iteration"] = 99.into();
    std::fs::write(&manifest, m.to_string()).unwrap();
    let e = refused_resume(&run);
    assert!(
        e.contains("checkpoint.json") && e.contains("iteration 99"),
        "{e}"
    );
    std::fs::write(&manifest, original).unwrap();
    // One flipped byte in the middle of the state file.
    let state = ckpt.join("state-000001.safetensors");
    let mut bytes = std::fs::read(&state).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&state, bytes).unwrap();
    let e = refused_resume(&run);
    assert!(
        e.contains("state-000001.safetensors") && e.contains("SHA-256"),
        "{e}"
    );
    // Damaged after `up` checked it: the learner itself says so by its exit code, which the
    // supervisor reads to advise a restore instead of `--resume`.
    let out = Command::new(common::EXE)
        .args(["learner", "--resume", "--run-dir"])
        .arg(&run)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let e = stderr_of(&out);
    assert_eq!(
        out.status.code(),
        Some(tt4_learner::process::EXIT_CHECKPOINT_UNLOADABLE.into()),
        "{e}"
    );
    assert!(e.contains("cannot resume") && e.contains("SHA-256"), "{e}");
}

#[test]
fn eval_refuses_a_nan_policy_naming_the_tensor() {
    use tt4_shared::mlp::MlpPolicy;
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("nan.safetensors");
    let rods = tt4_shared::obs::ObservationSpace::parse("rods").unwrap();
    let dim = rods.dim();
    let mut policy = MlpPolicy::new(rods, &[8], tt4_shared::state::ACTION_DIM, 1);
    policy.network_params_mut()[dim * 8 + 3] = f32::NAN; // in layers.0.bias
    policy.save(&path).unwrap();
    let out = Command::new(common::EXE)
        .args(["eval", "--seconds", "1", "--policy"])
        .arg(&path)
        .output()
        .unwrap();
    let e = stderr_of(&out);
    assert!(!out.status.success(), "{e}");
    assert!(
        e.contains("nan.safetensors") && e.contains("`layers.0.bias`"),
        "{e}"
    );
}

/// Makes a directory unwritable, for root too (the immutable attribute), until dropped.
struct Unwritable(PathBuf);

impl Unwritable {
    const FS_IMMUTABLE_FL: libc::c_int = 0x10;

    fn set(dir: &Path, on: bool) -> std::io::Result<()> {
        use std::os::fd::AsRawFd;
        let f = std::fs::File::open(dir)?;
        let mut flags: libc::c_int = 0;
        // SAFETY: FS_IOC_{GET,SET}FLAGS read and write one int through a pointer to a local.
        unsafe {
            if libc::ioctl(f.as_raw_fd(), libc::FS_IOC_GETFLAGS, &mut flags) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            flags = if on {
                flags | Self::FS_IMMUTABLE_FL
            } else {
                flags & !Self::FS_IMMUTABLE_FL
            };
            if libc::ioctl(f.as_raw_fd(), libc::FS_IOC_SETFLAGS, &flags) != 0 {
                return Err(std::io::Error::last_os_error());
            }
        }
        Ok(())
    }

    fn new(dir: &Path) -> Self {
        use std::os::unix::fs::PermissionsExt;
        // Not root (or no CAP_LINUX_IMMUTABLE): the mode bits are enough.
        if Self::set(dir, true).is_err() {
            std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o555)).unwrap();
        }
        let probe = dir.join("probe");
        assert!(
            std::fs::write(&probe, b"").is_err(),
            "{} is still writable",
            dir.display()
        );
        Self(dir.to_path_buf())
    }
}

impl Drop for Unwritable {
    fn drop(&mut self) {
        use std::os::unix::fs::PermissionsExt;
        let _ = Self::set(&self.0, false);
        let _ = std::fs::set_permissions(&self.0, std::fs::Permissions::from_mode(0o755));
    }
}

#[test]
fn an_unwritable_run_directory_is_refused_naming_the_path() {
    let tmp = tempfile::tempdir().unwrap();
    let run = finished_run(tmp.path());
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let cfg = tmp.path().join("tiny.toml");
    for (dir, resumed) in [(&run, true), (&empty, false)] {
        let _guard = Unwritable::new(dir);
        let c = if resumed {
            resume(dir)
        } else {
            up_with(&cfg, dir, &["--workers", "1", "--no-eval"])
        };
        let out = wait_with_timeout(spawn_piped(c), Duration::from_secs(30));
        let e = stderr_of(&out);
        assert!(!out.status.success(), "{e}");
        assert!(e.contains(&dir.display().to_string()), "{e}");
    }
}

#[test]
fn every_command_reads_the_readme_configuration() {
    let readme =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap();
    let after = &readme[readme.find("Every command takes `--config").unwrap()..];
    let start = after.find("```toml\n").unwrap() + "```toml\n".len();
    let example = &after[start..start + after[start..].find("```").unwrap()];
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("readme.toml");
    std::fs::write(&cfg, example).unwrap();
    let run = |args: &[&str], cfg: &Path| {
        let out = Command::new(common::EXE)
            .args(args)
            .arg("--config")
            .arg(cfg)
            .env("RUST_LOG", "warn")
            .output()
            .unwrap();
        (out.status.success(), stderr_of(&out), out.stdout)
    };
    let (ok, e, printed) = run(&["up", "--print-config"], &cfg);
    assert!(ok, "up: {e}");
    let printed: toml::Table = toml::from_str(&String::from_utf8_lossy(&printed)).unwrap();
    assert_eq!(
        printed["sim"]["sim"]["terrain"]["kind"].as_str(),
        Some("rough")
    );
    let (ok, e, _) = run(&["sim", "--seconds", "0.2", "--json"], &cfg);
    assert!(ok, "sim: {e}");
    // The simulator's own layout is refused with the spelling every command takes.
    std::fs::write(&cfg, "[robot]\nrod_mass_kg = 0.5\n").unwrap();
    let (ok, e, _) = run(&["sim", "--seconds", "0.2"], &cfg);
    assert!(
        !ok && e.contains("readme.toml") && e.contains("[sim.robot]"),
        "{e}"
    );
}

#[test]
fn values_past_their_bounds_are_refused_before_anything_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        ("horizon = 9223372036854775807", "horizon"),
        ("[sim.robot]\nrod_mass_kg = 1e308", "sim.robot.rod_mass_kg"),
        ("[cost]\nvelocity_weight = 1e308", "cost.velocity_weight"),
    ];
    for (extra, field) in cases {
        let cfg = tiny_config(tmp.path(), 1, extra);
        let run = tmp.path().join("never");
        let out = wait_with_timeout(
            spawn_piped(up_with(&cfg, &run, &["--workers", "1", "--no-eval"])),
            Duration::from_secs(30),
        );
        let e = stderr_of(&out);
        assert!(!out.status.success(), "{extra}: {e}");
        assert!(
            e.contains("tiny.toml") && e.contains(&format!("{field} = ")),
            "{e}"
        );
        assert!(!run.exists(), "{extra}: the run directory was created");
    }
    // The gateway: past the simulator's bound, and past its own (the TT-4 motors' 0.15 m/s).
    for (speed, bound) in [("1e30", "10.0 m/s"), ("1.0", "0.5 m/s")] {
        let cfg = tmp.path().join("robot.toml");
        std::fs::write(
            &cfg,
            format!("[sim.robot]\nmotor_speed_m_per_s = {speed}\n"),
        )
        .unwrap();
        let mut c = Command::new(common::EXE);
        c.args([
            "gateway",
            "--robot",
            "udp://127.0.0.1:9",
            "--controller",
            "hand",
        ])
        .args(["--cycles", "1", "--insecure-no-key", "--config"])
        .arg(&cfg);
        let out = wait_with_timeout(spawn_piped(c), Duration::from_secs(30));
        let e = stderr_of(&out);
        assert!(!out.status.success(), "motor speed {speed}: {e}");
        assert!(
            e.contains("robot.toml") && e.contains("motor_speed_m_per_s") && e.contains(bound),
            "{e}"
        );
    }
}
