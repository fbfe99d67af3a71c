//! What `up` is asked to do, checked whole before anything starts or is written: the
//! configuration, the run directory, the robot link (`--gateway…`) and the hosts' link
//! (`--listen`, `--link-key`). A refused input leaves no process, no directory and no file.

use super::UpArgs;
use anyhow::{Context, Result, bail};
use std::path::PathBuf;
use tracing::warn;
use tt4_hw_gateway::auth::KeySource;
use tt4_shared::config::TrainConfig;
use tt4_shared::params::TerrainKind;
use tt4_shared::robot::RobotDescription;
use tt4_shared::run::{RunDir, RunManifest};
use tt4_shared::sim::statics::Statics;

/// `--gateway`: the robot's URL and the link's key (its path made absolute).
pub(super) type RobotLink = (String, KeySource);

/// Everything `up` starts, resolved and checked.
pub(super) struct Plan {
    pub run_dir: RunDir,
    pub manifest: RunManifest,
    pub resume: bool,
    pub gateway: Option<RobotLink>,
    /// `--gateway-calibration`, made absolute.
    pub calibration: Option<PathBuf>,
    /// `--listen`: the bridge's arguments.
    pub bridge: Option<Vec<String>>,
}

fn utc_stamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// The embedded defaults, then `--config`, then the flags; validated.
pub(super) fn resolve_config(args: &UpArgs) -> Result<TrainConfig> {
    let mut config = match &args.config {
        Some(p) => TrainConfig::from_toml_file(p)?,
        None => TrainConfig::default(),
    };
    if let Some(i) = args.iterations {
        config.iterations = i;
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    if let Some(a) = &args.algorithm {
        config.algorithm = toml::Value::String(a.clone()).try_into().map_err(|_| {
            let a = tt4_shared::quote::abridge(a);
            anyhow::anyhow!("--algorithm = {a}: known algorithms: mdgps, pigps")
        })?;
    }
    if let Some(t) = &args.terrain {
        config.sim.sim.terrain.kind = t.parse::<TerrainKind>()?;
    }
    if let Some(path) = &args.robot {
        config.sim.robot =
            RobotDescription::tt4_params_from_file(path).map_err(anyhow::Error::msg)?;
    }
    config.validate().context("the resolved configuration")?;
    check_stands(&config, args)?;
    Ok(config)
}

/// A robot that cannot stand is refused before anything starts (docs/robots.md, "A description
/// that cannot stand"): it is settled on every base a condition starts from.
fn check_stands(config: &TrainConfig, args: &UpArgs) -> Result<()> {
    let origin = match (&args.robot, &args.config) {
        (Some(p), _) | (None, Some(p)) => p.display().to_string(),
        (None, None) => "the embedded defaults".into(),
    };
    let mut bases = config.conditions.clone();
    bases.sort_unstable();
    bases.dedup();
    let robot = &config.sim.robot;
    for base in bases {
        let statics = Statics::settled_on(&config.sim, base)?;
        if let Err(why) = statics.stands(&config.sim) {
            bail!(
                "{origin}: the robot cannot stand on base {base} (its cables: \
                 stiffness_n_per_m = {}, pretension_n = {}): {why}",
                robot.cable_stiffness_n_per_m,
                robot.pretension_n
            );
        }
    }
    Ok(())
}

/// The robot link's authentication for `--gateway`: `--gateway-key` (made absolute: the gateway
/// is restarted from the supervisor) or `--gateway-insecure-no-key`.
fn gateway_key(args: &UpArgs) -> Result<KeySource> {
    let key = match &args.gateway_key {
        Some(p) => {
            Some(std::path::absolute(p).with_context(|| format!("--gateway-key {}", p.display()))?)
        }
        None => None,
    };
    KeySource::from_flags(key, args.gateway_insecure_no_key)
        .context("--gateway: give --gateway-key FILE, or --gateway-insecure-no-key on loopback")
}

/// `--gateway…`, checked as the gateway will check it: a missing, unreadable or world-readable
/// key, an observation space the robot does not measure, a bad noise scale or calibration file
/// is refused now, not in a restart loop.
fn check_gateway(
    args: &UpArgs,
    config: &TrainConfig,
) -> Result<(Option<RobotLink>, Option<PathBuf>)> {
    let Some(robot) = &args.gateway else {
        return Ok((None, None));
    };
    let addr = tt4_hw_gateway::gateway::parse_robot_url(robot)?;
    let key = gateway_key(args)?;
    key.resolve(addr)?;
    tt4_hw_gateway::pilot::ObsBuilder::new(config.observation_space().clone()).with_context(
        || {
            format!(
                "--gateway {robot}: the policy's observation space must be one the robot measures"
            )
        },
    )?;
    let noise = args.gateway_action_noise;
    if !(noise.is_finite() && noise >= 0.0) {
        bail!("--gateway-action-noise = {noise}: must be ≥ 0 (units of the policy's σ)");
    }
    let calibration = match &args.gateway_calibration {
        Some(p) => {
            let path = std::path::absolute(p)
                .with_context(|| format!("--gateway-calibration {}", p.display()))?;
            crate::cli::gateway::read_json::<tt4_shared::calibration::Calibration>(&path)?;
            Some(path)
        }
        None => None,
    };
    Ok((Some((robot.clone(), key)), calibration))
}

/// The bridge's arguments for `--listen`: the endpoint parsed and the key read now (made
/// absolute: the bridge may be restarted). A listener beyond loopback without a key is allowed
/// (a trusted cluster network) but warned about: whoever reaches the port can feed the run.
fn check_listen(args: &UpArgs, run_dir: &RunDir) -> Result<Option<Vec<String>>> {
    let Some(listen) = &args.listen else {
        return Ok(None);
    };
    listen
        .parse::<zenoh::config::EndPoint>()
        .map_err(|e| anyhow::anyhow!("--listen {listen}: not a Zenoh endpoint: {e}"))?;
    if let Some(n) = args.wait_for_workers
        && !(1..=64).contains(&n)
    {
        bail!("--wait-for-workers = {n}: must be between 1 and 64");
    }
    let mut v = vec![
        "bridge".to_string(),
        "--run-dir".into(),
        run_dir.path().display().to_string(),
        "--listen".into(),
        listen.clone(),
    ];
    match &args.link_key {
        Some(p) => {
            tt4_hw_gateway::auth::load_keys(p).context("--link-key")?;
            let p =
                std::path::absolute(p).with_context(|| format!("--link-key {}", p.display()))?;
            v.extend(["--link-key".into(), p.display().to_string()]);
        }
        None if !crate::net::is_loopback(listen) => warn!(
            %listen,
            "listening beyond loopback without --link-key: any host that reaches this port can \
             join the run and send it trajectories"
        ),
        None => {}
    }
    Ok(Some(v))
}

/// Checks every input and resolves the run: its directory, manifest and the processes beside
/// the learner and the workers. Reads files; writes and starts nothing.
pub(super) fn resolve(args: &UpArgs) -> Result<Plan> {
    if args.workers == 0 || args.workers > 64 {
        bail!("--workers = {}: must be between 1 and 64", args.workers);
    }
    if !(args.eval_seconds.is_finite() && args.eval_seconds > 0.0) {
        bail!(
            "--eval-seconds = {}: must be a number > 0",
            args.eval_seconds
        );
    }
    if args.iteration_timeout_s == 0 {
        bail!("--iteration-timeout-s = 0: must be at least 1");
    }
    let (run_dir, manifest, resume) = match &args.resume {
        Some(dir) => {
            let run_dir = RunDir::new(dir);
            let mut manifest = run_dir.read_manifest().map_err(anyhow::Error::msg)?;
            manifest.workers = args.workers;
            (run_dir, manifest, true)
        }
        None => {
            let config = resolve_config(args)?;
            let run_dir = RunDir::new(
                args.run_dir
                    .clone()
                    .unwrap_or_else(|| PathBuf::from("runs").join(utc_stamp())),
            );
            refuse_non_empty(&run_dir)?;
            let run_id = tt4_shared::ipc::now_unix_ns() ^ u64::from(std::process::id()) << 32;
            let domain = tt4_shared::ipc::RunDomain::from_run_id(run_id);
            let manifest = RunManifest {
                run_id,
                ipc_prefix: domain.prefix().to_string(),
                workers: args.workers,
                first_worker_id: 0,
                config,
            };
            (run_dir, manifest, false)
        }
    };
    let (gateway, calibration) = check_gateway(args, &manifest.config)?;
    let bridge = check_listen(args, &run_dir)?;
    Ok(Plan {
        run_dir,
        manifest,
        resume,
        gateway,
        calibration,
        bridge,
    })
}

/// A new run starts in a missing or empty directory only: writing into another would overwrite
/// its manifest and policy and append to its metrics.
fn refuse_non_empty(run_dir: &RunDir) -> Result<()> {
    let dir = run_dir.path().display();
    let mut entries = match std::fs::read_dir(run_dir.path()) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => bail!("{dir}: cannot read the run directory: {e}"),
    };
    if entries.next().is_none() {
        return Ok(());
    }
    if run_dir.manifest().exists() {
        bail!("{dir}: already holds a run; use --resume {dir} or another --run-dir");
    }
    bail!("{dir}: not empty; a new run needs a missing or empty --run-dir");
}

/// Loads the run's checkpoint, if it has one, as the learner will: a damaged or lying checkpoint
/// is refused here, naming the file, before any process starts (and without the advice to
/// `--resume`, which would only fail again).
pub(super) fn check_checkpoint(run_dir: &RunDir, config: &TrainConfig) -> Result<()> {
    let dir = run_dir.checkpoint();
    if !tt4_learner::mdgps::Mdgps::has_checkpoint(&dir) {
        return Ok(());
    }
    tt4_learner::mdgps::Mdgps::load(&dir, config).with_context(|| {
        format!(
            "{}: cannot resume from this checkpoint; restore it, or start a new run in another \
             --run-dir",
            dir.display()
        )
    })?;
    Ok(())
}
