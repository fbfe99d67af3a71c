//! The learner process: per iteration it publishes the policy or local controllers to sample from,
//! commands the workers, collects every (condition, sample) of the iteration — holding each
//! trajectory in place in shared memory, tolerating duplicates from restarted workers, counting
//! invalid rollouts and asking for replacement rounds where a condition is left short —, runs the
//! MDGPS iteration on them, then checkpoints atomically and appends a
//! line to `metrics.jsonl` (and prints it on stdout for the supervisor).

use crate::mdgps::{Mdgps, SAMPLING_ROUNDS};
use anyhow::{Context, Result, bail};
use std::io::Write;
use std::time::{Duration, Instant};
use tracing::{info, warn};
use tt4_shared::config::TrainConfig;
use tt4_shared::ipc::{
    Command, CommandPublisher, ControllerPublisher, EventWaiter, PolicyPublisher, SamplingMode,
    StatusSubscriber, TrajectorySample, TrajectorySubscriber, Wake,
};
use tt4_shared::rollout::TrajectoryView;
use tt4_shared::run::RunDir;
use tt4_shared::state::{NODES, VEL_OFFSET};
use tt4_shared::supervision::supervisor_gone;

/// One slot of the iteration's sample table.
enum Slot {
    Empty,
    Valid(TrajectorySample),
    Rejected,
}

/// What the learner appends to `metrics.jsonl` each iteration.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct MetricsLine {
    pub iteration: usize,
    pub wall_s: f64,
    pub iteration_s: f64,
    pub sampling_s: f64,
    pub learner_s: f64,
    /// Control steps simulated so far in the run.
    pub env_steps: u64,
    pub rollouts_rejected: usize,
    pub worker_restarts: usize,
    /// Mean CoM travel along the heading over one rollout of T steps (m), from the samples.
    pub mean_sample_distance_m: f64,
    pub report: serde_json::Value,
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

fn read_restarts(run_dir: &RunDir) -> usize {
    std::fs::read_to_string(run_dir.restarts())
        .ok()
        .and_then(|t| serde_json::from_str::<Vec<serde_json::Value>>(&t).ok())
        .map_or(0, |v| v.len())
}

