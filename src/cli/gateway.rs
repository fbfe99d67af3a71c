//! `gateway` (the link to the TT-4, or its emulator), `emulate-robot` (the simulator behind
//! the robot protocol, `docs/robot-protocol.md`) and `keygen` (the link's pre-shared key).

use super::policy_file::{self, PolicyFileArgs};
use anyhow::{Context, Result, bail};
use clap::{ArgGroup, Args};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tt4_hw_gateway::auth::{self, KeySource};
use tt4_hw_gateway::calibrate::{CalibratedPilot, REST_CYCLES, RestPilot, add_face};
use tt4_hw_gateway::emulator::{Emulator, EmulatorConfig, RobotFile};
use tt4_hw_gateway::faults::FaultConfig;
use tt4_hw_gateway::follow::{self, DEFAULT_HORIZON};
use tt4_hw_gateway::gateway::{self, CycleHook, Gateway, GatewayConfig, parse_robot_url};
use tt4_hw_gateway::hand::SensorHand;
use tt4_hw_gateway::pilot::{DEFAULT_ACTION_NOISE, Pilot, PolicyPilot};
use tt4_hw_gateway::safety::RateLimitedPilot;
use tt4_hw_gateway::signal::StopSignal;
use tt4_shared::calibration::{Calibration, StaticReadings};
use tt4_shared::controller::rate::TargetRate;
use tt4_shared::evaluation::Deployment;
use tt4_shared::params::SimConfig;
use tt4_shared::run::write_atomic;

/// The link's authentication: exactly one of the two flags.
#[derive(Args, Clone, Debug)]
#[command(group(ArgGroup::new("link_auth").required(true).args(["key", "insecure_no_key"])))]
pub struct KeyArgs {
    /// The pre-shared key file of the robot link (`tt4-cluster keygen FILE`; mode 600).
    #[arg(long)]
    pub key: Option<PathBuf>,
    /// Run the link without authentication: only with a loopback robot address (tests).
    #[arg(long)]
    pub insecure_no_key: bool,
}

impl KeyArgs {
    pub fn source(&self) -> Result<KeySource> {
        KeySource::from_flags(self.key.clone(), self.insecure_no_key)
    }
}

#[derive(Args)]
pub struct KeygenArgs {
    /// Where to write the key; an existing file is never overwritten.
    file: PathBuf,
}

