//! The supervisor: spawns the learner and the workers (and optionally the gateway) as real OS
//! processes, restarts a worker that dies and says which one and why, and stops everything cleanly
//! on Ctrl-C/SIGTERM (children get SIGTERM, then SIGKILL after a grace period; the run's shared
//! memory is released; a second Ctrl-C exits at once, [`crate::interrupt`]).
//!
//! No child outlives the supervisor: dropping the [`Supervisor`] (any return from `up`, an error
//! included) stops every child, and if the supervisor itself is killed each child gets SIGTERM
//! from the kernel (Linux parent-death signal) or notices on its own
//! ([`tt4_shared::supervision::supervisor_gone`]), stops and releases its shared memory.
//!
//! Each child has one thread blocked in `wait()` and the learner one more blocked reading its
//! stdout, all reporting on one channel, so the supervisor never polls.
//!
//! Modules: this one (the child processes and their events), [`restart`] (which child is started
//! again, when, and when to give up), [`training`] (one training run on its host, to the
//! learner's exit), [`progress`] (the progress bar and the per-iteration lines).

pub mod progress;
pub mod restart;
pub mod training;

use anyhow::{Context, Result};
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::os::fd::RawFd;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::time::{Duration, Instant};
use tracing::{info, warn};
use tt4_shared::run::{Restart, RunDir, RunManifest};

/// Which process a child is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Role {
    Learner,
    Worker(usize),
    Gateway,
    /// The host bridge of a multi-host run (`up --listen`).
    Bridge,
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Role::Learner => write!(f, "learner"),
            Role::Worker(w) => write!(f, "worker {w}"),
            Role::Gateway => write!(f, "gateway"),
            Role::Bridge => write!(f, "bridge"),
        }
    }
}

/// What the supervisor hears about.
pub enum Event {
    /// A child exited.
    Exited {
        role: Role,
        pid: u32,
        status: ExitStatus,
    },
    /// The learner printed a line (one JSON object per iteration).
    LearnerLine(String),
    /// Ctrl-C or SIGTERM.
    Signal,
    /// The host-to-host link ended (a joined host lost the run's host), saying why.
    LinkLost(String),
}

/// Describes an exit status the way a person wants to read it.
pub fn describe(status: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!(
            "killed by signal {s}{}",
            if s == 9 { " (SIGKILL)" } else { "" }
        ),
        _ => "unknown exit".into(),
    }
}

pub struct Supervisor {
    exe: PathBuf,
    run_dir: RunDir,
    tx: Sender<Event>,
    rx: Receiver<Event>,
    pids: Vec<(Role, u32)>,
    started: Instant,
    pub restarts: Vec<Restart>,
    /// The run lock's descriptor, handed down to every child (see `crate::run_lock`).
    lock_fd: RawFd,
}

impl Supervisor {
    /// A supervisor of the run in `run_dir`, whose lock (held by the caller for at least the
    /// supervisor's lifetime) is the descriptor `lock_fd`.
    pub fn new(run_dir: RunDir, lock_fd: RawFd) -> Result<Self> {
        let exe = std::env::current_exe().context("locating the tt4-cluster executable")?;
        let (tx, rx) = channel();
        // The first Ctrl-C is an event; a second one exits at once (`crate::interrupt`).
        crate::interrupt::to_supervisor(tx.clone())?;
        std::fs::create_dir_all(run_dir.logs())?;
        Ok(Self {
            exe,
            run_dir,
            tx,
            rx,
            pids: Vec::new(),
            started: Instant::now(),
            restarts: Vec::new(),
            lock_fd,
        })
    }

