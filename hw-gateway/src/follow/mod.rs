//! `--follow RUN_DIR`: the gateway attached to a running cluster over iceoryx2. It switches to
//! each new global policy version between cycles and publishes what the robot did back to the
//! cluster as trajectories, for logging.
//!
//! The iceoryx2 ports live in a thread of their own, so a full learner queue (the trajectory
//! channel back-pressures) never delays a command: the control loop hands each cycle over a
//! bounded channel (dropping and counting rows if it is full) and takes new policies from a
//! latest-wins slot. That thread's node does not handle signals; the control loop owns Ctrl-C.
//!
//! # Hardware trajectories
//! Published on a channel of their own ([`tt4_shared::ipc::TrajectoryStream::Hardware`], by the IPC
//! thread of `ipc`), with `worker_id` = [`GATEWAY_WORKER_ID`] and `condition` =
//! [`HARDWARE_CONDITION`]. The robot does not measure the 96-d state, so they never reach the
//! C-step or S-step: the learner does not subscribe to them. Rows are fresh-frame cycles of one
//! policy version; a trajectory ends when it reaches the horizon (valid), when the policy changes
//! (valid), when the link is lost or the gateway stops ([`tt4_shared::trajectory::Invalid::Aborted`]).
//! - O: the observation the policy saw; U: the command sent (after the clamp); cost: NaN.
//! - X: node positions and velocities are not observed (NaN), except that the first columns carry
//!   the cycle's timing ([`x_col`]); `x[72..96]` are the encoder rest lengths (m), as in the state.

mod ipc;

use crate::auth::KeySource;
use crate::calibrate::CalibratedPilot;
use crate::gateway::{
    self, CycleHook, CycleKind, CycleRecord, Gateway, GatewayConfig, GatewayReport,
};
use crate::pilot::{Pilot, PolicyPilot};
use crate::safety::RateLimitedPilot;
use crate::signal::StopSignal;
use anyhow::{Result, bail};
use ipc::Ipc;
use serde::Serialize;
use std::ffi::OsString;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use tt4_shared::evaluation::Deployment;
use tt4_shared::ipc::{IpcConfig, RunDomain, now_unix_ns};
use tt4_shared::run::{RunDir, RunManifest};
use tt4_shared::state::ACTION_DIM;

/// `worker_id` of trajectories recorded on the robot.
pub const GATEWAY_WORKER_ID: u32 = u32::MAX;
/// `condition` of trajectories recorded on the robot (no simulated start state).
pub const HARDWARE_CONDITION: u32 = u32::MAX;
/// Default rows per trajectory: the paper's 5 s episode.
pub const DEFAULT_HORIZON: usize = 50;

/// Columns of X that carry timing in a hardware trajectory.
pub mod x_col {
    /// Robot clock at sampling (s).
    pub const ROBOT_TIME_S: usize = 0;
    /// Gateway wall clock when the frame arrived (s since the Unix epoch).
    pub const RECEIVED_UNIX_S: usize = 1;
    /// Frame received → command sent (s).
    pub const CYCLE_LATENCY_S: usize = 2;
    /// Sequence number of the sensor frame.
    pub const SENSOR_SEQ: usize = 3;
    /// Status bits of the sensor frame.
    pub const STATUS: usize = 4;
    /// Battery voltage (V).
    pub const BATTERY_V: usize = 5;
}

/// Largest observation a row carries (the trajectory channel's dO limit).
const MAX_OBS: usize = 60;
/// Rows the control loop may queue for the IPC thread (25 s at 10 Hz).
const ROW_QUEUE: usize = 256;

/// The run's iceoryx2 domain as the gateway opens it: the manifest's, without signal handling
/// (the control loop owns signals).
fn follow_domain(run: &RunManifest) -> Result<RunDomain> {
    let ipc = IpcConfig {
        handle_termination: false,
        ..run.ipc_config()
    };
    Ok(RunDomain::from_prefix(&run.ipc_prefix)?
        .with_run_id(run.run_id)
        .with_ipc_config(ipc)?)
}

/// What a follow run did.
#[derive(Clone, Debug, Serialize)]
pub struct FollowReport {
    pub gateway: GatewayReport,
    pub policies_received: u64,
    pub trajectories_sent: u64,
    /// Cycles not logged because the IPC thread fell behind.
    pub rows_dropped: u64,
}

