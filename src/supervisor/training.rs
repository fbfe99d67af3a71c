//! Supervising one training run on its host: the learner, the workers, and optionally the
//! gateway and the host bridge, from the first spawn to the learner's exit.
//!
//! The learner's exit ends the run. A clean exit stops the gateway and the bridge and lets the
//! workers leave on the learner's shutdown command; any other exit stops everything and is
//! reported with the learner's last words and what to do next, told apart by the exit code: a
//! checkpoint that would not load ([`tt4_learner::process::EXIT_CHECKPOINT_UNLOADABLE`]) cannot
//! be resumed from, anything else can. Other children are restarted by the [`RestartPolicy`].

use super::progress::Progress;
use super::restart::{Decision, RestartPolicy};
use super::{Event, Role, Supervisor, describe, learner_args, worker_args};
use anyhow::{Result, bail};
use std::os::fd::RawFd;
use std::process::ExitStatus;
use std::time::Duration;
use tracing::warn;
use tt4_shared::run::{RunDir, RunManifest};

/// The processes of one training run on this host.
pub struct TrainingRun<'a> {
    pub run_dir: &'a RunDir,
    pub manifest: &'a RunManifest,
    pub resume: bool,
    /// Added to the learner's arguments.
    pub learner_extra: Vec<String>,
    /// The gateway's arguments, when it follows the run.
    pub gateway: Option<Vec<String>>,
    /// The host bridge's arguments, when other hosts may join.
    pub bridge: Option<Vec<String>>,
}

impl TrainingRun<'_> {
    /// Starts every process and supervises them until the learner exits; `lock_fd` is the run
    /// lock's descriptor, handed to every child. Every child is stopped on any return.
    pub fn supervise(&self, lock_fd: RawFd) -> Result<()> {
        let run_dir = self.run_dir;
        let mut sup = Supervisor::new(run_dir.clone(), lock_fd)?;
        crate::interrupt::set_phase("");
        let mut learner = learner_args(run_dir.path(), self.resume);
        learner.extend(self.learner_extra.iter().cloned());
        sup.spawn(Role::Learner, &learner)?;
        for w in 0..self.manifest.workers {
            sup.spawn(Role::Worker(w), &worker_args(run_dir.path(), w))?;
        }
        if let Some(g) = &self.gateway {
            sup.spawn(Role::Gateway, g)?;
        }
        if let Some(b) = &self.bridge {
            sup.spawn(Role::Bridge, b)?;
        }
        let config = &self.manifest.config;
        let progress = Progress::new(
            config.iterations,
            config.horizon as f64 * config.sim.sim.control_period_s,
        );
        let mut restarts = RestartPolicy::for_workers(self.manifest.workers);
        loop {
            match sup.next_event() {
                Event::LearnerLine(line) => progress.learner_line(&line),
                Event::Exited {
                    role: Role::Learner,
                    status,
                    ..
                } => {
                    sup.exited(Role::Learner);
                    progress.finish();
                    if !status.success() {
                        sup.stop_all(Duration::from_secs(3));
                        return Err(self.learner_failed(&status));
                    }
                    // The gateway follows the run until it ends; the workers leave on the
                    // learner's shutdown command.
                    sup.terminate(Role::Gateway);
                    sup.terminate(Role::Bridge);
                    if !sup.wait_all(Duration::from_secs(10)) {
                        if !crate::interrupt::requested() {
                            warn!("workers did not leave after shutdown; stopping them");
                        }
                        sup.stop_all(Duration::from_secs(3));
                    }
                    return Ok(());
                }
                Event::Exited { role, status, .. } if status.success() => {
                    // The learner's shutdown reached this child before the learner's own exit
                    // reached us. Not a crash.
                    sup.exited(role);
                }
                Event::Exited { role, pid, status } => {
                    sup.exited(role);
                    let why = describe(&status);
                    match restarts.on_crash(role, sup.restarts.len() + 1)? {
                        Decision::Abandon => progress.say(&format!(
                            "{role} (pid {pid}) died again: {why}; training goes on without it \
                             (see logs/gateway.log)"
                        )),
                        Decision::Restart { after } => {
                            std::thread::sleep(after);
                            progress.say(&format!("{role} (pid {pid}) died: {why}; restarting it"));
                            sup.record_restart(role, pid, why)?;
                            let args = match role {
                                Role::Worker(w) => worker_args(run_dir.path(), w),
                                Role::Gateway => self.gateway.clone().unwrap_or_default(),
                                Role::Bridge => self.bridge.clone().unwrap_or_default(),
                                Role::Learner => unreachable!("the learner's exit ends the run"),
                            };
                            sup.spawn(role, &args)?;
                        }
                    }
                }
                Event::LinkLost(_) => {}
                Event::Signal => {
                    progress.finish();
                    eprintln!("interrupted: stopping the cluster…");
                    sup.stop_all(Duration::from_secs(3));
                    bail!(
                        "interrupted; continue with: tt4-cluster up --resume {}",
                        run_dir.path().display()
                    );
                }
            }
        }
    }

    /// Why the learner died, from its exit code and its last words in its log (a kill -9
    /// leaves none), and what to do next.
    fn learner_failed(&self, status: &ExitStatus) -> anyhow::Error {
        let log = self.run_dir.logs().join("learner.log");
        let why = std::fs::read_to_string(&log)
            .ok()
            .and_then(|t| {
                t.lines()
                    .rev()
                    .find(|l| l.starts_with("error:"))
                    .map(String::from)
            })
            .map_or(String::new(), |l| format!(": {}", &l["error: ".len()..]));
        let unloadable = i32::from(tt4_learner::process::EXIT_CHECKPOINT_UNLOADABLE);
        let next = if status.code() == Some(unloadable) {
            // Resuming again would fail the same way.
            "the checkpoint cannot be resumed from: restore it, or start a new run in another \
             --run-dir"
                .to_string()
        } else {
            format!(
                "continue with: tt4-cluster up --resume {}",
                self.run_dir.path().display()
            )
        };
        anyhow::anyhow!(
            "the learner died ({}){why}; see {}; {next}",
            describe(status),
            log.display()
        )
    }
}
