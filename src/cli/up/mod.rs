//! `up`: the training cluster. Checks every input ([`inputs`]), prepares the run directory,
//! starts the learner and the workers under the supervisor, shows progress, and evaluates the
//! result. Ctrl-C or SIGTERM stops any phase, non-zero ([`crate::interrupt`]).

mod inputs;

use crate::interrupt;
use crate::results;
use crate::run_lock::RunLock;
use crate::supervisor::{self, Event, Role, Supervisor};
use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use inputs::{Plan, check_checkpoint, resolve, resolve_config};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tracing::{info, warn};
use tt4_hw_gateway::auth::KeySource;
use tt4_learner::metrics::MetricsLine;
use tt4_shared::run::{RunDir, RunManifest};

#[derive(Args)]
pub struct UpArgs {
    /// Worker processes.
    #[arg(long, default_value_t = 6)]
    workers: usize,
    /// Training configuration overrides (TOML) over the embedded defaults (`up --print-config`
    /// prints them; docs/RESULTS.md says where they depart from the paper and why).
    #[arg(long)]
    config: Option<PathBuf>,
    /// GPS iterations (`iterations`; default 15).
    #[arg(long)]
    iterations: Option<usize>,
    /// Where the run writes everything (default: `runs/<UTC time>`).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Continue the run in DIR from its last checkpoint.
    #[arg(long, conflicts_with_all = ["config", "run_dir"])]
    resume: Option<PathBuf>,
    /// The run seed every random draw derives from (`seed`; default 1).
    #[arg(long)]
    seed: Option<u64>,
    /// mdgps or pigps.
    #[arg(long)]
    algorithm: Option<String>,
    /// flat, rough, steps, rubble or slope (`[sim.sim.terrain] kind`).
    #[arg(long)]
    terrain: Option<String>,
    /// Also run the hardware gateway, following this run's policy: udp://HOST:PORT.
    #[arg(long)]
    gateway: Option<String>,
    /// --gateway: the robot link's pre-shared key file (`tt4-cluster keygen FILE`).
    #[arg(long, requires = "gateway", conflicts_with = "gateway_insecure_no_key")]
    gateway_key: Option<PathBuf>,
    /// --gateway: run the robot link without authentication (loopback robot address only).
    #[arg(long, requires = "gateway")]
    gateway_insecure_no_key: bool,
    /// --gateway: sample the policy with white noise of this many times its σ at every cycle
    /// (0: its mean), as `gateway --action-noise`.
    #[arg(long, requires = "gateway", default_value_t = tt4_hw_gateway::pilot::DEFAULT_ACTION_NOISE)]
    gateway_action_noise: f64,
    /// --gateway: correct every command by this cable calibration (`tt4-cluster calibrate`).
    #[arg(long, requires = "gateway")]
    gateway_calibration: Option<PathBuf>,
    /// Let workers on other hosts take part (`tt4-cluster join`): listen on this Zenoh
    /// endpoint, e.g. tcp/0.0.0.0:7447. Without it nothing is reachable from outside.
    #[arg(long)]
    listen: Option<String>,
    /// --listen: start sampling once this many workers in all (this host's and joined hosts')
    /// take part; later joins and losses change the next round's workers.
    #[arg(long, requires = "listen")]
    wait_for_workers: Option<usize>,
    /// --listen: authenticate the hosts with this pre-shared key file (`tt4-cluster keygen`).
    #[arg(long, requires = "listen")]
    link_key: Option<PathBuf>,
    /// Skip the final evaluation against the baselines and the certificate.
    #[arg(long)]
    no_eval: bool,
    /// Seconds of the final evaluation rollouts.
    #[arg(long, default_value_t = 60.0)]
    eval_seconds: f64,
    /// Seconds one iteration may take before the learner gives up.
    #[arg(long, default_value_t = 600)]
    iteration_timeout_s: u64,
    /// Print the configuration this command would train with as TOML (the embedded defaults,
    /// then --config, then the flags; with --resume the run's own) and exit.
    #[arg(long)]
    print_config: bool,
}

