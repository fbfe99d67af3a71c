//! The learner process: per iteration it publishes the policy or local controllers to sample from,
//! commands the workers, collects every (condition, sample) of the iteration — copying each
//! trajectory into its condition's [`SampleStore`] as it arrives and releasing its shared memory
//! at once, tolerating duplicates from restarted workers, counting invalid rollouts and asking
//! for replacement rounds where a condition is left short
//! ([`tt4_shared::sampling::rounds`]) —, runs the MDGPS iteration on them, then appends a line to
//! `metrics.jsonl` ([`crate::metrics`]), checkpoints atomically, and prints the line on stdout for
//! the supervisor.

use crate::mdgps::Mdgps;
use crate::metrics::{IterationBudget, MetricsLine, MetricsLog};
use crate::roster::Members;
use crate::samples::SampleStore;
use crate::validation::{Asking, Validations, select_and_write};
use anyhow::{Context, Result, bail};
use std::io::Write;
use std::time::{Duration, Instant};
use tracing::{info, warn};
use tt4_shared::assignment::Roster;
use tt4_shared::ipc::{
    Command, CommandPublisher, ControllerPublisher, EventWaiter, PolicyPublisher, SamplingMode,
    StatusSubscriber, TrajectorySubscriber, ValidationRunSubscriber, Wake,
};
use tt4_shared::run::RunDir;
use tt4_shared::sampling::sample_in_rounds;
use tt4_shared::state::{NODES, VEL_OFFSET};
use tt4_shared::supervision::supervisor_gone;

/// What arrived for one (condition, sample) of the iteration.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Slot {
    Empty,
    /// Copied into the condition's store at the sample's position.
    Valid,
    Rejected,
}

fn sample_distance(x: &[f64], horizon: usize, period_s: f64) -> f64 {
    let dim = x.len() / horizon;
    (0..horizon)
        .map(|t| {
            let row = &x[t * dim..(t + 1) * dim];
            (0..NODES).map(|i| row[VEL_OFFSET + 3 * i]).sum::<f64>() / NODES as f64 * period_s
        })
        .sum()
}

/// The learner's exit code when its checkpoint would not load: resuming again would fail the same
/// way, and the supervisor says so instead of advising `up --resume`.
pub const EXIT_CHECKPOINT_UNLOADABLE: u8 = 3;

/// The error behind [`EXIT_CHECKPOINT_UNLOADABLE`]: the checkpoint (its path) would not load.
#[derive(Debug, thiserror::Error)]
#[error("{}: cannot resume", .0.display())]
pub struct CheckpointUnloadable(pub std::path::PathBuf);

