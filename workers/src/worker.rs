//! The worker process: a `Worker` whose loop (`serve`) waits on the command channel and acts on
//! each new command in named steps — `sample` (its `assignment`, the iteration's inputs from
//! `await_policy` and `await_local_controllers`, then `roll`) or `validate` —, and between
//! commands makes one owed validation run at a time.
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
use tt4_shared::config::TrainConfig;
use tt4_shared::ipc::IpcNode;
use tt4_shared::ipc::RunDomain;
use tt4_shared::ipc::{
    Command, CommandKind, CommandSubscriber, ControllerSubscriber, EventWaiter, PolicySubscriber,
    SamplingMode, StatusPublisher, TrajectoryHeader, TrajectoryPublisher, ValidationRunPublisher,
    Wake, WorkerState, WorkerStatus, termination_requested,
};
use tt4_shared::linear_gaussian::LinearGaussian;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::run::{RunDir, RunManifest};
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
    let mut worker = Worker::open(&manifest, &node, &domain, worker_id)?;
    info!(worker_id, pid = std::process::id(), "worker up");
    worker.serve()?;
    worker.heartbeat.state = WorkerState::Stopping as u32;
    let _ = worker.status.send(&worker.heartbeat);
    info!(worker_id, "worker down");
    Ok(())
}

/// What ended a step of the worker's loop.
enum Flow {
    Continue,
    Stop,
}

/// A command's share of work for this worker: the conditions it assigns, and the (condition,
/// sample) items of this worker among them.
struct Assignment {
    assigned: Vec<usize>,
    items: Vec<(usize, usize)>,
}

/// One worker: its ports, its sampler, and what it holds of the run's current iteration.
struct Worker<'a> {
    id: usize,
    run_id: u64,
    config: &'a TrainConfig,
    node: &'a IpcNode,
    commands: CommandSubscriber,
    policies: PolicySubscriber,
    controllers: ControllerSubscriber,
    trajectories: TrajectoryPublisher,
    status: StatusPublisher,
    validation_runs: ValidationRunPublisher,
    waiter: EventWaiter,
    sampler: Sampler,
    dim_o: usize,
    validation: Validation,
    /// The global policy and the version it holds (none before the first).
    policy: MlpPolicy,
    policy_version: Option<u64>,
    heartbeat: WorkerStatus,
    /// The sequence number of the last command acted on.
    last_seq: u64,
    /// The local controllers of `local_iteration`, by condition.
    local: HashMap<usize, LinearGaussian>,
    local_iteration: Option<u32>,
    /// What this worker already delivered in the current iteration: a command that deals a
    /// round again (a joined host left) need not have it rolled twice.
    rolled: HashSet<(usize, usize)>,
}

impl<'a> Worker<'a> {
    /// Opens every port of worker `id` on `node`.
    fn open(
        manifest: &'a RunManifest,
        node: &'a IpcNode,
        domain: &RunDomain,
        id: usize,
    ) -> Result<Self> {
        let config = &manifest.config;
        let sampler = Sampler::new(config)?;
        let dim_o = sampler.observation_space().dim();
        Ok(Self {
            id,
            run_id: manifest.run_id,
            config,
            node,
            commands: CommandSubscriber::new(node, domain)?,
            policies: PolicySubscriber::new(node, domain)?,
            controllers: ControllerSubscriber::new(node, domain)?,
            trajectories: TrajectoryPublisher::new(node, domain, config.horizon, dim_o)?,
            status: StatusPublisher::new(node, domain)?,
            validation_runs: ValidationRunPublisher::new(node, domain)?,
            waiter: EventWaiter::new(domain)?,
            sampler,
            dim_o,
            validation: Validation::new(config, id)?,
            policy: MlpPolicy::new(config.obs_space.clone(), &config.hidden, ACTION_DIM, 0),
            policy_version: None,
            heartbeat: WorkerStatus {
                worker_id: id as u32,
                state: WorkerState::Idle as u32,
                ..Default::default()
            },
            last_seq: 0,
            local: HashMap::new(),
            local_iteration: None,
            rolled: HashSet::new(),
        })
    }