#[derive(Args)]
#[command(group(ArgGroup::new("pilot").required(true).args(["policy", "follow", "controller"])))]
pub struct GatewayArgs {
    /// The robot, udp://HOST:PORT.
    #[arg(long)]
    robot: String,
    #[command(flatten)]
    auth: KeyArgs,
    /// Local address to bind (default: port 0 on loopback for a loopback robot, else on all).
    #[arg(long)]
    bind: Option<SocketAddr>,
    /// A saved global policy (safetensors); the robot's window and control period come from its
    /// robot profile (`--config` may not contradict them).
    #[arg(long)]
    policy: Option<PathBuf>,
    #[command(flatten)]
    policy_file: PolicyFileArgs,
    /// Follow the cluster run in this directory (its run.json) over iceoryx2.
    #[arg(long)]
    follow: Option<PathBuf>,
    /// --policy, --follow: sample the policy's actions, adding white noise of this many times
    /// its σ to its mean at every cycle (0: the mean). `study robustness --action-noise`
    /// measures it (the default: `tt4_hw_gateway::pilot::DEFAULT_ACTION_NOISE`).
    #[arg(long, default_value_t = DEFAULT_ACTION_NOISE, conflicts_with = "controller")]
    action_noise: f64,
    /// Seed of the --action-noise stream.
    #[arg(long, default_value_t = 0, conflicts_with = "controller")]
    noise_seed: u64,
    /// A built-in controller: hand (the punctuated-rolling gait from sensor frames), or rest
    /// (every motor at the nominal rest length; with --face and --readings, one face of the
    /// cable calibration, `tt4-cluster calibrate`).
    #[arg(long)]
    controller: Option<String>,
    /// --controller rest: the closed face the robot was put on.
    #[arg(long)]
    face: Option<usize>,
    /// --controller rest: the calibration readings file this face's reading is added to
    /// (created if absent; an earlier reading of the face is replaced).
    #[arg(long)]
    readings: Option<PathBuf>,
    /// --policy: limit how fast its targets move, as a share of the motor speed (0: no limit),
    /// instead of the policy's own `deployment.target_speed_share`, which its certificate was
    /// measured under.
    #[arg(long, requires = "policy")]
    target_speed_share: Option<f64>,
    /// Correct every command by this cable calibration (`tt4-cluster calibrate --out`).
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Control period (ms); default: the simulator's control period (100 ms, 10 Hz).
    #[arg(long)]
    period_ms: Option<f64>,
    /// RELAX after this many cycles in a row without a valid sensor frame.
    #[arg(long, default_value_t = 3)]
    relax_after: u32,
    /// --follow: control cycles per published trajectory.
    #[arg(long, default_value_t = DEFAULT_HORIZON)]
    horizon: usize,
    /// Stop after this many cycles (default: until Ctrl-C).
    #[arg(long)]
    cycles: Option<u64>,
    /// Robot parameters (`[sim.robot]`: rest-length window, motor speed; `[sim.sim]`: control
    /// period), in the layout of `up --config`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the final report as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct EmulateArgs {
    /// Address to listen on, e.g. 127.0.0.1:9000.
    #[arg(long)]
    listen: SocketAddr,
    #[command(flatten)]
    auth: KeyArgs,
    /// One-way delay of every datagram, both ways (ms).
    #[arg(long, default_value_t = 0.0)]
    latency_ms: f64,
    /// Probability that a datagram is lost, each way.
    #[arg(long, default_value_t = 0.0)]
    drop: f64,
    /// Motor speeds spread uniformly in [1 − S, 1 + S] times nominal
    /// (`randomization.motor_spread`; overrides the file's).
    #[arg(long, default_value_t = 0.0)]
    motor_spread: f64,
    /// Cable rest lengths off their encoders by up to ± A · nominal (`randomization.asymmetry`;
    /// overrides the file's).
    #[arg(long, default_value_t = 0.0)]
    asymmetry: f64,
    /// Seed of the robot's draw and of the losses.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Closed base face to start on (0, 2, 5, 7, 8, 10, 13, 15).
    #[arg(long, default_value_t = 0)]
    base: usize,
    /// Wall time of one cycle (ms); default: the control period (real time).
    #[arg(long)]
    period_ms: Option<f64>,
    /// Stop after this much robot time (s; default: until Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
    /// The emulated robot, in the training config's tables: `[sim.robot]`, `[sim.sim]`,
    /// `[sim.sim.terrain]` overrides and `[randomization]` (or `[perturbation]`) ranges it is
    /// drawn from: masses, friction, stiffness, damping, offsets, motors, sensors, delay.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Emulate the robot this policy was trained for (its robot profile: window, control
    /// period, parameters); `--config` goes on top and may not contradict it.
    #[arg(long)]
    robot_of: Option<PathBuf>,
    #[command(flatten)]
    policy_file: PolicyFileArgs,
    #[arg(long)]
    json: bool,
}

fn period(ms: Option<f64>, control_period_s: f64) -> Result<Duration> {
    let s = ms.map_or(control_period_s, |ms| ms / 1e3);
    if !(s.is_finite() && s > 0.0 && s <= 10.0) {
        bail!("--period-ms = {}: must be in (0, 10000]", s * 1e3);
    }
    Ok(Duration::from_secs_f64(s))
}