    fn log_file(&self, role: Role) -> Result<File> {
        let name = match role {
            Role::Learner => "learner.log".to_string(),
            Role::Worker(w) => format!("worker-{w}.log"),
            Role::Gateway => "gateway.log".to_string(),
            Role::Bridge => "bridge.log".to_string(),
        };
        let path = self.run_dir.logs().join(name);
        File::options()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("{}: cannot open log", path.display()))
    }

    /// Spawns `role` with `args`, its stderr (and stdout, except the learner's) into its log.
    pub fn spawn(&mut self, role: Role, args: &[String]) -> Result<u32> {
        let log = self.log_file(role)?;
        let mut cmd = Command::new(&self.exe);
        cmd.args(args).stdin(Stdio::null()).stderr(log.try_clone()?);
        let supervisor = std::process::id();
        cmd.env(
            tt4_shared::supervision::SUPERVISOR_PID_ENV,
            supervisor.to_string(),
        );
        let lock_fd = self.lock_fd;
        // SAFETY: the hook runs in the forked child before exec and only makes async-signal-safe
        // system calls (prctl, getppid, fcntl); it allocates nothing, errors included.
        unsafe {
            cmd.pre_exec(move || {
                set_parent_death_signal(supervisor)?;
                crate::run_lock::RunLock::inherit_in_child(lock_fd)
            });
        }
        if role == Role::Learner {
            cmd.stdout(Stdio::piped());
        } else {
            cmd.stdout(log);
        }
        let mut child: Child = cmd
            .spawn()
            .with_context(|| format!("spawning the {role}"))?;
        let pid = child.id();
        if let Some(out) = child.stdout.take() {
            let tx = self.tx.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(out).lines().map_while(Result::ok) {
                    let _ = tx.send(Event::LearnerLine(line));
                }
            });
        }
        let tx = self.tx.clone();
        std::thread::spawn(move || {
            if let Ok(status) = child.wait() {
                let _ = tx.send(Event::Exited { role, pid, status });
            }
        });
        self.pids.retain(|(r, _)| *r != role);
        self.pids.push((role, pid));
        info!(%role, pid, "started");
        Ok(pid)
    }

    /// A sender of events, for threads that watch something the supervisor must hear of.
    pub fn sender(&self) -> Sender<Event> {
        self.tx.clone()
    }

    /// Children alive.
    pub fn alive(&self) -> usize {
        self.pids.len()
    }

    /// Blocks until the next event.
    pub fn next_event(&self) -> Event {
        self.rx.recv().expect("the supervisor holds a sender")
    }

    /// Forgets a child that exited.
    pub fn exited(&mut self, role: Role) {
        self.pids.retain(|(r, _)| *r != role);
    }

    /// Asks one child to stop (SIGTERM); its exit arrives as an event.
    pub fn terminate(&self, role: Role) {
        for &(r, pid) in &self.pids {
            if r == role {
                // SAFETY: kill(2) on a pid we spawned; at worst the process is already gone.
                unsafe { libc::kill(pid as i32, libc::SIGTERM) };
            }
        }
    }

    /// Records a restart in `restarts.json` (read by the learner for its metrics).
    pub fn record_restart(&mut self, role: Role, pid: u32, why: String) -> Result<()> {
        warn!(%role, pid, %why, "died; restarting");
        self.restarts.push(Restart {
            role: role.to_string(),
            pid,
            why,
            after_s: self.started.elapsed().as_secs_f64(),
        });
        self.run_dir.write_restarts(&self.restarts)?;
        Ok(())
    }

    /// Sends SIGTERM to every live child, waits up to `grace` for them to exit, then SIGKILLs the
    /// rest. Exit events that arrive meanwhile are consumed; a Signal event is ignored.
    pub fn stop_all(&mut self, grace: Duration) {
        for &(_, pid) in &self.pids {
            // SAFETY: kill(2) on a pid we spawned; at worst the process is already gone.
            unsafe { libc::kill(pid as i32, libc::SIGTERM) };
        }
        let deadline = Instant::now() + grace;
        while !self.pids.is_empty() {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(left) {
                Ok(Event::Exited { role, .. }) => self.exited(role),
                Ok(_) => {}
                Err(_) => break,
            }
        }
        for &(role, pid) in &self.pids {
            warn!(%role, pid, "did not stop in time: SIGKILL");
            // SAFETY: as above.
            unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        while !self.pids.is_empty() && Instant::now() < deadline {
            if let Ok(Event::Exited { role, .. }) = self.rx.recv_timeout(Duration::from_millis(200))
            {
                self.exited(role);
            }
        }
    }

    /// Waits up to `timeout` for all children to exit on their own; false if some are left,
    /// or a Ctrl-C cut the wait short.
    pub fn wait_all(&mut self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while !self.pids.is_empty() {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(left) {
                Ok(Event::Exited { role, .. }) => self.exited(role),
                Ok(Event::Signal) => return false,
                Ok(_) => {}
                Err(_) => return false,
            }
        }
        true
    }
}

impl Drop for Supervisor {
    /// Every way out of `up` (an error returned with `?` included) stops the children it started.
    fn drop(&mut self) {
        if !self.pids.is_empty() {
            self.stop_all(Duration::from_secs(3));
        }
        crate::interrupt::from_supervisor();
    }
}

/// In the forked child: asks the kernel for SIGTERM when the supervisor dies, then closes the
/// race where it died before that request (the child was already re-parented).
///
/// SIGTERM rather than SIGKILL: the children catch it (iceoryx2's handler, installed right after
/// they create their node) and exit cleanly, removing their shared memory, where SIGKILL would
/// leave it behind with nobody left to clean. The signal fires when the spawning *thread* exits:
/// the supervisor spawns from its main thread only.
#[cfg(target_os = "linux")]
fn set_parent_death_signal(supervisor: u32) -> std::io::Result<()> {
    // SAFETY: prctl(2) and getppid(2) are async-signal-safe and touch no memory of ours.
    unsafe {
        if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) == -1 {
            return Err(std::io::Error::last_os_error());
        }
        if libc::getppid() as u32 != supervisor {
            return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
        }
    }
    Ok(())
}

/// Elsewhere the children's own [`tt4_shared::supervision::supervisor_gone`] polling is the only
/// defence.
#[cfg(not(target_os = "linux"))]
fn set_parent_death_signal(_supervisor: u32) -> std::io::Result<()> {
    Ok(())
}

/// The arguments that start each role.
pub fn worker_args(run_dir: &Path, w: usize) -> Vec<String> {
    vec![
        "worker".into(),
        "--run-dir".into(),
        run_dir.display().to_string(),
        "--worker-id".into(),
        w.to_string(),
    ]
}

pub fn learner_args(run_dir: &Path, resume: bool) -> Vec<String> {
    let mut v = vec![
        "learner".into(),
        "--run-dir".into(),
        run_dir.display().to_string(),
    ];
    if resume {
        v.push("--resume".into());
    }
    v
}

/// Removes what the run left in shared memory: the resources of nodes that died without
/// cleaning up, what iceoryx2 cannot clean, and its per-prefix node counter, once no node of the
/// run is alive.
pub fn release_shared_memory(manifest: &RunManifest) {
    let Ok(domain) = manifest.domain() else {
        return;
    };
    let stale = domain.clean_stale_nodes();
    // SAFETY: nothing creates nodes of this run concurrently: the caller holds the run lock, so
    // no other supervisor uses the prefix, and its own children have all been stopped (while a
    // child survives, it is listed alive and nothing is removed).
    let leftover = unsafe { domain.remove_leftover_files() };
    // SAFETY: as above.
    unsafe { domain.remove_node_counter() };
    if stale + leftover > 0 {
        info!(
            stale,
            leftover, "removed the iceoryx2 resources of dead nodes"
        );
    }
}