/// Removes what the run left in shared memory: the resources of nodes that died without
/// cleaning up, what iceoryx2 cannot clean, and its per-prefix node counter, once no node of the
/// run is alive.
pub(crate) fn release_shared_memory(manifest: &RunManifest) {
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

pub fn up(args: UpArgs) -> Result<()> {
    if args.print_config {
        let config = match &args.resume {
            Some(dir) => {
                RunDir::new(dir)
                    .read_manifest()
                    .map_err(anyhow::Error::msg)?
                    .config
            }
            None => resolve_config(&args)?,
        };
        print!("{}", config.to_toml());
        return Ok(());
    }
    interrupt::install()?;
    interrupt::set_phase("while setting up the run");
    let plan = resolve(&args)?;
    let (run_dir, manifest, resume) = (&plan.run_dir, &plan.manifest, plan.resume);
    let config = &manifest.config;
    std::fs::create_dir_all(run_dir.path()).with_context(|| {
        format!(
            "{}: cannot create the run directory",
            run_dir.path().display()
        )
    })?;
    // Before anything is written: a resumed run rewrites run.json (its worker count).
    let lock = RunLock::acquire(run_dir)?;
    if resume {
        check_checkpoint(run_dir, config)?;
    }
    run_dir
        .write_manifest(manifest)
        .with_context(|| format!("{}: cannot write", run_dir.manifest().display()))?;
    // The supervisor's only iceoryx2 use is cleaning up this run.
    manifest.domain()?.make_process_global();
    // What an earlier supervisor of this run left, if it was killed.
    release_shared_memory(manifest);
    eprintln!(
        "tt4-cluster up: {} · {} workers · {} iterations × {} conditions × {} rollouts of {} steps → {}",
        format!("{:?}", config.algorithm).to_lowercase(),
        manifest.workers,
        config.iterations,
        config.conditions.len(),
        config.samples_per_condition,
        config.horizon,
        run_dir.path().display()
    );
    let started = Instant::now();
    let trained = train(&plan, &args, &lock);
    // The supervisor, dropped inside `train`, has stopped every child whatever the outcome.
    release_shared_memory(manifest);
    trained?;
    if interrupt::requested() {
        bail!(
            "interrupted as the training ended; evaluate later with: tt4-cluster up --resume {}",
            run_dir.path().display()
        );
    }
    let train_s = started.elapsed().as_secs_f64();
    if args.no_eval {
        return Ok(());
    }
    // Nothing runs but this process from here: a signal exits at once.
    interrupt::set_phase(format!(
        "during the final evaluation: the trained policy is {}; its results are not written \
         (evaluate again with: tt4-cluster up --resume {})",
        run_dir.policy().display(),
        run_dir.path().display()
    ));
    eprintln!(
        "evaluating the policy, the hand-engineered gait and LQR for {} s from each base…",
        args.eval_seconds
    );
    let summary = results::evaluate_and_write(run_dir, config, args.eval_seconds, train_s)?;
    println!("{summary}");
    Ok(())
}

fn train(plan: &Plan, args: &UpArgs, lock: &RunLock) -> Result<()> {
    let (run_dir, manifest, resume) = (&plan.run_dir, &plan.manifest, plan.resume);
    let (gateway, calibration) = (&plan.gateway, &plan.calibration);
    let gateway_args = |(robot, key): &(String, KeySource)| -> Vec<String> {
        tt4_hw_gateway::follow::supervised_gateway_args(
            robot,
            run_dir.path(),
            key,
            args.gateway_action_noise,
            calibration.as_deref(),
        )
        .into_iter()
        .map(|a| a.to_string_lossy().into_owned())
        .collect()
    };
    let mut sup = Supervisor::new(run_dir.clone(), lock.fd())?;
    interrupt::set_phase("");
    let mut learner_args = supervisor::learner_args(run_dir.path(), resume);
    learner_args.push("--iteration-timeout-s".into());
    learner_args.push(args.iteration_timeout_s.to_string());
    if let Some(n) = args.wait_for_workers {
        learner_args.extend(["--wait-for-workers".into(), n.to_string()]);
    }
    sup.spawn(Role::Learner, &learner_args)?;
    for w in 0..manifest.workers {
        sup.spawn(Role::Worker(w), &supervisor::worker_args(run_dir.path(), w))?;
    }
    if let Some(g) = gateway {
        if calibration.is_none() {
            // The robot's cable offsets turn it; the bar was met calibrated (docs/RESULTS.md).
            tracing::warn!(
                "driving the robot uncalibrated: calibrate it once (docs/robot-protocol.md, \
                 `gateway --controller rest`, `tt4-cluster calibrate`) and pass \
                 --gateway-calibration FILE (docs/RESULTS.md, \"Calibrating the cable offsets\")"
            );
        }
        sup.spawn(Role::Gateway, &gateway_args(g))?;
    }
    let bridge_args = &plan.bridge;
    if let Some(b) = bridge_args {
        sup.spawn(Role::Bridge, b)?;
        let hash = crate::net::handshake::config_hash(&manifest.config);
        eprintln!(
            "listening for other hosts; on each: tt4-cluster join {} --workers N --run-id {:016x} \
             --config-hash {hash}{}",
            args.listen.as_deref().unwrap_or_default(),
            manifest.run_id,
            if args.link_key.is_some() {
                " --link-key FILE"
            } else {
                ""
            }
        );
    }
    let config = &manifest.config;
    let rollout_s = config.horizon as f64 * config.sim.sim.control_period_s;
    let bar = ProgressBar::new(config.iterations as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .expect("valid template"),
    );
    let max_restarts = 4 * manifest.workers + 8;
    let mut gateway_failures = 0u32;
    loop {
        match sup.next_event() {
            Event::LearnerLine(line) => {
                let Ok(m) = serde_json::from_str::<MetricsLine>(&line) else {
                    continue;
                };
                let (it, cost) = (m.iteration as u64, m.report.mean_cost);
                let text = format!(
                    "iteration {it:>3}: cost {cost:>9.3} · {:>6.3} m per {rollout_s:.0}-s rollout · {:.1} s · rejected {} · restarts {}",
                    m.mean_sample_distance_m, m.iteration_s, m.rollouts_rejected, m.worker_restarts
                );
                bar.set_position(it + 1);
                bar.set_message(format!("cost {cost:.3}"));
                bar.suspend(|| eprintln!("{text}"));
            }
            Event::Exited {
                role: Role::Learner,
                status,
                ..
            } => {
                sup.exited(Role::Learner);
                bar.finish_and_clear();
                if status.success() {
                    // The gateway follows the run until it ends; the workers leave on the
                    // learner's shutdown command.
                    sup.terminate(Role::Gateway);
                    sup.terminate(Role::Bridge);
                    if !sup.wait_all(Duration::from_secs(10)) {
                        if !interrupt::requested() {
                            warn!("workers did not leave after shutdown; stopping them");
                        }
                        sup.stop_all(Duration::from_secs(3));
                    }
                    return Ok(());
                }
                sup.stop_all(Duration::from_secs(3));
                let log = run_dir.logs().join("learner.log");
                // Its own last words, when it left any (a kill -9 leaves none).
                let why = std::fs::read_to_string(&log)
                    .ok()
                    .and_then(|t| {
                        t.lines()
                            .rev()
                            .find(|l| l.starts_with("error:"))
                            .map(String::from)
                    })
                    .map_or(String::new(), |l| format!(": {}", &l["error: ".len()..]));
                // A checkpoint that would not load: resuming again would fail the same way.
                let unloadable = i32::from(tt4_learner::process::EXIT_CHECKPOINT_UNLOADABLE);
                if status.code() == Some(unloadable) {
                    bail!(
                        "the learner died ({}){why}; see {}; the checkpoint cannot be resumed \
                         from: restore it, or start a new run in another --run-dir",
                        supervisor::describe(&status),
                        log.display()
                    );
                }
                bail!(
                    "the learner died ({}){why}; see {}; continue with: tt4-cluster up --resume {}",
                    supervisor::describe(&status),
                    log.display(),
                    run_dir.path().display()
                );
            }
            Event::Exited { role, status, .. } if status.success() => {
                // A clean exit: the learner's shutdown reached this worker before the learner's
                // own exit reached us. Not a crash.
                sup.exited(role);
            }
            Event::Exited {
                role: Role::Gateway,
                pid,
                status,
            } if gateway_failures >= 3 => {
                sup.exited(Role::Gateway);
                let why = supervisor::describe(&status);
                bar.suspend(|| {
                    eprintln!("gateway (pid {pid}) died again: {why}; training goes on without it (see logs/gateway.log)")
                });
            }
            Event::Exited { role, pid, status } => {
                sup.exited(role);
                if role == Role::Gateway {
                    gateway_failures += 1;
                    // Back off: a robot link that fails at once should not spin.
                    std::thread::sleep(Duration::from_millis(500 << gateway_failures));
                }
                let why = supervisor::describe(&status);
                bar.suspend(|| eprintln!("{role} (pid {pid}) died: {why}; restarting it"));
                sup.record_restart(role, pid, why)?;
                supervisor::check_restart_budget(sup.restarts.len(), max_restarts)?;
                let args = match (role, gateway, bridge_args) {
                    (Role::Worker(w), _, _) => supervisor::worker_args(run_dir.path(), w),
                    (Role::Gateway, Some(g), _) => gateway_args(g),
                    (Role::Bridge, _, Some(b)) => b.clone(),
                    _ => continue,
                };
                sup.spawn(role, &args)?;
            }
            Event::LinkLost(_) => {}
            Event::Signal => {
                bar.finish_and_clear();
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