pub fn gateway(a: GatewayArgs) -> Result<()> {
    let policy = a
        .policy
        .as_deref()
        .map(|p| a.policy_file.load(p))
        .transpose()?;
    let sim = match (&policy, &a.policy) {
        (Some(policy), Some(path)) => {
            let sim = policy_file::sim_for_policy(policy, path, a.config.as_deref())?;
            policy_file::announce(policy, path);
            sim
        }
        _ => super::sim_config(a.config.as_deref(), None, None)?,
    };
    // The robot's own bound, tighter than the simulator's: the rate limit derives from it.
    tt4_hw_gateway::safety::check_motor_speed(sim.robot.motor_speed_m_per_s).map_err(|e| {
        let file = a
            .config
            .as_ref()
            .map_or("the default configuration".into(), |p| {
                p.display().to_string()
            });
        anyhow::anyhow!("{file}: sim.{e}")
    })?;
    let robot = parse_robot_url(&a.robot)?;
    let auth = a.auth.source()?.resolve(robot)?;
    let mut config = GatewayConfig::new(robot, &sim, auth);
    if let Some(bind) = a.bind {
        config.bind = bind;
    }
    config.period = period(a.period_ms, sim.sim.control_period_s)?;
    config.max_age = 2 * config.period;
    config.relax_after = a.relax_after;
    let calibration: Option<Calibration> = a.calibration.as_deref().map(read_json).transpose()?;
    let (stop, _) = StopSignal::with_termination().map_err(anyhow::Error::msg)?;
    if let Some(run_dir) = &a.follow {
        // The robot in the loop of training runs the policy as training samples it: unlimited.
        let deployment = Deployment {
            action_noise: a.action_noise,
            calibration,
            target_rate: None,
        };
        let r = follow::follow(
            config,
            run_dir,
            a.horizon,
            deployment,
            a.noise_seed,
            &stop,
            a.cycles,
        )
        .with_context(|| format!("--action-noise {}", a.action_noise))?;
        return if a.json {
            super::print_json(&r)
        } else {
            print_gateway(&r.gateway);
            println!(
                "policies received {}, trajectories published {}, rows dropped {}",
                r.policies_received, r.trajectories_sent, r.rows_dropped
            );
            Ok(())
        };
    }
    // A policy runs under its deployment's target limit; the built-in controllers unlimited.
    let (pilot, rate): (Box<dyn Pilot>, _) = match (policy, a.controller.as_deref()) {
        (Some(policy), _) => {
            let deployment = policy_file::deployment_for_policy(&policy, a.target_speed_share)?;
            eprintln!("policy: {}", deployment.describe());
            let pilot = PolicyPilot::with_noise(policy, a.action_noise, a.noise_seed)
                .with_context(|| format!("--action-noise {}", a.action_noise))?;
            (Box::new(pilot), TargetRate::of(&deployment, &sim))
        }
        (None, Some("hand")) => (
            Box::new(SensorHand::new(&sim, sim.sim.control_period_s)),
            None,
        ),
        (None, Some("rest")) if a.calibration.is_some() => {
            bail!("--controller rest reads the uncorrected robot: drop --calibration")
        }
        (None, Some("rest")) => return read_rest(&a, &sim, config, &stop),
        (None, Some(other)) => bail!("unknown controller {other:?}; known: hand, rest"),
        (None, None) => unreachable!("clap requires one pilot"),
    };
    let pilot = RateLimitedPilot::wrap(CalibratedPilot::wrap(pilot, calibration), rate);
    let mut gw = Gateway::new(config, pilot)?;
    tracing::info!(robot = %robot, local = %gw.local_addr()?, "gateway running; Ctrl-C RELAXes the robot and exits");
    let r = gateway::run(&mut gw, &stop, None::<&mut dyn CycleHook>, a.cycles)?;
    if a.json {
        super::print_json(&r)
    } else {
        print_gateway(&r);
        Ok(())
    }
}

/// A JSON file as `T`, or an error naming the file.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a valid file", path.display()))
}

/// `--controller rest`: hold the motors for [`REST_CYCLES`] cycles and add the face's reading to
/// `--readings`.
fn read_rest(
    a: &GatewayArgs,
    sim: &SimConfig,
    config: GatewayConfig,
    stop: &StopSignal,
) -> Result<()> {
    let (Some(face), Some(path)) = (a.face, &a.readings) else {
        bail!("--controller rest: give --face F and --readings FILE");
    };
    let command_m = sim.robot.nominal_rest_length_m();
    let mut readings = if path.exists() {
        read_json::<StaticReadings>(path)?
    } else {
        StaticReadings::new(command_m)
    };
    if readings.command_m != command_m {
        bail!(
            "{}: command_m = {}, but this robot's nominal rest length is {command_m} m",
            path.display(),
            readings.command_m
        );
    }
    let (pilot, frames) = RestPilot::new(command_m)?;
    let mut gw = Gateway::new(config, Box::new(pilot))?;
    let r = gateway::run(&mut gw, stop, None::<&mut dyn CycleHook>, Some(REST_CYCLES))?;
    let frames = frames.lock().expect("rest frames").clone();
    let rests = add_face(&mut readings, sim, face, &frames).with_context(|| {
        format!(
            "after {} cycles, {} commands",
            r.stats.cycles, r.stats.commands
        )
    })?;
    if rests != face {
        bail!(
            "put on face {face}, the robot rests on face {rests}: nothing written; put it back and \
             read again"
        );
    }
    let json = serde_json::to_string_pretty(&readings)?;
    write_atomic(path, json.as_bytes())
        .with_context(|| format!("{}: cannot write", path.display()))?;
    println!(
        "face {face}: {} of {} faces read into {}",
        readings.faces.len(),
        tt4_shared::geometry::CLOSED_FACES.len(),
        path.display()
    );
    Ok(())
}

