//! The bridge of the run's host (`up --listen`, started by the supervisor as
//! `tt4-cluster bridge`): admits joining hosts, tells the learner which of their workers take
//! part ([`Membership`]), sends commands, the policy and the local controllers out once per host,
//! and puts the joined hosts' trajectories into the learner's shared memory as if a local worker
//! had loaned them.
//!
//! Three threads, each with its own iceoryx2 node (ports are `!Send`): `out` (iceoryx2 →
//! Zenoh), `in` (Zenoh → iceoryx2) and the main one (admission and membership). A host is a
//! member from its liveliness token's appearance to its disappearance, which Zenoh reports when
//! the host's session closes (its process died: the TCP connection ends) or its lease expires
//! (the network went away).

use super::handshake::{self, JoinReply, JoinRequest};
use super::{Keys, Link, wire};
use anyhow::{Context, Result};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tracing::{info, warn};
use tt4_shared::assignment::Roster;
use tt4_shared::ipc::{
    CommandSubscriber, ControllerSubscriber, EventWaiter, Membership, MembershipPublisher,
    PolicySubscriber, RunDomain, TrajectoryPublisher,
};
use tt4_shared::run::{RunDir, RunManifest};
use tt4_shared::supervision::supervisor_gone;
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

/// How long an admitted host may take to show its liveliness token before its worker ids are
/// given to others.
const ADMISSION_TTL: Duration = Duration::from_secs(60);
/// The longest any loop sleeps before it looks at the stop flag.
const TICK: Duration = Duration::from_millis(100);

/// Runs the bridge of the run in `run_dir`, listening on `listen`, until SIGTERM.
pub fn run(run_dir: &RunDir, listen: &str, key: Option<&Path>) -> Result<()> {
    let manifest = run_dir.read_manifest().map_err(anyhow::Error::msg)?;
    let domain = super::bridge_domain(&manifest)?;
    let stop = super::stop_on_signal()?;
    let session = super::open_session(Link::Listen(listen), key, &run_dir.path().join("net"))?;
    let keys = Keys::new(manifest.run_id);
    let _hub = session
        .liveliness()
        .declare_token(keys.hub())
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the run's liveliness: {e}"))?;
    let resend = Arc::new(AtomicBool::new(false));
    let out = {
        let (domain, session, keys, conditions) = (
            domain.clone(),
            session.clone(),
            keys.clone(),
            manifest.config.conditions.len(),
        );
        let (resend, stop) = (resend.clone(), stop.clone());
        std::thread::spawn(move || {
            stop_all_on_error(
                &stop,
                relay_out(&domain, &session, &keys, conditions, &resend, &stop),
            )
        })
    };
    let inn = {
        let (domain, session, keys, manifest) = (
            domain.clone(),
            session.clone(),
            keys.clone(),
            manifest.clone(),
        );
        let stop = stop.clone();
        std::thread::spawn(move || {
            stop_all_on_error(&stop, relay_in(&domain, &session, &keys, &manifest, &stop))
        })
    };
    info!(%listen, config_hash = handshake::config_hash(&manifest.config), "bridge up");
    let admitted = admit(&manifest, &domain, &session, &keys, &resend, &stop);
    stop.store(true, Ordering::SeqCst);
    for (name, thread) in [("out", out), ("in", inn)] {
        thread
            .join()
            .map_err(|_| anyhow::anyhow!("bridge thread {name} panicked"))?
            .with_context(|| format!("bridge thread {name}"))?;
    }
    // A graceful close sends what is still queued (the learner's shutdown, above all).
    session
        .close()
        .wait()
        .map_err(|e| anyhow::anyhow!("closing the Zenoh link: {e}"))?;
    admitted
}

/// A relay that fails stops the whole bridge, which exits with its error: the supervisor
/// restarts it, and the joined hosts, seeing the run's host leave, stop rather than sample into
/// a relay that no longer delivers.
fn stop_all_on_error(stop: &AtomicBool, result: Result<()>) -> Result<()> {
    if result.is_err() {
        stop.store(true, Ordering::SeqCst);
    }
    result
}

