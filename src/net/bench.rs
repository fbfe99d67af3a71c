//! `tt4-cluster bench net`: the handoff of one iteration's trajectories (M · N rollouts of T
//! steps) from the workers' host to the learner's — worker loans on host B, B's bridge, Zenoh
//! over TCP on loopback, the run host's bridge, a loan in the learner's shared memory — against
//! the same handoff inside one host over iceoryx2, in the same run. The bridges are the real
//! ones (`hub::relay_in`, `join::relay_out`); two iceoryx2 prefixes stand for the two hosts.
//!
//! One handoff is timed from the first loan of the batch to the learner having read every value
//! of the last trajectory.

use super::{Keys, Link, hub, join, wire};
use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use tt4_shared::config::TrainConfig;
use tt4_shared::ipc::{
    EventWaiter, IpcConfig, RunDomain, TrajectoryHeader, TrajectoryPublisher, TrajectorySubscriber,
};
use tt4_shared::run::RunManifest;

/// Longest wait for one batch.
const STALL: Duration = Duration::from_secs(30);

#[derive(Debug, Clone, Serialize)]
pub struct NetBenchReport {
    pub trajectories: usize,
    pub horizon: usize,
    pub dim_o: usize,
    pub repetitions: usize,
    /// Bytes one trajectory takes on the wire (Zenoh's framing not counted).
    pub wire_bytes_per_trajectory: usize,
    /// The batch's bytes on the wire.
    pub wire_bytes_per_iteration: usize,
    /// Median handoff time of the batch inside one host, iceoryx2 (ms).
    pub iceoryx2_ms: f64,
    /// Median handoff time of the batch across the Zenoh bridges on loopback (ms).
    pub zenoh_ms: f64,
    /// Throughput of the Zenoh path (MB/s of wire bytes).
    pub zenoh_mb_per_s: f64,
    /// Iteration times projected from a run's metrics (`--run`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub projection: Option<Projection>,
}

