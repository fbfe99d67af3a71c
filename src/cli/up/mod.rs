//! `up`: the training cluster. Checks every input ([`inputs`]), prepares the run directory,
//! starts the learner and the workers under the supervisor, shows progress, and evaluates the
//! result. Ctrl-C or SIGTERM stops any phase, non-zero ([`crate::interrupt`]).

mod inputs;

use crate::interrupt;
use crate::results;
use crate::run_lock::RunLock;
use crate::supervisor::release_shared_memory;
use crate::supervisor::training::TrainingRun;
use anyhow::{Context, Result, bail};
use clap::Args;
use inputs::{Plan, check_checkpoint, resolve, resolve_config};
use std::path::PathBuf;
use std::time::Instant;
use tracing::warn;
use tt4_shared::run::RunDir;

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
    /// The robot, from a description file (`robots/tt4.toml`, `robots/tt4-hardware.toml`;
    /// docs/robots.md): its parameters replace `[sim.robot]`.
    #[arg(long, conflicts_with = "resume")]
    robot: Option<PathBuf>,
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

/// Wires the run's processes from the plan and the flags, and hands them to the supervisor.
fn train(plan: &Plan, args: &UpArgs, lock: &RunLock) -> Result<()> {
    let (run_dir, manifest) = (&plan.run_dir, &plan.manifest);
    let mut learner_extra = vec![
        "--iteration-timeout-s".to_string(),
        args.iteration_timeout_s.to_string(),
    ];
    if let Some(n) = args.wait_for_workers {
        learner_extra.extend(["--wait-for-workers".into(), n.to_string()]);
    }
    let gateway = plan.gateway.as_ref().map(|(robot, key)| {
        if plan.calibration.is_none() {
            // The robot's cable offsets turn it (docs/results/sim-to-real.md).
            warn!(
                "driving the robot uncalibrated: calibrate it once (docs/robot-protocol.md, \
                 `gateway --controller rest`, `tt4-cluster calibrate`) and pass \
                 --gateway-calibration FILE (docs/results/sim-to-real.md, \"Calibrating the \
                 cable offsets\")"
            );
        }
        tt4_hw_gateway::follow::supervised_gateway_args(
            robot,
            run_dir.path(),
            key,
            args.gateway_action_noise,
            plan.calibration.as_deref(),
        )
        .into_iter()
        .map(|a| a.to_string_lossy().into_owned())
        .collect()
    });
    if plan.bridge.is_some() {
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
    TrainingRun {
        run_dir,
        manifest,
        resume: plan.resume,
        learner_extra,
        gateway,
        bridge: plan.bridge.clone(),
    }
    .supervise(lock.fd())
}