/// Runs the gateway on the policy of the cluster run in `run_dir` until `stop` (or
/// `max_cycles`), as `deployment` says (its action noise drawn from `noise_seed`, as
/// [`PolicyPilot::with_noise`]), publishing `horizon`-row trajectories back to it.
pub fn follow(
    config: GatewayConfig,
    run_dir: &Path,
    horizon: usize,
    deployment: Deployment,
    noise_seed: u64,
    stop: &StopSignal,
    max_cycles: Option<u64>,
) -> Result<FollowReport> {
    let run = RunDir::new(run_dir)
        .read_manifest()
        .map_err(anyhow::Error::msg)?;
    let pilot = PolicyPilot::awaiting(
        &run.config.obs_space,
        &run.config.hidden,
        deployment.action_noise,
        noise_seed,
    )?;
    let dim_o = pilot.obs_space().dim();
    let pilot = CalibratedPilot::wrap(Box::new(pilot), deployment.calibration);
    let pilot = RateLimitedPilot::wrap(pilot, deployment.target_rate);
    let mut gateway = Gateway::new(config, pilot)?;
    let mut follower = Follower::start(&run, dim_o, horizon)?;
    let status = follower.status();
    tracing::info!(prefix = %run.ipc_prefix, obs = %run.config.obs_space, "following the cluster run");
    let result = gateway::run(&mut gateway, stop, Some(&mut follower), max_cycles);
    let finished = follower.finish();
    let gateway = result?;
    finished?;
    Ok(FollowReport {
        gateway,
        policies_received: status.policies_received.load(Ordering::Relaxed),
        trajectories_sent: status.trajectories_sent.load(Ordering::Relaxed),
        rows_dropped: status.rows_dropped.load(Ordering::Relaxed),
    })
}

/// The arguments `tt4-cluster up --gateway URL` passes to its own executable to start the
/// gateway as one more supervised process following the run in `run_dir`, authenticating the
/// link as `key` says, sampling the policy with `action_noise` times its σ and correcting its
/// commands by the calibration file `calibration` (an absolute path).
pub fn supervised_gateway_args(
    robot_url: &str,
    run_dir: &Path,
    key: &KeySource,
    action_noise: f64,
    calibration: Option<&Path>,
) -> Vec<OsString> {
    let mut args: Vec<OsString> = vec![
        "gateway".into(),
        "--robot".into(),
        robot_url.into(),
        "--follow".into(),
        run_dir.as_os_str().to_owned(),
        "--action-noise".into(),
        action_noise.to_string().into(),
    ];
    if let Some(path) = calibration {
        args.push("--calibration".into());
        args.push(path.as_os_str().to_owned());
    }
    args.extend(key.args());
    args
}

/// One cycle handed to the IPC thread.
#[derive(Clone, Copy)]
struct Row {
    kind: CycleKind,
    policy_version: u64,
    iteration: u32,
    obs: [f64; MAX_OBS],
    u: [f32; ACTION_DIM],
    encoders: [f32; ACTION_DIM],
    timing: [f64; 6],
}

/// The newest policy the IPC thread received.
struct PolicySlot {
    version: u64,
    iteration: u32,
    params: Vec<f32>,
}

/// Counters of the follow mode.
#[derive(Debug, Default)]
pub struct FollowStatus {
    pub policies_received: AtomicU64,
    pub trajectories_sent: AtomicU64,
    pub rows_dropped: AtomicU64,
}

/// The control loop's end of the follow mode.
pub struct Follower {
    rows: SyncSender<Row>,
    slot: Arc<Mutex<Option<PolicySlot>>>,
    stop: Arc<AtomicBool>,
    status: Arc<FollowStatus>,
    thread: Option<JoinHandle<Result<()>>>,
    dim_o: usize,
    iteration: u32,
}