/// Runs the learner of the run in `run_dir`; with `resume`, continues from its checkpoint.
pub fn run(run_dir: &RunDir, resume: bool, iteration_timeout: Duration) -> Result<()> {
    let spec = run_dir.read_spec().map_err(anyhow::Error::msg)?;
    let config = TrainConfig::from_toml_file(run_dir.config())?;
    let mut mdgps = if resume && run_dir.checkpoint().exists() {
        let m = Mdgps::load(&run_dir.checkpoint(), &config)
            .with_context(|| format!("{}: cannot resume", run_dir.checkpoint().display()))?;
        info!(iteration = m.iteration(), "resumed from checkpoint");
        m
    } else {
        Mdgps::new(&config)?
    };
    let (conditions, samples, horizon) = (
        spec.conditions.len(),
        spec.samples_per_condition,
        spec.horizon,
    );
    let domain = spec.domain()?;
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
    let waiter = EventWaiter::new(&domain)?;
    let started = Instant::now();
    let mut env_steps = (mdgps.iteration() * conditions * samples * horizon) as u64;
    // Sequence numbers must grow across resumes too: start from the wall clock.
    let mut seq = tt4_shared::ipc::now_unix_ns();
    let metrics_path = run_dir.metrics();
    while mdgps.iteration() < config.iterations {
        let t_iter = Instant::now();
        let k = mdgps.iteration();
        let plan = mdgps.sampling_plan();
        // After iteration 0 workers need the policy in either mode: the warm-up of "continue"
        // conditions runs it.
        if plan.on_policy || k > 0 {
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
        // Sample: the first round, then replacement rounds for conditions left short of valid
        // rollouts (`Mdgps::short_conditions`), each asking for N more sample indices.
        let mut slots: Vec<Vec<Slot>> = (0..conditions).map(|_| Vec::new()).collect();
        let mut short: Vec<usize> = (0..conditions).collect();
        let (mut rejected, mut rounds) = (0, 0);
        while !short.is_empty() {
            if rounds == SAMPLING_ROUNDS {
                bail!(
                    "iteration {k}: conditions {short:?} have fewer than {} valid rollouts after \
                     {SAMPLING_ROUNDS} sampling rounds of {samples}",
                    mdgps.min_valid_samples()
                );
            }
            if rounds > 0 {
                warn!(iteration = k, conditions = ?short, round = rounds, "replacement rollouts");
            }
            let first = rounds * samples;
            seq += 1;
            let mut cmd =
                Command::start_iteration(seq, k as u32, plan.policy_version, mode, samples as u32)
                    .with_first_sample(first as u32);
            for &m in &short {
                slots[m].resize_with(first + samples, || Slot::Empty);
                for w in tt4_shared::assignment::owners(m, spec.workers, conditions) {
                    cmd.assign(w, m)?;
                }
            }
            commands.send(&cmd)?;
            let expected = short.len() * samples;
            let deadline = Instant::now() + iteration_timeout;
            let mut filled = 0;
            while filled < expected {
                match waiter.wait(&[&trajectories, &status], Duration::from_millis(500))? {
                    Wake::Stop => {
                        info!("stopping on signal");
                        return Ok(());
                    }
                    Wake::TimedOut | Wake::Events(_) => {}
                }
                if supervisor_gone() {
                    bail!("the supervisor is gone: stopping");
                }
                while let Some(sample) = trajectories.receive()? {
                    let h = *sample.header();
                    let (m, s) = (h.condition as usize, h.sample as usize);
                    if h.run_id != spec.run_id
                        || h.iteration as usize != k
                        || m >= conditions
                        || s >= slots[m].len()
                    {
                        continue;
                    }
                    if !matches!(slots[m][s], Slot::Empty) {
                        continue; // a restarted worker re-sent what its predecessor delivered
                    }
                    slots[m][s] = if h.is_valid() && sample.all_finite() {
                        Slot::Valid(sample)
                    } else {
                        rejected += 1;
                        warn!(
                            condition = m,
                            sample = s,
                            reason = h.reason,
                            "rollout rejected"
                        );
                        Slot::Rejected
                    };
                    filled += 1;
                }
                while status.receive()?.is_some() {}
                // Late joiners (restarted workers) get the current command, policy and controllers.
                commands.update_connections()?;
                policies.update_connections()?;
                controllers.update_connections()?;
                if Instant::now() > deadline {
                    bail!(
                        "iteration {k}: only {filled} of {expected} rollouts of round {rounds} \
                         arrived within {iteration_timeout:?}"
                    );
                }
            }
            env_steps += (expected * horizon) as u64;
            rounds += 1;
            let valid: Vec<usize> = slots
                .iter()
                .map(|row| row.iter().filter(|s| matches!(s, Slot::Valid(_))).count())
                .collect();
            short = mdgps.short_conditions(&valid);
        }
        let sampling_s = t_iter.elapsed().as_secs_f64();
        let views: Vec<Vec<&dyn TrajectoryView>> = slots
            .iter()
            .map(|row| {
                row.iter()
                    .filter_map(|s| match s {
                        Slot::Valid(t) => Some(t as &dyn TrajectoryView),
                        _ => None,
                    })
                    .collect()
            })
            .collect();
        let period = spec.sim.sim.control_period_s;
        let dists: Vec<f64> = views
            .iter()
            .flatten()
            .map(|t| sample_distance(t.x(), horizon, period))
            .collect();
        let mean_distance = dists.iter().sum::<f64>() / dists.len().max(1) as f64;
        let t_learn = Instant::now();
        let report = mdgps.iterate(&views, rejected)?;
        drop(views);
        drop(slots);
        mdgps.save(&run_dir.checkpoint())?;
        mdgps.policy().save(run_dir.policy())?;
        let line = MetricsLine {
            iteration: k,
            wall_s: started.elapsed().as_secs_f64(),
            iteration_s: t_iter.elapsed().as_secs_f64(),
            sampling_s,
            learner_s: t_learn.elapsed().as_secs_f64(),
            env_steps,
            rollouts_rejected: rejected,
            worker_restarts: read_restarts(run_dir),
            mean_sample_distance_m: mean_distance,
            report: serde_json::to_value(&report)?,
        };
        let text = serde_json::to_string(&line)?;
        let mut f = std::fs::File::options()
            .create(true)
            .append(true)
            .open(&metrics_path)
            .with_context(|| format!("{}: cannot append", metrics_path.display()))?;
        writeln!(f, "{text}")?;
        f.sync_data()?;
        // The supervisor reads stdout; if it died the pipe is broken, and println! would panic.
        let mut stdout = std::io::stdout().lock();
        writeln!(stdout, "{text}")
            .and_then(|()| stdout.flush())
            .context("reporting to the supervisor (gone?) on stdout")?;
    }
    seq += 1;
    commands.send(&Command::shutdown(seq))?;
    info!("training done");
    Ok(())
}
