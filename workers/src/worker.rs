//! The worker process loop.
//!
//! Lifetimes: the node owns every port; ports live for the process; a loan borrows the trajectory
//! publisher until `send()` consumes it. The worker never busy-polls: it blocks in an
//! [`EventWaiter`] on the command channel with a heartbeat timeout, and between rollouts it checks
//! for SIGTERM (captured from node creation on) and for its supervisor having died.

use crate::validation::Validation;
use anyhow::{Context, Result, bail};
use std::collections::{HashMap, HashSet};
use std::time::{Duration, Instant};
use tracing::{info, warn};
use tt4_shared::ipc::IpcNode;
use tt4_shared::ipc::{
    Command, CommandKind, CommandSubscriber, ControllerSubscriber, EventWaiter, PolicySubscriber,
    SamplingMode, StatusPublisher, TrajectoryHeader, TrajectoryPublisher, ValidationRunPublisher,
    Wake, WorkerState, WorkerStatus, termination_requested,
};
use tt4_shared::linear_gaussian::LinearGaussian;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::run::RunDir;
use tt4_shared::sampling::{Sampler, SamplingPlan};
use tt4_shared::state::{ACTION_DIM, STATE_DIM};
use tt4_shared::supervision::supervisor_gone;

/// Heartbeat period while idle.
const HEARTBEAT: Duration = Duration::from_millis(500);
/// How long a worker waits for the policy or controllers an iteration names.
const INPUT_TIMEOUT: Duration = Duration::from_secs(60);