/// iceoryx2 → Zenoh: what the learner publishes, once per joined host; everything last sent is
/// sent again when a host connects (Zenoh keeps no history).
fn relay_out(
    domain: &RunDomain,
    session: &zenoh::Session,
    keys: &Keys,
    conditions: usize,
    resend: &AtomicBool,
    stop: &AtomicBool,
) -> Result<()> {
    let node = domain.create_node("bridge-out")?;
    let commands = CommandSubscriber::new(&node, domain)?;
    let policies = PolicySubscriber::new(&node, domain)?;
    let controllers = ControllerSubscriber::new(&node, domain)?;
    let waiter = EventWaiter::new(domain)?;
    let mut last: HashMap<String, Vec<u8>> = HashMap::new();
    let put = |key: &str, bytes: &[u8]| {
        session
            .put(key, bytes.to_vec())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow::anyhow!("Zenoh put on {key}: {e}"))
    };
    loop {
        // One more pass after the stop: the learner's final shutdown command must still go out.
        let stopping = stop.load(Ordering::SeqCst) || supervisor_gone();
        waiter.wait(&[&commands, &policies, &controllers], TICK)?;
        let mut fresh: Vec<(String, Vec<u8>)> = Vec::new();
        while let Some(c) = commands.receive()? {
            fresh.push((keys.command(), wire::command(&c)));
        }
        if let Some(p) = policies.receive_latest()? {
            let h = p.header();
            fresh.push((
                keys.policy(),
                wire::policy(h.version, h.iteration, p.params()),
            ));
        }
        for m in 0..conditions {
            if let Some(c) = controllers.receive_latest(m)? {
                fresh.push((keys.controller(m), wire::controller(c.header(), c.flat())));
            }
        }
        for (key, bytes) in fresh {
            put(&key, &bytes)?;
            last.insert(key, bytes);
        }
        if resend.swap(false, Ordering::SeqCst) {
            // Policy and controllers first: the command names them.
            let mut keyed: Vec<_> = last.iter().collect();
            keyed.sort_by_key(|(k, _)| k.ends_with("/command"));
            for (key, bytes) in keyed {
                put(key, bytes)?;
            }
        }
        if stopping {
            return Ok(());
        }
    }
}

/// Zenoh → iceoryx2: joined hosts' trajectories, each copied once into a loan of the learner's
/// trajectory service.
pub(super) fn relay_in(
    domain: &RunDomain,
    session: &zenoh::Session,
    keys: &Keys,
    manifest: &RunManifest,
    stop: &AtomicBool,
) -> Result<()> {
    let config = &manifest.config;
    let dim_o = config.observation_space().dim();
    let node = domain.create_node("bridge-in")?;
    let publisher = TrajectoryPublisher::new(&node, domain, config.horizon, dim_o)?;
    let subscriber = session
        .declare_subscriber(keys.trajectories())
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to trajectories: {e}"))?;
    while !stop.load(Ordering::SeqCst) && !supervisor_gone() {
        let Some(sample) = subscriber
            .recv_timeout(TICK)
            .map_err(|e| anyhow::anyhow!("{e}"))?
        else {
            continue;
        };
        let bytes = sample.payload().to_bytes();
        let (header, values) = match wire::read_trajectory_header(&bytes) {
            Ok(v) => v,
            Err(e) => {
                warn!(key = %sample.key_expr(), "trajectory dropped: {e:#}");
                continue;
            }
        };
        if header.run_id != manifest.run_id
            || header.horizon as usize != config.horizon
            || header.dim_o as usize != dim_o
        {
            warn!(key = %sample.key_expr(), run_id = %format!("{:016x}", header.run_id), "trajectory of another run or shape dropped");
            continue;
        }
        let mut loan = publisher.loan(header)?;
        if let Err(e) = wire::read_values_into(values, loan.payload_mut()) {
            warn!(key = %sample.key_expr(), "trajectory dropped: {e:#}");
            continue;
        }
        loan.send()?;
    }
    Ok(())
}

/// An admitted host.
struct Host {
    name: String,
    workers: Roster,
    connected: bool,
    admitted: Instant,
}