impl Follower {
    /// Starts the IPC thread for the run in `run_dir`; `horizon` rows per trajectory.
    pub fn start(run: &RunManifest, dim_o: usize, horizon: usize) -> Result<Self> {
        if dim_o > MAX_OBS {
            bail!(
                "observation of {dim_o} values: the trajectory channel carries at most {MAX_OBS}"
            );
        }
        let domain = follow_domain(run)?;
        let (tx, rx) = sync_channel(ROW_QUEUE);
        let slot = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let status = Arc::new(FollowStatus::default());
        let (ready_tx, ready_rx) = sync_channel(1);
        let thread = {
            let (slot, stop, status) = (slot.clone(), stop.clone(), status.clone());
            std::thread::Builder::new()
                .name("gateway-ipc".into())
                .spawn(move || {
                    let io = Ipc::open(&domain, dim_o, horizon);
                    let mut io = match io {
                        Ok(io) => {
                            let _ = ready_tx.send(Ok(()));
                            io
                        }
                        Err(e) => {
                            let _ = ready_tx.send(Err(format!("{e:#}")));
                            return Err(e);
                        }
                    };
                    io.serve(rx, &slot, &stop, &status)
                })?
        };
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => bail!("following the run: {e}"),
            Err(_) => bail!("following the run: the IPC thread died"),
        }
        Ok(Self {
            rows: tx,
            slot,
            stop,
            status,
            thread: Some(thread),
            dim_o,
            iteration: 0,
        })
    }

    /// The counters, shared with the IPC thread.
    pub fn status(&self) -> Arc<FollowStatus> {
        self.status.clone()
    }

    /// Stops the IPC thread after it published what it holds.
    pub fn finish(mut self) -> Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => bail!("the gateway's IPC thread panicked"),
            None => Ok(()),
        }
    }
}

impl Drop for Follower {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl CycleHook for Follower {
    fn between_cycles(&mut self, gateway: &mut Gateway) -> Result<()> {
        // try_lock: never wait on the IPC thread; a busy slot is taken next cycle.
        let taken = match self.slot.try_lock() {
            Ok(mut s) => s.take(),
            Err(_) => None,
        };
        if let Some(p) = taken {
            if gateway.pilot_mut().policy_version() == Some(p.version) {
                return Ok(());
            }
            self.iteration = p.iteration;
            gateway.update_policy(p.version, &p.params)?;
        }
        Ok(())
    }

    fn record(&mut self, r: &CycleRecord<'_>) {
        let Some(version) = r.policy_version else {
            return;
        };
        let mut row = Row {
            kind: r.kind,
            policy_version: version,
            iteration: self.iteration,
            obs: [f64::NAN; MAX_OBS],
            u: *r.command,
            encoders: [f32::NAN; ACTION_DIM],
            timing: [f64::NAN; 6],
        };
        if let Some(f) = r.frame {
            row.obs[..self.dim_o].copy_from_slice(r.obs);
            row.encoders = f.encoders;
            row.timing[x_col::ROBOT_TIME_S] = f.header.timestamp_us as f64 * 1e-6;
            row.timing[x_col::RECEIVED_UNIX_S] = now_unix_ns() as f64 * 1e-9;
            row.timing[x_col::CYCLE_LATENCY_S] = r.latency.map_or(f64::NAN, |d| d.as_secs_f64());
            row.timing[x_col::SENSOR_SEQ] = f.header.seq as f64;
            row.timing[x_col::STATUS] = f.status as f64;
            row.timing[x_col::BATTERY_V] = f.battery_v as f64;
        }
        match self.rows.try_send(row) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.status.rows_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gateway_opens_the_manifests_domain_without_signal_handling() {
        let run = RunManifest {
            run_id: 7,
            ipc_prefix: "tt4_x_".into(),
            workers: 6,
            first_worker_id: 0,
            config: tt4_shared::config::TrainConfig::default(),
        };
        let d = follow_domain(&run).unwrap();
        assert_eq!((d.prefix(), d.run_id()), ("tt4_x_", 7));
        assert_eq!(d.ipc().max_workers, 6);
        assert!(!d.ipc().handle_termination);
    }

    #[test]
    fn the_supervisor_starts_the_gateway_following_its_run() {
        let key = KeySource::File("/keys/robot.key".into());
        let args = supervised_gateway_args(
            "udp://10.0.0.7:9000",
            Path::new("/runs/a"),
            &key,
            0.25,
            Some(Path::new("/cal/tt4.json")),
        );
        let args: Vec<&str> = args.iter().map(|a| a.to_str().unwrap()).collect();
        assert_eq!(
            args,
            [
                "gateway",
                "--robot",
                "udp://10.0.0.7:9000",
                "--follow",
                "/runs/a",
                "--action-noise",
                "0.25",
                "--calibration",
                "/cal/tt4.json",
                "--key",
                "/keys/robot.key"
            ]
        );
        let loopback = supervised_gateway_args(
            "udp://127.0.0.1:9",
            Path::new("/r"),
            &KeySource::InsecureLoopback,
            0.0,
            None,
        );
        assert!(!loopback.iter().any(|a| a == "--calibration"));
        assert_eq!(loopback.last().unwrap(), "--insecure-no-key");
    }
}
