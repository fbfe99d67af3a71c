//! `tt4-cluster bench gateway`: gateway cycle latency (sensor frame received → command sent) and
//! the robot's loop latency (sensor frame sent → command applied), gateway and emulated robot on
//! loopback, for the hand-engineered gait and the paper's 3×128 MLP on `acc6`, each with the
//! link authenticated (HMAC-SHA256) and without (the keyless loopback mode), interleaved in one
//! run; and the cost of sealing and verifying one frame on its own.

use crate::auth::{Auth, Key};
use crate::emulator::{Emulator, EmulatorConfig};
use crate::faults::FaultConfig;
use crate::gateway::{self, Gateway, GatewayConfig};
use crate::hand::SensorHand;
use crate::latency::LatencySummary;
use crate::pilot::{Pilot, PolicyPilot};
use crate::protocol::{self, Header, MAX_FRAME_LEN, SensorFrame};
use crate::signal::StopSignal;
use anyhow::{Result, bail};
use serde::Serialize;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use tt4_shared::mlp::{DEFAULT_HIDDEN, MlpPolicy};
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::RandomizationConfig;
use tt4_shared::state::ACTION_DIM;

/// Latencies of one pilot (µs).
#[derive(Clone, Debug, Serialize)]
pub struct PilotLatency {
    pub pilot: String,
    /// `hmac-sha256` or `none`.
    pub auth: String,
    pub cycles: u64,
    /// Gateway: frame received → command sent.
    pub cycle_latency: LatencySummary,
    /// Robot: frame stamped → command applied (loopback both ways plus the gateway).
    pub loop_latency: LatencySummary,
    pub dropped: u64,
}

/// The benchmark's report.
#[derive(Clone, Debug, Serialize)]
pub struct GatewayBenchReport {
    pub period_ms: f64,
    pub pilots: Vec<PilotLatency>,
    /// Sealing a sensor frame and verifying it (encode + decode), µs per frame, median of 5
    /// batches, with the key and without.
    pub frame_codec_us: FrameCodec,
}

#[derive(Clone, Copy, Debug, Serialize)]
pub struct FrameCodec {
    pub hmac_sha256_us: f64,
    pub none_us: f64,
}

/// Runs `cycles` cycles of each pilot at `period` against an emulated robot on loopback, with a
/// fresh random key and without one.
pub fn run(cycles: u64, period: Duration) -> Result<GatewayBenchReport> {
    let sim = SimConfig::default();
    let keyed = Auth::keyed(&[Key::generate()]);
    let loopback = SocketAddr::from(([127, 0, 0, 1], 0));
    let insecure = Auth::insecure_loopback(loopback)?;
    let mut pilots = Vec::new();
    for mlp in [false, true] {
        for auth in [&keyed, &insecure] {
            let pilot: Box<dyn Pilot> = if mlp {
                let policy =
                    MlpPolicy::new(ObservationSpace::acc6(), &DEFAULT_HIDDEN, ACTION_DIM, 1);
                Box::new(PolicyPilot::new(policy)?)
            } else {
                Box::new(SensorHand::new(&sim, sim.sim.control_period_s))
            };
            pilots.push(measure(&sim, pilot, auth.clone(), cycles, period)?);
        }
    }
    Ok(GatewayBenchReport {
        period_ms: period.as_secs_f64() * 1e3,
        pilots,
        frame_codec_us: FrameCodec {
            hmac_sha256_us: codec_us(&keyed),
            none_us: codec_us(&insecure),
        },
    })
}

/// Median over 5 batches of 20 000 sensor frames of encode + decode, µs per frame.
fn codec_us(auth: &Auth) -> f64 {
    const FRAMES: u32 = 20_000;
    let mut frame = SensorFrame {
        header: Header::default(),
        acc: [-5.5; 6],
        encoders: [0.6; ACTION_DIM],
        status: 0,
        battery_v: 12.0,
    };
    let mut buf = [0u8; MAX_FRAME_LEN];
    let mut batches: Vec<f64> = (0..5)
        .map(|_| {
            let start = Instant::now();
            for seq in 0..FRAMES {
                frame.header.seq = seq;
                let n = frame.encode(&mut buf, auth);
                let decoded = protocol::decode(std::hint::black_box(&buf[..n]), auth);
                assert!(decoded.is_ok(), "{decoded:?}");
            }
            start.elapsed().as_secs_f64() * 1e6 / f64::from(FRAMES)
        })
        .collect();
    batches.sort_by(f64::total_cmp);
    batches[2]
}

fn measure(
    sim: &SimConfig,
    pilot: Box<dyn Pilot>,
    auth: Auth,
    cycles: u64,
    period: Duration,
) -> Result<PilotLatency> {
    let name = pilot.name().to_string();
    let mut emulator = Emulator::bind(EmulatorConfig {
        listen: SocketAddr::from(([127, 0, 0, 1], 0)),
        period,
        base: 0,
        faults: FaultConfig::default(),
        sim: sim.clone(),
        randomization: RandomizationConfig::default(),
        max_cycles: None,
        auth: auth.clone(),
    })?;
    let robot = emulator.local_addr()?;
    let (robot_stop, robot_flag) = StopSignal::manual();
    let robot_thread = std::thread::spawn(move || emulator.run(&robot_stop));
    let mut config = GatewayConfig::new(robot, sim, auth);
    config.period = period;
    config.max_age = 2 * period;
    config.log_every = 0;
    let mut gw = Gateway::new(config, pilot)?;
    let (stop, _) = StopSignal::manual();
    let report = gateway::run(&mut gw, &stop, None, Some(cycles));
    robot_flag.store(true, Ordering::Relaxed);
    let robot_report = match robot_thread.join() {
        Ok(r) => r?,
        Err(_) => bail!("the emulated robot panicked"),
    };
    let report = report?;
    Ok(PilotLatency {
        pilot: name,
        auth: report.auth.clone(),
        cycles: report.stats.cycles,
        cycle_latency: report.cycle_latency,
        loop_latency: robot_report.loop_latency,
        dropped: report.link.dropped(),
    })
}