    /// The loop: a heartbeat, a look at the command channel, then the command's work — or, with
    /// no new command, one owed validation run.
    fn serve(&mut self) -> Result<()> {
        loop {
            self.status.send(&self.heartbeat)?;
            // Owed validation runs go one at a time between looks at the command channel.
            let timeout = if self.validation.is_busy() {
                Duration::ZERO
            } else {
                HEARTBEAT
            };
            match self.waiter.wait(&[&self.commands], timeout)? {
                Wake::Stop => return Ok(()),
                Wake::TimedOut | Wake::Events(_) => {}
            }
            if supervisor_gone() {
                warn!(worker_id = self.id, "the supervisor is gone: stopping");
                return Ok(());
            }
            let mut latest: Option<Command> = None;
            while let Some(c) = self.commands.receive()? {
                latest = Some(c);
            }
            let Some(cmd) = latest.filter(|c| c.seq != self.last_seq) else {
                self.validation.run_one(&self.validation_runs)?;
                continue;
            };
            self.last_seq = cmd.seq;
            let flow = match cmd.kind() {
                Some(CommandKind::Shutdown) => Flow::Stop,
                Some(CommandKind::StartIteration) => self.sample(&cmd)?,
                Some(CommandKind::Validate) => self.validate(&cmd)?,
                None => {
                    warn!(kind = cmd.kind, "unknown command kind ignored");
                    Flow::Continue
                }
            };
            if let Flow::Stop = flow {
                return Ok(());
            }
        }
    }

    /// A `Validate` command: owe the runs of the named policy that fall to this worker.
    fn validate(&mut self, cmd: &Command) -> Result<Flow> {
        if let Some((version, roster)) = cmd.validation()
            && roster.contains(self.id)
        {
            self.await_policy(version)?;
            self.validation.owe(version, &self.policy, roster, true);
        }
        Ok(Flow::Continue)
    }

    /// A `StartIteration` command: this worker's samples of it, then the validation it asks for.
    fn sample(&mut self, cmd: &Command) -> Result<Flow> {
        let mode = cmd.sampling_mode().context("unknown sampling mode")?;
        let Assignment { assigned, items } = self.assignment(cmd)?;
        if self.local_iteration != Some(cmd.iteration) {
            self.local.clear();
            self.rolled.clear();
            self.local_iteration = Some(cmd.iteration);
        }
        let plan = SamplingPlan {
            iteration: cmd.iteration as usize,
            on_policy: mode == SamplingMode::OnPolicy,
            policy_version: cmd.policy_version,
            noise_scale: self.config.policy_noise_scale,
        };
        // The iteration's inputs: the global policy of the named version, or local controllers
        // (published once per iteration: a replacement round of the same iteration reuses them).
        if plan.needs_policy() {
            self.await_policy(cmd.policy_version)?;
        }
        if mode == SamplingMode::LocalController {
            self.await_local_controllers(cmd.iteration, &items)?;
        }
        let preparing = Instant::now();
        self.sampler.prepare(&plan, &self.policy, &assigned)?;
        if let Flow::Stop = self.roll(cmd, &plan, &items, preparing.elapsed())? {
            return Ok(Flow::Stop);
        }
        // The policy this iteration sampled, validated once the rollouts are delivered.
        if let Some((version, roster)) = cmd.validation() {
            if self.policy_version == Some(version) {
                self.validation.owe(version, &self.policy, roster, false);
            } else {
                warn!(
                    worker_id = self.id,
                    version, "asked to validate a policy it does not hold"
                );
            }
        }
        Ok(Flow::Continue)
    }

    /// The conditions `cmd` assigns this worker and its (condition, sample) items. A
    /// replacement round assigns only the conditions that still lack valid rollouts; the
    /// samples of each are split over the command's roster (this host's workers and those of
    /// joined hosts).
    fn assignment(&self, cmd: &Command) -> Result<Assignment> {
        let conditions = self.config.conditions.len();
        let first = cmd.first_sample as usize;
        let roster = cmd.roster();
        let assigned: Vec<usize> = cmd.conditions_for(self.id).collect();
        let items: Vec<(usize, usize)> = roster
            .items_in(
                self.id,
                conditions,
                first..first + cmd.samples_per_condition as usize,
            )
            .into_iter()
            .filter(|(m, _)| assigned.contains(m))
            .collect();
        if let Some(m) = assigned
            .iter()
            .find(|&&m| !roster.owners(m, conditions).contains(&self.id))
        {
            bail!(
                "command {} assigns condition {m} to worker {}, which does not own it",
                cmd.seq,
                self.id
            );
        }
        Ok(Assignment { assigned, items })
    }