/// Admission and membership, until the stop flag.
fn admit(
    run: &RunManifest,
    domain: &RunDomain,
    session: &zenoh::Session,
    keys: &Keys,
    resend: &AtomicBool,
    stop: &AtomicBool,
) -> Result<()> {
    let zerr = |what: &'static str| move |e: zenoh::Error| anyhow::anyhow!("{what}: {e}");
    let node = domain.create_node("bridge")?;
    let members = MembershipPublisher::new(&node, domain)?;
    let queries = session
        .declare_queryable(super::JOIN_KEY)
        .wait()
        .map_err(zerr("declaring the join queryable"))?;
    let liveliness = session
        .liveliness()
        .declare_subscriber(keys.hosts())
        .wait()
        .map_err(zerr("subscribing to hosts' liveliness"))?;
    let hash = handshake::config_hash(&run.config);
    let mut hosts: BTreeMap<u32, Host> = BTreeMap::new();
    let mut next_id = 1u32;
    let mut next_worker_id = 0usize;
    let mut membership = Membership::default();
    members.send(&membership)?;
    while !stop.load(Ordering::SeqCst) && !supervisor_gone() {
        if let Some(query) = queries.recv_timeout(TICK).map_err(zerr("join queries"))? {
            let request: Result<JoinRequest, String> = query
                .payload()
                .ok_or_else(|| "an empty join request".to_string())
                .and_then(|p| serde_json::from_slice(&p.to_bytes()).map_err(|e| e.to_string()));
            let taken = hosts
                .values()
                .fold(run.local_workers(), |t, h| t.union(h.workers));
            let reply = match request.and_then(|r| {
                handshake::check(&r, run)?;
                let first = handshake::free_ids(taken, r.workers, next_worker_id)
                    .ok_or_else(|| format!("no {} free worker ids left (of 64)", r.workers))?;
                next_worker_id = first + r.workers;
                Ok((r, first))
            }) {
                Ok((r, first)) => {
                    let host_id = next_id;
                    next_id += 1;
                    let workers = Roster::range(first, r.workers);
                    info!(host = %r.host, host_id, workers = ?workers.ids(), "host admitted");
                    hosts.insert(
                        host_id,
                        Host {
                            name: r.host,
                            workers,
                            connected: false,
                            admitted: Instant::now(),
                        },
                    );
                    JoinReply::Accepted {
                        host_id,
                        manifest: Box::new(RunManifest {
                            ipc_prefix: format!("{}h{host_id}_", run.ipc_prefix),
                            workers: r.workers,
                            first_worker_id: first,
                            ..run.clone()
                        }),
                        config_hash: hash.clone(),
                    }
                }
                Err(reason) => {
                    warn!(%reason, "join refused");
                    JoinReply::Refused { reason }
                }
            };
            let bytes = serde_json::to_vec(&reply)?;
            query
                .reply(super::JOIN_KEY, bytes)
                .wait()
                .map_err(zerr("replying to a join"))?;
        }
        let mut changed = false;
        while let Some(token) = liveliness.try_recv().map_err(zerr("hosts' liveliness"))? {
            let key = token.key_expr().as_str();
            let Some(id) = key.rsplit('/').next().and_then(|s| s.parse::<u32>().ok()) else {
                continue;
            };
            let Some(host) = hosts.get_mut(&id) else {
                warn!(%key, "liveliness of a host that was not admitted: ignored");
                continue;
            };
            match token.kind() {
                SampleKind::Put if !host.connected => {
                    host.connected = true;
                    membership.remote |= host.workers.0;
                    membership.hosts_joined += 1;
                    changed = true;
                    info!(host = %host.name, host_id = id, workers = ?host.workers.ids(), "host joined");
                }
                SampleKind::Delete => {
                    let host = hosts.remove(&id).expect("present");
                    membership.remote &= !host.workers.0;
                    membership.hosts_lost += 1;
                    changed = true;
                    warn!(host = %host.name, host_id = id, workers = ?host.workers.ids(), "host lost");
                }
                SampleKind::Put => {}
            }
        }
        hosts.retain(|id, h| {
            let keep = h.connected || h.admitted.elapsed() < ADMISSION_TTL;
            if !keep {
                warn!(host = %h.name, host_id = id, "admitted host never connected: its worker ids are free again");
            }
            keep
        });
        if changed {
            membership.seq += 1;
            members.send(&membership)?;
            resend.store(true, Ordering::SeqCst);
        }
        members.update_connections()?;
    }
    Ok(())
}