fn print_gateway(r: &gateway::GatewayReport) {
    let s = &r.stats;
    println!(
        "{} on {} ({}, link auth {}): {} cycles, {} commands, {} holds, {} RELAX, link up {}×, lost {}×",
        r.pilot,
        r.robot,
        r.obs_space,
        r.auth,
        s.cycles,
        s.commands,
        s.holds,
        s.relax,
        s.link_up,
        s.link_lost
    );
    let l = &r.link;
    println!(
        "frames accepted {} (robot sessions {}), dropped {} (foreign {}, malformed {}, bad CRC {}, wrong version {}, unauthenticated {}, wrong session {}, replayed {}, stale {})",
        l.accepted,
        l.sessions,
        l.dropped(),
        l.foreign,
        l.decode.malformed,
        l.decode.bad_crc,
        l.decode.wrong_version,
        l.decode.unauthenticated,
        l.wrong_session,
        l.replayed,
        l.stale
    );
    let c = &r.cycle_latency;
    println!(
        "cycle latency (frame received → command sent): p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        c.p50_us, c.p99_us, c.max_us
    );
}

pub fn emulate_robot(a: EmulateArgs) -> Result<()> {
    let robot = match (&a.robot_of, &a.config) {
        (Some(policy_path), config) => {
            let policy = a.policy_file.load(policy_path)?;
            let Some(profile) = &policy.profile else {
                bail!(
                    "--robot-of {}: the policy carries no robot profile; give the robot with \
                     --config",
                    policy_path.display()
                );
            };
            let robot = match config {
                Some(path) => RobotFile::from_toml_file_over(path, &profile.sim)?,
                None => RobotFile {
                    sim: profile.sim.clone(),
                    ..RobotFile::default()
                },
            };
            if let Some(path) = config {
                let contradictions = profile.contradictions(&robot.sim);
                policy_file::refuse_contradictions(&contradictions, path, policy_path, profile)?;
            }
            robot
        }
        (None, Some(path)) => RobotFile::from_toml_file(path)?,
        (None, None) => RobotFile::default(),
    };
    let sim = robot.sim;
    eprintln!(
        "emulated TT-4: rest lengths {}–{} m at {} Hz",
        sim.robot.rest_length_min_m,
        sim.robot.rest_length_max_m,
        1.0 / sim.sim.control_period_s
    );
    let control = sim.sim.control_period_s;
    let max_cycles = match a.seconds {
        Some(s) if s.is_finite() && s > 0.0 => Some((s / control).round() as u64),
        Some(s) => bail!("--seconds = {s}: must be a number > 0"),
        None => None,
    };
    let auth = a.auth.source()?.resolve(a.listen)?;
    let mut emulator = Emulator::bind(EmulatorConfig {
        auth,
        listen: a.listen,
        period: period(a.period_ms, control)?,
        base: a.base,
        faults: FaultConfig {
            latency_ms: a.latency_ms,
            drop: a.drop,
            motor_spread: a.motor_spread,
            asymmetry: a.asymmetry,
            seed: a.seed,
        },
        sim,
        randomization: robot.randomization,
        max_cycles,
    })?;
    let (stop, _) = StopSignal::with_termination().map_err(anyhow::Error::msg)?;
    tracing::info!(listen = %emulator.local_addr()?, auth = ?a.auth.source()?, "emulated TT-4 running; Ctrl-C stops it");
    let r = emulator.run(&stop)?;
    if a.json {
        return super::print_json(&r);
    }
    println!(
        "{} cycles ({:.1} s): {:.3} m along the heading, faces {:?}{}",
        r.cycles,
        r.sim_time_s,
        r.distance_m,
        r.faces,
        r.invalid
            .as_ref()
            .map_or(String::new(), |i| format!(", invalid: {i}"))
    );
    println!(
        "sensor frames sent {} (lost {}); commands {}, RELAX {}, STOP {} (lost {}); rejected {:?}",
        r.sensor_frames_sent,
        r.sensor_frames_lost,
        r.commands,
        r.relax,
        r.stop,
        r.gateway_frames_lost,
        r.rejected
    );
    println!(
        "loop latency (frame stamped → command applied): p50 {:.1} µs, p99 {:.1} µs",
        r.loop_latency.p50_us, r.loop_latency.p99_us
    );
    Ok(())
}

pub fn keygen(a: KeygenArgs) -> Result<()> {
    auth::write_new_key(&a.file)?;
    println!(
        "wrote a new 32-byte key to {} (mode 600): give it to the gateway and the robot with --key",
        a.file.display()
    );
    Ok(())
}