    /// Rolls every item not yet delivered this iteration straight into shared memory; `warmup`,
    /// the time its start states took, is reported with the first.
    fn roll(
        &mut self,
        cmd: &Command,
        plan: &SamplingPlan,
        items: &[(usize, usize)],
        mut warmup: Duration,
    ) -> Result<Flow> {
        self.heartbeat.iteration = cmd.iteration;
        self.heartbeat.rollouts_done = 0;
        self.heartbeat.state = WorkerState::Sampling as u32;
        for &(m, s) in items {
            if !self.rolled.insert((m, s)) {
                continue;
            }
            if termination_requested(self.node) || supervisor_gone() {
                info!(
                    worker_id = self.id,
                    "stopping on signal or the supervisor's death"
                );
                return Ok(Flow::Stop);
            }
            let mut controller =
                self.sampler
                    .controller(plan, m, &self.policy, self.local.get(&m))?;
            let header = TrajectoryHeader {
                run_id: self.run_id,
                policy_version: cmd.policy_version,
                iteration: cmd.iteration,
                condition: m as u32,
                sample: s as u32,
                worker_id: self.id as u32,
                horizon: self.config.horizon as u32,
                dim_x: STATE_DIM as u32,
                dim_u: ACTION_DIM as u32,
                dim_o: self.dim_o as u32,
                ..Default::default()
            };
            let mut loan = self.trajectories.loan(header)?;
            let rolled = self
                .sampler
                .roll(plan, m, s, controller.as_mut(), loan.buffers());
            loan.set_validity(rolled.summary.invalid);
            // The start states' time goes with the first sample sent after building them.
            let built = std::mem::take(&mut warmup);
            loan.header_mut()
                .set_work(built, rolled.settle, rolled.rollout);
            loan.send()?;
            self.heartbeat.rollouts_done += 1;
            self.status.send(&self.heartbeat)?;
        }
        self.heartbeat.state = WorkerState::Idle as u32;
        Ok(Flow::Continue)
    }

    /// Takes the local controllers of `iteration` for the conditions of `items` it lacks.
    fn await_local_controllers(&mut self, iteration: u32, items: &[(usize, usize)]) -> Result<()> {
        for &(m, _) in items {
            if self.local.contains_key(&m) {
                continue;
            }
            let controllers = &self.controllers;
            let what =
                || format!("controller of condition {m}, iteration {iteration} never arrived");
            let law = until_input(self.node, what, || {
                let Some(c) = controllers.receive_latest_timeout(m, Duration::from_millis(200))?
                else {
                    return Ok(None);
                };
                let h = c.header();
                if h.iteration != iteration {
                    return Ok(None);
                }
                let (t, dx, du) = (h.horizon as usize, h.dim_x as usize, h.dim_u as usize);
                Ok(Some(LinearGaussian::from_flat(t, dx, du, c.flat())?))
            })?;
            self.local.insert(m, law);
        }
        Ok(())
    }

    /// Takes policy `version` from the policy channel unless it holds it already.
    fn await_policy(&mut self, version: u64) -> Result<()> {
        if self.policy_version == Some(version) {
            return Ok(());
        }
        let (policies, policy) = (&self.policies, &mut self.policy);
        let what = || format!("policy version {version} never arrived");
        until_input(self.node, what, || {
            match policies.receive_latest_timeout(Duration::from_millis(200))? {
                Some(p) if p.version() == version => {
                    policy.load_flat(p.params())?;
                    Ok(Some(()))
                }
                _ => Ok(None),
            }
        })?;
        self.policy_version = Some(version);
        Ok(())
    }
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