/// Runs worker `worker_id` of the run in `run_dir` until the learner says shut down or the
/// process receives SIGTERM/SIGINT.
pub fn run(run_dir: &RunDir, worker_id: usize) -> Result<()> {
    let manifest = run_dir.read_manifest().map_err(anyhow::Error::msg)?;
    let config = &manifest.config;
    if !manifest.local_workers().contains(worker_id) {
        bail!(
            "worker id {worker_id} out of range: this host's workers are {}..{}",
            manifest.first_worker_id,
            manifest.first_worker_id + manifest.workers
        );
    }
    let domain = manifest.domain()?;
    let node = domain.create_node(&format!("worker-{worker_id}"))?;
    // Installs iceoryx2's SIGTERM capture now: from here on a SIGTERM (the supervisor's stop,
    // or its death) ends the loop cleanly instead of killing the process with its resources.
    if termination_requested(&node) {
        return Ok(());
    }
    let commands = CommandSubscriber::new(&node, &domain)?;
    let policies = PolicySubscriber::new(&node, &domain)?;
    let controllers = ControllerSubscriber::new(&node, &domain)?;
    let mut sampler = Sampler::new(config)?;
    let dim_o = sampler.observation_space().dim();
    let trajectories = TrajectoryPublisher::new(&node, &domain, config.horizon, dim_o)?;
    let status = StatusPublisher::new(&node, &domain)?;
    let validation_runs = ValidationRunPublisher::new(&node, &domain)?;
    let mut validation = Validation::new(config, worker_id)?;
    let waiter = EventWaiter::new(&domain)?;
    let mut policy = MlpPolicy::new(
        config.obs_space.clone(),
        dim_o,
        &config.hidden,
        ACTION_DIM,
        0,
    );
    let mut policy_version = None;
    let mut heartbeat = WorkerStatus {
        worker_id: worker_id as u32,
        state: WorkerState::Idle as u32,
        ..Default::default()
    };
    let mut last_seq = 0;
    let mut local: HashMap<usize, LinearGaussian> = HashMap::new();
    let mut local_iteration: Option<u32> = None;
    // What this worker already delivered in the current iteration: a command that deals a
    // round again (a joined host left) need not have it rolled twice.
    let mut rolled: HashSet<(usize, usize)> = HashSet::new();
    info!(worker_id, pid = std::process::id(), "worker up");
    loop {
        status.send(&heartbeat)?;
        // Owed validation runs go one at a time between looks at the command channel.
        let timeout = if validation.is_busy() {
            Duration::ZERO
        } else {
            HEARTBEAT
        };
        match waiter.wait(&[&commands], timeout)? {
            Wake::Stop => break,
            Wake::TimedOut | Wake::Events(_) => {}
        }
        if supervisor_gone() {
            warn!(worker_id, "the supervisor is gone: stopping");
            break;
        }
        let mut latest: Option<Command> = None;
        while let Some(c) = commands.receive()? {
            latest = Some(c);
        }
        let Some(cmd) = latest.filter(|c| c.seq != last_seq) else {
            validation.run_one(&validation_runs)?;
            continue;
        };
        last_seq = cmd.seq;
        match cmd.kind() {
            Some(CommandKind::Shutdown) => break,
            Some(CommandKind::StartIteration) => {}
            Some(CommandKind::Validate) => {
                if let Some((version, roster)) = cmd.validation()
                    && roster.contains(worker_id)
                {
                    await_policy(&node, &policies, &mut policy, &mut policy_version, version)?;
                    validation.owe(version, &policy, roster, true);
                }
                continue;
            }
            None => {
                warn!(kind = cmd.kind, "unknown command kind ignored");
                continue;
            }
        }
        let mode = cmd.sampling_mode().context("unknown sampling mode")?;
        // A replacement round assigns only the conditions that still lack valid rollouts; the
        // samples of each are split over the command's roster (this host's workers and those
        // of joined hosts).
        let first = cmd.first_sample as usize;
        let roster = cmd.roster();
        let assigned: Vec<usize> = cmd.conditions_for(worker_id).collect();
        let items: Vec<(usize, usize)> = roster
            .items_in(
                worker_id,
                config.conditions.len(),
                first..first + cmd.samples_per_condition as usize,
            )
            .into_iter()
            .filter(|(m, _)| assigned.contains(m))
            .collect();
        if let Some(m) = assigned.iter().find(|&&m| {
            !roster
                .owners(m, config.conditions.len())
                .contains(&worker_id)
        }) {
            bail!(
                "command {} assigns condition {m} to worker {worker_id}, which does not own it",
                cmd.seq
            );
        }
        // The iteration's inputs: the global policy of the named version, or local controllers
        // (published once per iteration: a replacement round of the same iteration reuses them).
        if local_iteration != Some(cmd.iteration) {
            local.clear();
            rolled.clear();
            local_iteration = Some(cmd.iteration);
        }
        let plan = SamplingPlan {
            iteration: cmd.iteration as usize,
            on_policy: mode == SamplingMode::OnPolicy,
            policy_version: cmd.policy_version,
            noise_scale: config.policy_noise_scale,
        };
        if plan.needs_policy() {
            await_policy(
                &node,
                &policies,
                &mut policy,
                &mut policy_version,
                cmd.policy_version,
            )?;
        }
        match mode {
            SamplingMode::OnPolicy => {}
            SamplingMode::LocalController => {
                for (m, _) in &items {
                    if local.contains_key(m) {
                        continue;
                    }
                    let what = || {
                        format!(
                            "controller of condition {m}, iteration {} never arrived",
                            cmd.iteration
                        )
                    };
                    let law = until_input(&node, what, || {
                        let Some(c) =
                            controllers.receive_latest_timeout(*m, Duration::from_millis(200))?
                        else {
                            return Ok(None);
                        };
                        let h = c.header();
                        if h.iteration != cmd.iteration {
                            return Ok(None);
                        }
                        let (t, dx, du) = (h.horizon as usize, h.dim_x as usize, h.dim_u as usize);
                        Ok(Some(LinearGaussian::from_flat(t, dx, du, c.flat())?))
                    })?;
                    local.insert(*m, law);
                }
            }
        }
        sampler.prepare(&plan, &policy, &assigned)?;
        heartbeat.iteration = cmd.iteration;
        heartbeat.rollouts_done = 0;
        heartbeat.state = WorkerState::Sampling as u32;
        for &(m, s) in &items {
            if !rolled.insert((m, s)) {
                continue;
            }
            if termination_requested(&node) || supervisor_gone() {
                info!(worker_id, "stopping on signal or the supervisor's death");
                return Ok(());
            }
            let mut controller = sampler.controller(&plan, m, &policy, local.get(&m))?;
            let header = TrajectoryHeader {
                run_id: manifest.run_id,
                policy_version: cmd.policy_version,
                iteration: cmd.iteration,
                condition: m as u32,
                sample: s as u32,
                worker_id: worker_id as u32,
                horizon: config.horizon as u32,
                dim_x: STATE_DIM as u32,
                dim_u: ACTION_DIM as u32,
                dim_o: dim_o as u32,
                ..Default::default()
            };
            let mut loan = trajectories.loan(header)?;
            let summary = sampler.roll(&plan, m, s, controller.as_mut(), loan.buffers());
            loan.set_validity(summary.invalid);
            loan.send()?;
            heartbeat.rollouts_done += 1;
            status.send(&heartbeat)?;
        }
        heartbeat.state = WorkerState::Idle as u32;
        // The policy this iteration sampled, validated once the rollouts are delivered.
        if let Some((version, roster)) = cmd.validation() {
            if policy_version == Some(version) {
                validation.owe(version, &policy, roster, false);
            } else {
                warn!(
                    worker_id,
                    version, "asked to validate a policy it does not hold"
                );
            }
        }
    }
    heartbeat.state = WorkerState::Stopping as u32;
    let _ = status.send(&heartbeat);
    info!(worker_id, "worker down");
    Ok(())
}

/// Takes policy `version` from the policy channel into `policy` unless it holds it already.
fn await_policy(
    node: &IpcNode,
    policies: &PolicySubscriber,
    policy: &mut MlpPolicy,
    held: &mut Option<u64>,
    version: u64,
) -> Result<()> {
    if *held == Some(version) {
        return Ok(());
    }
    let what = || format!("policy version {version} never arrived");
    until_input(node, what, || {
        match policies.receive_latest_timeout(Duration::from_millis(200))? {
            Some(p) if p.version() == version => {
                policy.load_flat(p.params())?;
                Ok(Some(()))
            }
            _ => Ok(None),
        }
    })?;
    *held = Some(version);
    Ok(())
}

/// Polls `receive` (each call waits a little) until it yields, failing with `what` after
/// [`INPUT_TIMEOUT`] or on a termination request: the wait for an iteration's inputs.
fn until_input<T>(
    node: &IpcNode,
    what: impl Fn() -> String,
    mut receive: impl FnMut() -> Result<Option<T>>,
) -> Result<T> {
    let deadline = Instant::now() + INPUT_TIMEOUT;
    loop {
        if let Some(got) = receive()? {
            return Ok(got);
        }
        if Instant::now() > deadline || termination_requested(node) {
            bail!(what());
        }
    }
}