/// An iteration's time on 1, 2, 4, 8 hosts, from one run's measured rollout and learner times.
#[derive(Debug, Clone, Serialize)]
pub struct Projection {
    /// Core-seconds of one rollout (the run's sampling time × the cores it used / rollouts).
    pub rollout_core_s: f64,
    /// Rollouts per iteration.
    pub rollouts: f64,
    /// The learner's serial part of an iteration (s).
    pub learner_s: f64,
    pub cores_per_host: usize,
    pub rows: Vec<ProjectedHosts>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ProjectedHosts {
    pub hosts: usize,
    pub sampling_s: f64,
    pub iteration_s: f64,
    /// Against one host.
    pub speedup: f64,
}

/// Projects the iteration time of the run in `run` onto hosts of `cores_per_host` cores: the
/// rollouts spread over every core, the learner's part stays serial, and on more than one host
/// the whole iteration's trajectories are charged the measured Zenoh handoff `handoff_s` (an
/// upper bound: most of it overlaps with sampling).
pub fn project(run: &std::path::Path, handoff_s: f64, cores_per_host: usize) -> Result<Projection> {
    let dir = tt4_shared::run::RunDir::new(run);
    let manifest = dir.read_manifest().map_err(anyhow::Error::msg)?;
    let lines = tt4_learner::metrics::read(&dir.metrics())?;
    if lines.is_empty() {
        bail!("{}: no iterations to project from", dir.metrics().display());
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let used = manifest.workers.min(cores) as f64;
    let n = lines.len() as f64;
    let mut last_steps = 0;
    let mut rollouts = 0.0;
    for l in &lines {
        rollouts += (l.env_steps - last_steps) as f64 / manifest.config.horizon as f64;
        last_steps = l.env_steps;
    }
    let rollouts = rollouts / n;
    let sampling = lines.iter().map(|l| l.sampling_s).sum::<f64>() / n;
    let learner_s = lines.iter().map(|l| l.learner_s).sum::<f64>() / n;
    let rollout_core_s = sampling * used / rollouts;
    let time = |hosts: usize| {
        let sampling_s = rollouts * rollout_core_s / (hosts * cores_per_host) as f64
            + if hosts > 1 { handoff_s } else { 0.0 };
        (sampling_s, sampling_s + learner_s)
    };
    let one = time(1).1;
    let rows = [1, 2, 4, 8]
        .into_iter()
        .map(|hosts| {
            let (sampling_s, iteration_s) = time(hosts);
            ProjectedHosts {
                hosts,
                sampling_s,
                iteration_s,
                speedup: one / iteration_s,
            }
        })
        .collect();
    Ok(Projection {
        rollout_core_s,
        rollouts,
        learner_s,
        cores_per_host,
        rows,
    })
}

/// Measures `repetitions` handoffs of `trajectories` trajectories of `horizon` steps each way,
/// with Zenoh on tcp/127.0.0.1:`port`.
pub fn run(
    trajectories: usize,
    horizon: usize,
    repetitions: usize,
    port: u16,
) -> Result<NetBenchReport> {
    let config = TrainConfig {
        horizon,
        obs_space: tt4_shared::obs::ObservationSpace::acc6(),
        ..TrainConfig::default()
    };
    let dim_o = config.observation_space().dim();
    let ipc = IpcConfig {
        max_workers: 2,
        conditions: config.conditions.len(),
        trajectories_held: 4,
        handle_termination: false,
        ..IpcConfig::default()
    };
    let host_a = RunDomain::isolated("netbenchA").with_ipc_config(ipc)?;
    let host_b = RunDomain::isolated("netbenchB").with_ipc_config(ipc)?;
    let manifest = RunManifest {
        run_id: host_a.run_id(),
        ipc_prefix: host_a.prefix().to_string(),
        workers: 1,
        first_worker_id: 0,
        config,
    };
    let scratch = std::env::temp_dir();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session_a = super::open_session(Link::Listen(&endpoint), None, &scratch)?;
    let session_b = super::open_session(Link::Connect(&endpoint), None, &scratch)?;
    let keys = Keys::new(manifest.run_id);
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let hub_in = {
        let (d, s, k, m, stop) = (
            host_a.clone(),
            session_a.clone(),
            keys.clone(),
            manifest.clone(),
            stop.clone(),
        );
        std::thread::spawn(move || hub::relay_in(&d, &s, &k, &m, &stop))
    };
    let join_out = {
        let (d, s, k, stop) = (
            host_b.clone(),
            session_b.clone(),
            keys.clone(),
            stop.clone(),
        );
        std::thread::spawn(move || join::relay_out(&d, &s, &k, 1, &stop, &ready_tx))
    };
    ready_rx
        .recv_timeout(STALL)
        .context("the bench bridge did not start")?;
    let result = (|| {
        let learner_node = host_a.create_node("bench-learner")?;
        let learner = TrajectorySubscriber::new(&learner_node, &host_a)?;
        let waiter = EventWaiter::new(&host_a)?;
        let local = Producer::start(host_a.clone(), horizon, dim_o);
        let remote = Producer::start(host_b.clone(), horizon, dim_o);
        // Until Zenoh has routed the subscription, a batch could vanish: probe with one.
        let probe_until = Instant::now() + STALL;
        while handoff(&remote, &learner, &waiter, 1, Duration::from_secs(2)).is_err() {
            if Instant::now() > probe_until {
                bail!("no trajectory crossed the Zenoh bridges within {STALL:?}");
            }
        }
        let mut times = (Vec::new(), Vec::new());
        for _ in 0..repetitions.max(1) + 1 {
            times
                .0
                .push(handoff(&local, &learner, &waiter, trajectories, STALL)?);
            times
                .1
                .push(handoff(&remote, &learner, &waiter, trajectories, STALL)?);
        }
        // The first round warms page tables and connections.
        times.0.remove(0);
        times.1.remove(0);
        Ok((median(times.0), median(times.1)))
    })();
    stop.store(true, Ordering::SeqCst);
    hub_in
        .join()
        .map_err(|_| anyhow::anyhow!("bridge thread panicked"))??;
    join_out
        .join()
        .map_err(|_| anyhow::anyhow!("bridge thread panicked"))??;
    let (iceoryx2_s, zenoh_s) = result?;
    let header = TrajectoryHeader {
        horizon: horizon as u32,
        dim_o: dim_o as u32,
        ..Default::default()
    };
    let len = horizon * (tt4_shared::state::STATE_DIM + tt4_shared::state::ACTION_DIM + dim_o + 1);
    let per = wire::trajectory(&header, &vec![0.0; len]).len();
    Ok(NetBenchReport {
        trajectories,
        horizon,
        dim_o,
        repetitions: repetitions.max(1),
        wire_bytes_per_trajectory: per,
        wire_bytes_per_iteration: per * trajectories,
        iceoryx2_ms: iceoryx2_s * 1e3,
        zenoh_ms: zenoh_s * 1e3,
        zenoh_mb_per_s: (per * trajectories) as f64 / zenoh_s / 1e6,
        projection: None,
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// A thread that plays the workers of one host: on request it loans, fills and sends a batch.
struct Producer {
    go: mpsc::Sender<(usize, mpsc::Sender<Instant>)>,
}

impl Producer {
    fn start(domain: RunDomain, horizon: usize, dim_o: usize) -> Self {
        let (go, requests) = mpsc::channel::<(usize, mpsc::Sender<Instant>)>();
        std::thread::spawn(move || -> Result<()> {
            let node = domain.create_node("bench-worker")?;
            let publisher = TrajectoryPublisher::new(&node, &domain, horizon, dim_o)?;
            for (n, started) in requests {
                let _ = started.send(Instant::now());
                for s in 0..n {
                    let mut loan = publisher.loan(TrajectoryHeader {
                        sample: s as u32,
                        horizon: horizon as u32,
                        ..Default::default()
                    })?;
                    for (i, v) in loan.payload_mut().iter_mut().enumerate() {
                        *v = (s + i) as f64;
                    }
                    loan.send()?;
                }
            }
            Ok(())
        });
        Self { go }
    }
}

/// Asks `producer` for `n` trajectories; returns the seconds until the learner has read them.
fn handoff(
    producer: &Producer,
    learner: &TrajectorySubscriber,
    waiter: &EventWaiter,
    n: usize,
    stall: Duration,
) -> Result<f64> {
    let (tx, started) = mpsc::channel();
    producer
        .go
        .send((n, tx))
        .map_err(|_| anyhow::anyhow!("the bench producer stopped"))?;
    let t0 = started.recv_timeout(stall)?;
    let mut got = 0;
    let mut checksum = 0.0;
    while got < n {
        if t0.elapsed() > stall {
            bail!("{got} of {n} trajectories arrived within {stall:?}");
        }
        waiter.wait(&[learner], Duration::from_millis(50))?;
        while let Some(t) = learner.receive()? {
            checksum += t.payload().iter().sum::<f64>();
            got += 1;
        }
    }
    std::hint::black_box(checksum);
    Ok(t0.elapsed().as_secs_f64())
}
