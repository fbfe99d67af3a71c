//! `tt4-cluster join tcp/HOST:7447 --workers N`: this host takes part in the run listening there.
//!
//! After the handshake ([`super::handshake`]) the host writes the manifest it was given into its
//! own run directory (its own iceoryx2 prefix, its worker ids), starts its bridge (two threads:
//! Zenoh → iceoryx2 for commands, the policy and the controllers, published here as the learner
//! publishes them on its host; iceoryx2 → Zenoh for trajectories), shows its liveliness token,
//! and supervises N ordinary worker processes. It ends when the learner's shutdown has stopped
//! its workers, when the run's host goes away, or on Ctrl-C.

use super::handshake::{JoinReply, JoinRequest};
use super::{Keys, Link, wire};
use crate::run_lock::RunLock;
use crate::supervisor::restart::RestartPolicy;
use crate::supervisor::{self, Event, Role, Supervisor};
use anyhow::{Context, Result, bail};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;
use tracing::{info, warn};
use tt4_shared::ipc::{
    CommandKind, CommandPublisher, ControllerPublisher, EventWaiter, PolicyPublisher, RunDomain,
    TrajectorySubscriber,
};
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::run::{RunDir, RunManifest};
use tt4_shared::state::ACTION_DIM;
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

const TICK: Duration = Duration::from_millis(100);

/// What `join` was asked.
pub struct JoinOptions {
    pub endpoint: String,
    pub workers: usize,
    pub run_id: Option<u64>,
    pub config_hash: Option<String>,
    pub key: Option<PathBuf>,
    pub run_dir: Option<PathBuf>,
}

pub fn join(o: JoinOptions) -> Result<()> {
    let endpoint = o.endpoint.as_str();
    let scratch = std::env::temp_dir();
    let session = super::open_session(Link::Connect(endpoint), o.key.as_deref(), &scratch)?;
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map_or_else(|_| "unknown".into(), |h| h.trim().to_string());
    let request = JoinRequest::new(host, o.workers, o.run_id, o.config_hash.clone());
    let (host_id, manifest) = handshake(&session, endpoint, &request)?;
    let run_dir = RunDir::new(o.run_dir.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!("join-{:016x}-h{host_id}", manifest.run_id))
    }));
    std::fs::create_dir_all(run_dir.path())
        .with_context(|| format!("{}: cannot create", run_dir.path().display()))?;
    let lock = RunLock::acquire(&run_dir)?;
    run_dir
        .write_manifest(&manifest)
        .with_context(|| format!("{}: cannot write", run_dir.manifest().display()))?;
    let domain = super::bridge_domain(&manifest)?;
    crate::supervisor::release_shared_memory(&manifest);
    eprintln!(
        "tt4-cluster join: run {:016x} on {endpoint} · host {host_id} · workers {:?} → {}",
        manifest.run_id,
        manifest.local_workers().ids(),
        run_dir.path().display()
    );
    let result = take_part(
        &session, &manifest, &domain, &run_dir, host_id, &lock, endpoint,
    );
    crate::supervisor::release_shared_memory(&manifest);
    result
}

fn handshake(
    session: &zenoh::Session,
    endpoint: &str,
    request: &JoinRequest,
) -> Result<(u32, RunManifest)> {
    let replies = session
        .get(super::JOIN_KEY)
        .payload(serde_json::to_vec(request)?)
        .timeout(Duration::from_secs(10))
        .wait()
        .map_err(|e| anyhow::anyhow!("{endpoint}: asking to join: {e}"))?;
    let reply = replies.recv().map_err(|_| {
        anyhow::anyhow!("{endpoint}: no run answered (is `tt4-cluster up --listen` running there?)")
    })?;
    let sample = reply
        .result()
        .map_err(|e| anyhow::anyhow!("{endpoint}: the join failed: {e:?}"))?;
    let reply: JoinReply = serde_json::from_slice(&sample.payload().to_bytes())
        .with_context(|| format!("{endpoint}: an unreadable answer to the join"))?;
    match reply {
        JoinReply::Accepted {
            host_id, manifest, ..
        } => Ok((host_id, *manifest)),
        JoinReply::Refused { reason } => bail!("{endpoint} refused this host: {reason}"),
    }
}