/// Runs the learner of the run in `run_dir`; with `resume`, continues from its checkpoint. With
/// `wait_for_workers`, sampling starts once that many workers (this host's and joined hosts')
/// take part.
pub fn run(
    run_dir: &RunDir,
    resume: bool,
    iteration_timeout: Duration,
    wait_for_workers: usize,
) -> Result<()> {
    let manifest = run_dir.read_manifest().map_err(anyhow::Error::msg)?;
    let config = &manifest.config;
    let mut mdgps = if resume && Mdgps::has_checkpoint(&run_dir.checkpoint()) {
        let m = Mdgps::load(&run_dir.checkpoint(), config)
            .map_err(|e| e.context(CheckpointUnloadable(run_dir.checkpoint())))?;
        info!(iteration = m.iteration(), "resumed from checkpoint");
        m
    } else {
        Mdgps::new(config)?
    };
    // A resumed run (even one killed before its first checkpoint) keeps only the lines its
    // checkpoint holds.
    let log = if resume {
        MetricsLog::resume(run_dir.metrics(), mdgps.iteration())?
    } else {
        MetricsLog::new(run_dir.metrics())
    };
    let (conditions, samples, horizon) = (
        config.conditions.len(),
        config.samples_per_condition,
        config.horizon,
    );
    let domain = manifest.domain()?;
    let node = domain.create_node("learner")?;
    // Installs iceoryx2's SIGTERM capture now, so a SIGTERM (the supervisor's stop, or its
    // death) is answered at the next wait by a clean exit that releases the shared memory.
    if tt4_shared::ipc::termination_requested(&node) {
        return Ok(());
    }
    // Subscribers first: trajectories have no history.
    let trajectories = TrajectorySubscriber::new(&node, &domain)?;
    let status = StatusSubscriber::new(&node, &domain)?;
    let commands = CommandPublisher::new(&node, &domain)?;
    let policies = PolicyPublisher::new(&node, &domain, mdgps.policy().flat_len())?;
    let controllers = ControllerPublisher::new(&node, &domain, horizon)?;
    let mut members = Members::new(&node, &domain, manifest.local_workers())?;
    let validation_runs = ValidationRunSubscriber::new(&node, &domain)?;
    let mut validations = Validations::new(config, validation_runs, manifest.local_workers())?;
    let waiter = EventWaiter::new(&domain)?;
    let waited = Instant::now();
    while members.roster().len() < wait_for_workers {
        if let Wake::Stop = waiter.wait(&[&members], Duration::from_millis(500))? {
            return Ok(());
        }
        members.update()?;
        if waited.elapsed() > iteration_timeout || supervisor_gone() {
            bail!(
                "only {} of the {wait_for_workers} workers waited for took part within \
                 {iteration_timeout:?}",
                members.roster().len()
            );
        }
    }
    let mut last_roster = members.deal();
    let started = Instant::now();
    let mut env_steps = log.env_steps_offset;
    // Sequence numbers must grow across resumes too: start from the wall clock.
    let mut seq = tt4_shared::ipc::now_unix_ns();
    // The checkpoint after an iteration opens the next one's time budget.
    let mut checkpoint_s = 0.0;
    while mdgps.iteration() < config.iterations {
        let t_iter = Instant::now();
        let mut budget = IterationBudget {
            checkpoint_s,
            workers: members.roster().len(),
            ..IterationBudget::default()
        };
        let k = mdgps.iteration();
        let plan = mdgps.sampling_plan();
        if plan.needs_policy() {
            policies.publish(plan.policy_version, k as u32, mdgps.policy().flat_params())?;
        }
        let mode = if plan.on_policy {
            SamplingMode::OnPolicy
        } else {
            for m in 0..conditions {
                let mut loan = controllers.loan(k as u32, m, horizon)?;
                mdgps.local_controller(m).write_flat(loan.payload_mut());
                loan.send()?;
            }
            SamplingMode::LocalController
        };
        // Sample: the rounds of `sampling::rounds`, each a command to the workers that own the
        // short conditions, answered by trajectories copied into `stores` as they arrive.
        let mut slots: Vec<Vec<Slot>> = (0..conditions).map(|_| Vec::new()).collect();
        let mut stores: Vec<SampleStore> = (0..conditions).map(|_| mdgps.sample_store()).collect();
        let mut rejected = 0;
        let mut reassigned = 0;
        let need = mdgps.min_valid_samples();
        // The policy this iteration samples goes to the validation set too, once rolled out.
        let validate = match validations.as_mut() {
            Some(v) if Validations::asks(config, k) => {
                v.expect(plan.policy_version);
                Some(plan.policy_version)
            }
            _ => None,
        };
        let validation_roster = validations
            .as_ref()
            .map_or_else(Default::default, |v| v.roster());
        let rounds = sample_in_rounds::<anyhow::Error>(k, conditions, samples, need, |req| {
            if req.round > 0 {
                warn!(iteration = k, conditions = ?req.conditions, round = req.round, "replacement rollouts");
            }
            let deal = |seq: u64, roster: Roster, owed: &[usize]| -> Result<Command> {
                let mut cmd = Command::start_iteration(
                    seq,
                    k as u32,
                    plan.policy_version,
                    mode,
                    samples as u32,
                )
                .with_first_sample(req.samples.start as u32)
                .with_roster(roster)
                .with_validation(validate.unwrap_or(0), validation_roster);
                for &m in owed {
                    for w in roster.owners(m, conditions) {
                        cmd.assign(w, m)?;
                    }
                }
                Ok(cmd)
            };
            for &m in req.conditions {
                slots[m].resize_with(req.samples.end, || Slot::Empty);
            }
            members.update()?;
            let left = members.lost_since(last_roster);
            let mut roster = members.deal();
            if !left.is_empty() {
                warn!(
                    iteration = k,
                    round = req.round,
                    lost = ?left.ids(),
                    "workers of a joined host left between rounds: this round is dealt over the \
                     workers left"
                );
            }
            seq += 1;
            commands.send(&deal(seq, roster, req.conditions)?)?;
            let expected = req.conditions.len() * samples;
            let mut deadline = Instant::now() + iteration_timeout;
            let mut filled = 0;
            while filled < expected {
                let wake = match &validations {
                    Some(v) => waiter.wait(
                        &[&trajectories, &status, &members, v],
                        Duration::from_millis(500),
                    )?,
                    None => waiter.wait(
                        &[&trajectories, &status, &members],
                        Duration::from_millis(500),
                    )?,
                };
                match wake {
                    Wake::Stop => return Err(anyhow::Error::new(Stopped)),
                    Wake::TimedOut | Wake::Events(_) => {}
                }
                if supervisor_gone() {
                    bail!("the supervisor is gone: stopping");
                }
                while let Some(sample) = trajectories.receive()? {
                    let h = *sample.header();
                    let (m, s) = (h.condition as usize, h.sample as usize);
                    if h.run_id != manifest.run_id
                        || h.iteration as usize != k
                        || m >= conditions
                        || s >= slots[m].len()
                    {
                        continue;
                    }
                    // Work of this iteration, a restarted worker's repeat included.
                    budget.add_sample(&h);
                    if slots[m][s] != Slot::Empty {
                        continue; // a restarted worker re-sent what its predecessor delivered
                    }
                    let valid = h.is_valid() && sample.all_finite();
                    if valid {
                        stores[m]
                            .put(s, &sample)
                            .with_context(|| format!("condition {m}"))?;
                    }
                    // The copy is all the learner keeps: the chunk returns to the worker's pool
                    // now, not at the end of the iteration.
                    drop(sample);
                    slots[m][s] = if valid {
                        Slot::Valid
                    } else {
                        let reason = h.invalid_reason();
                        rejected += 1;
                        warn!(condition = m, sample = s, ?reason, "rollout rejected");
                        Slot::Rejected
                    };
                    filled += 1;
                }
                while status.receive()?.is_some() {}
                if let Some(v) = validations.as_mut() {
                    v.receive()?;
                }
                members.update()?;
                let lost = members.lost_since(roster);
                if !lost.is_empty() {
                    // A joined host left mid-round: what its workers still owed is dealt again
                    // over the workers left (duplicates of what did arrive are dropped above).
                    let owed: Vec<(usize, usize)> = lost
                        .ids()
                        .into_iter()
                        .flat_map(|w| roster.items_in(w, conditions, req.samples.clone()))
                        .filter(|&(m, s)| {
                            req.conditions.contains(&m) && matches!(slots[m][s], Slot::Empty)
                        })
                        .collect();
                    let mut short: Vec<usize> = owed.iter().map(|&(m, _)| m).collect();
                    short.sort_unstable();
                    short.dedup();
                    roster = members.deal();
                    reassigned += owed.len();
                    warn!(
                        iteration = k,
                        round = req.round,
                        lost = ?lost.ids(),
                        rollouts = owed.len(),
                        conditions = ?short,
                        "workers of a joined host left: their rollouts are reassigned"
                    );
                    seq += 1;
                    commands.send(&deal(seq, roster, &short)?)?;
                    deadline = Instant::now() + iteration_timeout;
                }
                // Late joiners (restarted workers) get the current command, policy and controllers.
                commands.update_connections()?;
                policies.update_connections()?;
                controllers.update_connections()?;
                if Instant::now() > deadline {
                    bail!(
                        "iteration {k}: only {filled} of {expected} rollouts of round {} \
                         arrived within {iteration_timeout:?}",
                        req.round
                    );
                }
            }
            last_roster = roster;
            env_steps += (expected * horizon) as u64;
            Ok(slots
                .iter()
                .map(|row| row.iter().filter(|&&s| s == Slot::Valid).count())
                .collect())
        });
        match rounds {
            Ok(_) => {}
            Err(e) if e.is::<Stopped>() => {
                info!("stopping on signal");
                return Ok(());
            }
            Err(e) => return Err(e),
        }
        let sampling_s = t_iter.elapsed().as_secs_f64();
        // The rejected rollouts' positions were never filled.
        for (store, row) in stores.iter_mut().zip(&slots) {
            store.retain(|s| row[s] == Slot::Valid);
        }
        let period = config.sim.sim.control_period_s;
        let dists: Vec<f64> = stores
            .iter()
            .flat_map(|st| (0..st.len()).map(|i| sample_distance(st.x_of(i), horizon, period)))
            .collect();
        let mean_distance = dists.iter().sum::<f64>() / dists.len().max(1) as f64;
        let t_learn = Instant::now();
        let report = mdgps.iterate(&stores, rejected)?;
        let asking = Asking {
            waiter: &waiter,
            commands: &commands,
            timeout: iteration_timeout,
        };
        let validation = match (validations.as_mut(), validate) {
            (Some(v), Some(version)) => match v.wait_for(version, &asking, &mut seq) {
                Ok(s) => Some(s),
                Err(e) if e.is::<crate::validation::Stopped>() => {
                    info!("stopping on signal");
                    return Ok(());
                }
                Err(e) => return Err(e),
            },
            _ => None,
        };
        if let Some(v) = validations.as_mut() {
            budget.validation_s = v.take_worked().as_secs_f64();
        }
        let iteration_s = t_iter.elapsed().as_secs_f64();
        let line = MetricsLine {
            iteration: k,
            wall_s: log.wall_offset_s + started.elapsed().as_secs_f64(),
            iteration_s,
            sampling_s,
            learner_s: t_learn.elapsed().as_secs_f64(),
            env_steps,
            rollouts_rejected: rejected,
            worker_restarts: run_dir.read_restarts().len(),
            mean_sample_distance_m: mean_distance,
            hosts_lost: members.hosts_lost(),
            rollouts_reassigned: reassigned,
            report,
            budget: Some(budget.close(checkpoint_s + iteration_s)),
            validation,
            certificate: None,
        };
        // The line before the checkpoint: see `metrics` for why this order is crash-safe.
        let text = log.append(&line)?;
        crash_point("after-metrics", k);
        let t_checkpoint = Instant::now();
        mdgps.save(&run_dir.checkpoint())?;
        mdgps.policy().save(run_dir.policy())?;
        let iterate = run_dir.iterate_policy(k);
        if let Some(dir) = iterate.parent() {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("{}: cannot create", dir.display()))?;
        }
        mdgps.policy().save(iterate)?;
        checkpoint_s = t_checkpoint.elapsed().as_secs_f64();
        crash_point("after-checkpoint", k);
        // The supervisor reads stdout; if it died the pipe is broken, and println! would panic.
        let mut stdout = std::io::stdout().lock();
        writeln!(stdout, "{text}")
            .and_then(|()| stdout.flush())
            .context("reporting to the supervisor (gone?) on stdout")?;
    }
    // The last policy validated too; then the iterate handed over is chosen.
    let last = config.iterations as u64;
    policies.publish(last, last as u32, mdgps.policy().flat_params())?;
    let earlier = crate::metrics::read(&run_dir.metrics())?
        .into_iter()
        .filter_map(|l| l.validation)
        .collect();
    let asking = Asking {
        waiter: &waiter,
        commands: &commands,
        timeout: iteration_timeout,
    };
    let chosen = select_and_write(
        validations.as_mut(),
        config,
        run_dir,
        mdgps.policy(),
        earlier,
        &asking,
        &mut seq,
    );
    match chosen {
        Ok(()) => {}
        Err(e) if e.is::<crate::validation::Stopped>() => {
            info!("stopping on signal");
            return Ok(());
        }
        Err(e) => return Err(e),
    }
    seq += 1;
    commands.send(&Command::shutdown(seq))?;
    info!("training done");
    Ok(())
}

/// Crash-safety tests kill the learner at an exact point: with `TT4_LEARNER_CRASH=WHERE:K` the
/// process aborts (as a SIGKILL would leave it: nothing flushed, nothing cleaned) at `WHERE` of
/// iteration K. Unset, this is one environment lookup per iteration.
fn crash_point(place: &str, iteration: usize) {
    if std::env::var("TT4_LEARNER_CRASH").is_ok_and(|v| v == format!("{place}:{iteration}")) {
        std::process::abort();
    }
}

/// The learner was asked to stop while waiting for samples.
#[derive(Debug, thiserror::Error)]
#[error("stopped on signal")]
struct Stopped;