fn take_part(
    session: &zenoh::Session,
    manifest: &RunManifest,
    domain: &RunDomain,
    run_dir: &RunDir,
    host_id: u32,
    lock: &RunLock,
    endpoint: &str,
) -> Result<()> {
    let keys = Keys::new(manifest.run_id);
    let mut sup = Supervisor::new(run_dir.clone(), lock.fd())?;
    let stop = Arc::new(AtomicBool::new(false));
    // Set once the learner's shutdown has been relayed: the run's host leaving after it is the
    // end of the run, not a loss.
    let finished = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let threads = [
        {
            let (session, keys, manifest, domain) = (
                session.clone(),
                keys.clone(),
                manifest.clone(),
                domain.clone(),
            );
            let (stop, ready, events) = (stop.clone(), ready_tx.clone(), sup.sender());
            let finished = finished.clone();
            std::thread::spawn(move || {
                let r = relay_in(
                    &domain, &session, &keys, &manifest, &stop, &finished, &ready,
                );
                if let Err(e) = &r {
                    let _ = events.send(Event::LinkLost(format!("bridge (in): {e:#}")));
                }
                r
            })
        },
        {
            let (session, keys, domain) = (session.clone(), keys.clone(), domain.clone());
            let (stop, ready, events) = (stop.clone(), ready_tx, sup.sender());
            std::thread::spawn(move || {
                let r = relay_out(&domain, &session, &keys, host_id, &stop, &ready);
                if let Err(e) = &r {
                    let _ = events.send(Event::LinkLost(format!("bridge (out): {e:#}")));
                }
                r
            })
        },
    ];
    for _ in 0..2 {
        ready_rx
            .recv_timeout(Duration::from_secs(30))
            .context("the bridge did not start")?;
    }
    // The run's host going away ends this host's part.
    let events = sup.sender();
    let _hub = session
        .liveliness()
        .declare_subscriber(keys.hub())
        .history(true)
        .callback(move |s| {
            if s.kind() == SampleKind::Delete {
                let _ = events.send(Event::LinkLost("the run's host left".into()));
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("watching the run's host: {e}"))?;
    let _token = session
        .liveliness()
        .declare_token(keys.host(host_id))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring this host's liveliness: {e}"))?;
    for w in manifest.local_workers().ids() {
        sup.spawn(Role::Worker(w), &supervisor::worker_args(run_dir.path(), w))?;
    }
    let mut restarts = RestartPolicy::for_workers(manifest.workers);
    let outcome = loop {
        match sup.next_event() {
            Event::Exited { role, status, .. } if status.success() => {
                sup.exited(role);
                if sup.alive() == 0 {
                    info!("the run is done: every worker left on the learner's shutdown");
                    break Ok(());
                }
            }
            Event::Exited { role, pid, status } => {
                sup.exited(role);
                let why = supervisor::describe(&status);
                restarts.on_crash(role, sup.restarts.len() + 1)?;
                eprintln!("{role} (pid {pid}) died: {why}; restarting it");
                sup.record_restart(role, pid, why)?;
                if let Role::Worker(w) = role {
                    sup.spawn(role, &supervisor::worker_args(run_dir.path(), w))?;
                }
            }
            Event::LinkLost(_) if finished.load(Ordering::SeqCst) => {
                if !sup.wait_all(Duration::from_secs(10)) {
                    sup.stop_all(Duration::from_secs(3));
                }
                if crate::interrupt::requested() {
                    break Err(anyhow::anyhow!("interrupted: this host left the run"));
                }
                info!("the run is done: the learner shut it down");
                break Ok(());
            }
            Event::LinkLost(why) => {
                sup.stop_all(Duration::from_secs(3));
                break Err(anyhow::anyhow!("{endpoint}: {why}; this host's part ended"));
            }
            Event::Signal => {
                sup.stop_all(Duration::from_secs(3));
                break Err(anyhow::anyhow!("interrupted: this host left the run"));
            }
            Event::LearnerLine(_) => {}
        }
    };
    stop.store(true, Ordering::SeqCst);
    for t in threads {
        if let Ok(Err(e)) = t.join() {
            warn!("bridge: {e:#}");
        }
    }
    outcome
}

/// Zenoh → iceoryx2: the learner's messages, published on this host as the learner publishes
/// them on its own.
fn relay_in(
    domain: &RunDomain,
    session: &zenoh::Session,
    keys: &Keys,
    manifest: &RunManifest,
    stop: &AtomicBool,
    finished: &AtomicBool,
    ready: &mpsc::Sender<()>,
) -> Result<()> {
    let config = &manifest.config;
    let space = config.observation_space();
    let n_params = MlpPolicy::new(space.clone(), &config.hidden, ACTION_DIM, 0).flat_len();
    let node = domain.create_node("bridge-in")?;
    let commands = CommandPublisher::new(&node, domain)?;
    let policies = PolicyPublisher::new(&node, domain, n_params)?;
    let controllers = ControllerPublisher::new(&node, domain, config.horizon)?;
    let (tx, rx) = mpsc::channel();
    let mut subscribers = Vec::new();
    for key in [keys.command(), keys.policy(), keys.controllers()] {
        let tx = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(key.clone())
                .callback(move |s| {
                    let _ = tx.send((
                        s.key_expr().as_str().to_string(),
                        s.payload().to_bytes().into_owned(),
                    ));
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?,
        );
    }
    ready.send(()).ok();
    while !stop.load(Ordering::SeqCst) {
        let Ok((key, bytes)) = rx.recv_timeout(TICK) else {
            commands.update_connections()?;
            policies.update_connections()?;
            controllers.update_connections()?;
            continue;
        };
        if key == keys.command() {
            let command = wire::read_command(&bytes)?;
            if command.kind() == Some(CommandKind::Shutdown) {
                finished.store(true, Ordering::SeqCst);
            }
            commands.send(&command)?;
        } else if key == keys.policy() {
            let (version, iteration, params) = wire::read_policy(&bytes)?;
            policies.publish(version, iteration, &params)?;
        } else {
            let (iteration, m, horizon, values) = wire::read_controller_header(&bytes)?;
            let mut loan = controllers.loan(iteration, m as usize, horizon as usize)?;
            wire::read_values_into(values, loan.payload_mut())?;
            loan.send()?;
        }
    }
    Ok(())
}

/// iceoryx2 → Zenoh: this host's trajectories, each released from shared memory once sent.
pub(super) fn relay_out(
    domain: &RunDomain,
    session: &zenoh::Session,
    keys: &Keys,
    host_id: u32,
    stop: &AtomicBool,
    ready: &mpsc::Sender<()>,
) -> Result<()> {
    let node = domain.create_node("bridge-out")?;
    let trajectories = TrajectorySubscriber::new(&node, domain)?;
    let waiter = EventWaiter::new(domain)?;
    let key = keys.trajectory(host_id);
    let publisher = session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("publishing on {key}: {e}"))?;
    ready.send(()).ok();
    while !stop.load(Ordering::SeqCst) {
        waiter.wait(&[&trajectories], TICK)?;
        while let Some(t) = trajectories.receive()? {
            let bytes = wire::trajectory(t.header(), t.payload());
            drop(t);
            publisher
                .put(bytes)
                .wait()
                .map_err(|e| anyhow::anyhow!("sending a trajectory: {e}"))?;
        }
    }
    Ok(())
}
