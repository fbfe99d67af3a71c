//! The emulated TT-4: the rapier simulator behind the robot link protocol, with the hardware
//! faults of [`crate::faults`] and a robot drawn like a training rollout's
//! ([`tt4_shared::randomization`]): a different robot than the training model when its
//! `[randomization]` says so.
//!
//! Every cycle (`period` of wall time; the simulator always advances `sim.control_period_s`), the
//! robot steps the simulator and sends a sensor frame to its gateway. A command takes effect when
//! it arrives, at the physics step its arrival time falls on (wall time within the cycle, scaled to
//! the control period), not at the next cycle boundary: the physics steps up to it are taken then,
//! the rest at the boundary. A loop latency L on the link is therefore a control delay L, exactly
//! as `[randomization] latency_ms = L` on the robot itself, which is how training models it
//! ([`tt4_shared::sim::link`]). The frame holds the six rod-axis IMU readings exactly as
//! [`tt4_shared::obs`] defines `acc6`, the encoders, status and battery. Every frame is sealed and
//! checked with the configured [`Auth`]. The robot pairs with a gateway whose authenticated frame
//! answers its own session and obeys only that one ([`pairing`]); a gateway that does not know the
//! session yet is sent it, in a copy of the next sensor frame answering its own, and nothing more.
//! Another address takes over once the paired gateway has been silent for [`REPAIR_SILENCE_CYCLES`]
//! cycles (a restarted gateway). Like the gateway, it drops malformed, bad-CRC, wrong-version,
//! unauthenticated, wrong-session and replayed frames and counts them.
//!
//! Submodules: `report` (live controls, link events and the report), [`pairing`] (sessions),
//! `robot` (the emulated robot's file and how its simulator is built).

pub mod pairing;
mod report;
mod robot;

pub use report::{
    EmulatorControl, EmulatorReport, LinkEvent, LinkEventKind, MotorMode, RobotRejects,
};
pub use robot::{RobotFile, read_sensors};

use crate::auth::Auth;
use crate::faults::{DelayLine, FaultConfig};
use crate::latency::{LatencyLog, LatencySummary};
use crate::protocol::{self, Frame, GatewayFrame, Header, MAX_FRAME_LEN, SensorFrame, status};
use crate::signal::StopSignal;
use anyhow::{Context, Result};
use pairing::{Pairing, Refusal};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use tt4_shared::geometry;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::{RandomizationConfig, SensorModel};
use tt4_shared::sim::Simulator;
use tt4_shared::sim::start::HEADING;
use tt4_shared::state::ACTION_DIM;

/// Silence (cycles) after which another gateway may pair.
pub const REPAIR_SILENCE_CYCLES: u64 = 10;
/// Battery model: full voltage, discharge per hour of robot time, warning level (V).
const BATTERY_FULL_V: f64 = 12.6;
const BATTERY_DRAIN_V_PER_H: f64 = 1.0;
const BATTERY_LOW_V: f64 = 11.1;

/// Settings of one emulated robot.
#[derive(Clone, Debug)]
pub struct EmulatorConfig {
    pub listen: SocketAddr,
    /// Wall time of one cycle; faster than `sim.control_period_s` runs the robot sped up.
    pub period: Duration,
    /// Closed base face to start on.
    pub base: usize,
    pub faults: FaultConfig,
    pub sim: SimConfig,
    /// The emulated robot's randomization ranges (masses, friction, cables, offsets, motors,
    /// sensors, delay), drawn once from `faults.seed`; the fault flags override theirs.
    pub randomization: RandomizationConfig,
    /// Stop after this many cycles.
    pub max_cycles: Option<u64>,
    /// Frame authentication (the pre-shared key, or the keyless loopback mode).
    pub auth: Auth,
}

/// A datagram in flight: its peer, length and bytes.
type Datagram = (SocketAddr, usize, [u8; MAX_FRAME_LEN]);
/// A datagram on its way in, and when it reaches the robot.
type Arriving = (SocketAddr, usize, [u8; MAX_FRAME_LEN], Instant);

/// Sensor frames remembered to date a command by the frame it answers (a second at 10 Hz).
const FRAMES_REMEMBERED: usize = 16;

/// How long before a due time the emulator stops trusting socket timeouts, and its poll step.
const PRECISE_WINDOW: Duration = Duration::from_millis(5);
const PRECISE_POLL: Duration = Duration::from_micros(200);

/// Most link events kept (they are transitions, so a run rarely has more than a few).
const MAX_EVENTS: usize = 4096;

/// One emulated robot.
pub struct Emulator {
    config: EmulatorConfig,
    socket: UdpSocket,
    control: Arc<EmulatorControl>,
    sim: Simulator,
    acc6: ObservationSpace,
    /// The bias and noise of its IMUs and encoders (the robot's draw is in the report).
    sensors: SensorModel,
    rng: ChaCha8Rng,
    nominal_m: f64,
    mode: MotorMode,
    pairing: Pairing,
    inbound: DelayLine<Arriving>,
    outbound: DelayLine<Datagram>,
    epoch: Instant,
    /// When the current cycle began (wall time): a command's arrival maps to a physics step of
    /// the cycle from it.
    cycle_start: Instant,
    /// (timestamp µs, simulated time s) of the latest sensor frames, newest last.
    frames_sent: std::collections::VecDeque<(u64, f64)>,
    /// Simulated time from a sensor frame to the moment the command answering it acts on the
    /// motors (the robot's own control delay included): the control delay the policy lives with.
    control_delay: LatencyLog,
    next_seq: u32,
    cycle: u64,
    start_com: [f64; 3],
    report: EmulatorReport,
    latency: LatencyLog,
}

impl Emulator {
    /// Builds the robot settled on `config.base` (drawn and settled again on its own statics,
    /// see [`robot::build`]) and binds the socket.
    pub fn bind(config: EmulatorConfig) -> Result<Self> {
        config.faults.validate().map_err(anyhow::Error::msg)?;
        let nominal_m = config.sim.robot.nominal_rest_length_m();
        let (sim, perturbation) = robot::build(&config)?;
        let sensors = perturbation.sensors_of(&robot::frame_space());
        let socket = UdpSocket::bind(config.listen)
            .with_context(|| format!("binding the emulated robot to {}", config.listen))?;
        let start_com = sim.com();
        let faces = vec![sim.ground_face()];
        let rng = ChaCha8Rng::seed_from_u64(config.faults.seed);
        let report = EmulatorReport {
            cycles: 0,
            sim_time_s: 0.0,
            distance_m: 0.0,
            faces,
            invalid: sim.invalid().map(|i| i.describe().to_string()),
            faults: config.faults,
            robot: perturbation,
            sensor_frames_sent: 0,
            sensor_frames_lost: 0,
            commands: 0,
            relax: 0,
            stop: 0,
            gateway_frames_lost: 0,
            rejected: RobotRejects::default(),
            loop_latency: LatencySummary::default(),
            control_delay: LatencySummary::default(),
            events: Vec::new(),
            final_mode: MotorMode::Relaxed,
        };
        Ok(Self {
            socket,
            control: Arc::new(EmulatorControl::default()),
            sim,
            acc6: ObservationSpace::acc6(),
            sensors,
            rng,
            nominal_m,
            mode: MotorMode::Relaxed,
            pairing: Pairing::new(protocol::new_session(), REPAIR_SILENCE_CYCLES),
            inbound: DelayLine::with_capacity(1024),
            outbound: DelayLine::with_capacity(1024),
            epoch: Instant::now(),
            cycle_start: Instant::now(),
            frames_sent: std::collections::VecDeque::with_capacity(FRAMES_REMEMBERED),
            control_delay: LatencyLog::with_capacity(1 << 14),
            next_seq: 1,
            cycle: 0,
            start_com,
            report,
            latency: LatencyLog::with_capacity(1 << 14),
            config,
        })
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub fn control(&self) -> Arc<EmulatorControl> {
        self.control.clone()
    }

    /// The simulator (tests compare its state with what the frames say).
    pub fn sim(&self) -> &Simulator {
        &self.sim
    }

    /// Runs cycles until `stop` or `max_cycles`; returns the report.
    pub fn run(&mut self, stop: &StopSignal) -> Result<EmulatorReport> {
        self.cycle_start = Instant::now();
        self.sim.begin_control_step();
        let mut next = self.cycle_start + self.config.period;
        let mut radio_was_cut = false;
        while !stop.requested() && self.config.max_cycles.is_none_or(|m| self.cycle < m) {
            self.serve_until(next)?;
            let cut = self.control.radio_cut.load(Ordering::Relaxed);
            if cut != radio_was_cut {
                let what = if cut {
                    LinkEventKind::RadioCut
                } else {
                    LinkEventKind::RadioRestored
                };
                self.event(what);
                radio_was_cut = cut;
            }
            self.cycle_once(cut, next);
            next += self.config.period;
            let now = Instant::now();
            if next < now {
                // Overrun: skip ahead rather than burst to catch up.
                self.cycle_start = now;
                next = now + self.config.period;
            }
        }
        Ok(self.report())
    }

    /// The report so far.
    pub fn report(&self) -> EmulatorReport {
        let mut r = self.report.clone();
        r.cycles = self.cycle;
        r.sim_time_s = self.sim.time_s();
        let d = [0, 1, 2].map(|k| self.sim.com()[k] - self.start_com[k]);
        r.distance_m = d[0] * HEADING[0] + d[1] * HEADING[1] + d[2] * HEADING[2];
        r.invalid = self.sim.invalid().map(|i| i.describe().to_string());
        r.loop_latency = self.latency.summary();
        r.control_delay = self.control_delay.summary();
        r.final_mode = self.mode;
        r
    }

    /// Receives, delays and delivers datagrams until `until`.
    ///
    /// A socket timeout only wakes on the kernel's tick (several ms late), so the last
    /// [`PRECISE_WINDOW`] before each due time is waited out in short sleeps between
    /// non-blocking reads: emulated latencies and cycles stay accurate to a fraction of a ms.
    fn serve_until(&mut self, until: Instant) -> Result<()> {
        let mut buf = [0u8; MAX_FRAME_LEN + 1];
        loop {
            let now = Instant::now();
            self.flush_due(now);
            if now >= until {
                return Ok(());
            }
            let wake = [self.inbound.next_due(), self.outbound.next_due()]
                .into_iter()
                .flatten()
                .fold(until, Instant::min);
            if wake <= now {
                continue;
            }
            let wait = wake - now;
            let precise = wait <= PRECISE_WINDOW;
            if precise {
                self.socket.set_nonblocking(true)?;
            } else {
                self.socket.set_nonblocking(false)?;
                self.socket.set_read_timeout(Some(wait - PRECISE_WINDOW))?;
            }
            match self.socket.recv_from(&mut buf) {
                Ok((n, from)) => self.arrived(&buf[..n], from),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    if precise {
                        std::thread::sleep(wait.min(PRECISE_POLL));
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => {}
                Err(e) => return Err(e).context("emulated robot: receiving"),
            }
        }
    }

    /// A datagram reached the robot's antenna: lose it, or deliver it after the latency.
    fn arrived(&mut self, bytes: &[u8], from: SocketAddr) {
        if bytes.len() > MAX_FRAME_LEN {
            self.report.rejected.decode.malformed += 1;
        } else if self.lost() {
            self.report.gateway_frames_lost += 1;
        } else {
            let mut d = [0u8; MAX_FRAME_LEN];
            d[..bytes.len()].copy_from_slice(bytes);
            let due = Instant::now() + self.latency_delay();
            self.inbound.push(due, (from, bytes.len(), d, due));
        }
    }

    fn latency_delay(&self) -> Duration {
        Duration::from_secs_f64(self.config.faults.latency_ms / 1e3)
    }

    fn lost(&mut self) -> bool {
        self.config.faults.drop > 0.0 && self.rng.random_bool(self.config.faults.drop)
    }

    fn flush_due(&mut self, now: Instant) {
        while let Some((to, n, bytes)) = self.outbound.pop_due(now) {
            if self.socket.send_to(&bytes[..n], to).is_ok() {
                self.report.sensor_frames_sent += 1;
            }
        }
        while let Some((from, n, bytes, at)) = self.inbound.pop_due(now) {
            self.deliver(from, &bytes[..n], at);
        }
    }

    /// The robot's firmware receiving one datagram at `at`.
    fn deliver(&mut self, from: SocketAddr, bytes: &[u8], at: Instant) {
        let rejected = &mut self.report.rejected;
        let frame = match protocol::decode(bytes, &self.config.auth) {
            Ok(Frame::Gateway(g)) => g,
            Ok(Frame::Sensor(_)) => return rejected.decode.malformed += 1,
            Err(e) => return rejected.decode.count(&e),
        };
        let header = frame.header();
        let h = (header.session, header.peer_session, header.seq);
        match self.pairing.admit(from, h.0, h.1, h.2, self.cycle) {
            Ok(true) => self.event(LinkEventKind::Paired),
            Ok(false) => {}
            Err(Refusal::Foreign) => return rejected.foreign += 1,
            Err(Refusal::WrongSession) => return rejected.wrong_session += 1,
            Err(Refusal::Replayed) => return rejected.replayed += 1,
        }
        // The physics up to the arrival first: the command acts from the step it arrives on.
        self.advance_to(at);
        let (mode, targets) = match frame {
            GatewayFrame::Command { targets, .. } => {
                self.report.commands += 1;
                (MotorMode::Commanded, targets.map(f64::from))
            }
            GatewayFrame::Relax { .. } => {
                self.report.relax += 1;
                (MotorMode::Relaxed, [self.nominal_m; ACTION_DIM])
            }
            GatewayFrame::Stop { .. } => {
                self.report.stop += 1;
                (MotorMode::Stopped, *self.sim.rest_lengths())
            }
        };
        if self.sim.invalid().is_none() {
            self.sim.command(&targets);
            if matches!(frame, GatewayFrame::Command { .. }) {
                self.record_control_delay(header.timestamp_us);
            }
        }
        if header.timestamp_us > 0 {
            let now_us = self.robot_time_us() as f64;
            self.latency.record_us(now_us - header.timestamp_us as f64);
        }
        if mode != self.mode {
            self.mode = mode;
            self.event(LinkEventKind::Mode(mode));
        }
    }

    /// Takes the physics steps of the current cycle up to wall time `at`.
    fn advance_to(&mut self, at: Instant) {
        if self.sim.invalid().is_some() {
            return;
        }
        let into = at.saturating_duration_since(self.cycle_start).as_secs_f64();
        let n = self.config.sim.sim.substeps();
        let step = (into / self.config.period.as_secs_f64() * n as f64).floor();
        self.sim.advance_to_substep((step as usize).min(n));
    }

    /// A command answering the frame stamped `timestamp_us` acts now plus the robot's own delay.
    fn record_control_delay(&mut self, timestamp_us: u64) {
        if let Some(&(_, read_s)) = self.frames_sent.iter().find(|(t, _)| *t == timestamp_us) {
            let acts_s = self.sim.time_s() + self.sim.control_delay_ms() / 1e3;
            self.control_delay.record_us((acts_s - read_s) * 1e6);
        }
    }

    fn event(&mut self, what: LinkEventKind) {
        if self.report.events.len() < MAX_EVENTS {
            self.report.events.push(LinkEvent {
                cycle: self.cycle,
                what,
            });
        }
    }

    fn robot_time_us(&self) -> u64 {
        self.epoch.elapsed().as_micros() as u64
    }

    /// The end of a control cycle: the rest of its physics steps (the motors run at their own
    /// speeds toward the commands that arrived, after the robot's own delay), the sensor frame to
    /// the paired gateway and, answering each one's session, to the gateways challenged since the
    /// last, and the start of the next cycle.
    fn cycle_once(&mut self, radio_cut: bool, boundary: Instant) {
        if self.sim.invalid().is_none() {
            self.sim.advance_to_substep(self.config.sim.sim.substeps());
            self.sim.end_control_step();
            let face = self.sim.ground_face();
            if geometry::is_closed(face) && self.report.faces.last() != Some(&face) {
                self.report.faces.push(face);
            }
        }
        self.cycle += 1;
        self.control.cycles.store(self.cycle, Ordering::Relaxed);
        let mut frame = self.sensor_frame();
        if self.frames_sent.len() == FRAMES_REMEMBERED {
            self.frames_sent.pop_front();
        }
        let sent = (frame.header.timestamp_us, self.sim.time_s());
        self.frames_sent.push_back(sent);
        // The next cycle starts at the boundary: what arrives from now on maps into it.
        self.cycle_start = boundary;
        if self.sim.invalid().is_none() {
            self.sim.begin_control_step();
        }
        let destinations = self.pairing.take_destinations();
        if radio_cut {
            return;
        }
        for (i, (to, gateway_session)) in destinations.into_iter().enumerate() {
            if i > 0 {
                // A challenge: the same reading, a frame of its own.
                frame.header.seq = self.next_seq;
                self.next_seq = self.next_seq.wrapping_add(1);
            }
            frame.header.peer_session = gateway_session;
            if self.lost() {
                self.report.sensor_frames_lost += 1;
                continue;
            }
            let mut bytes = [0u8; MAX_FRAME_LEN];
            let n = frame.encode(&mut bytes, &self.config.auth);
            self.outbound
                .push(Instant::now() + self.latency_delay(), (to, n, bytes));
        }
        self.flush_due(Instant::now());
    }

    /// What the robot's sensors read now (the next frame: takes a sequence number; it answers
    /// no gateway session until addressed).
    fn sensor_frame(&mut self) -> SensorFrame {
        let (acc, encoders) =
            robot::corrupt(read_sensors(&self.sim, &self.acc6), &mut self.sensors);
        let battery = BATTERY_FULL_V - BATTERY_DRAIN_V_PER_H * self.sim.time_s() / 3600.0;
        let mut flags = status::EMULATED;
        flags |= match self.mode {
            MotorMode::Relaxed => status::RELAXED,
            MotorMode::Stopped => status::STOPPED,
            MotorMode::Commanded => 0,
        };
        if battery < BATTERY_LOW_V {
            flags |= status::BATTERY_LOW;
        }
        if self.sim.invalid().is_some() {
            flags |= status::SIM_INVALID;
        }
        let header = Header {
            session: self.pairing.session(),
            peer_session: 0,
            seq: self.next_seq,
            timestamp_us: self.robot_time_us().max(1),
        };
        self.next_seq = self.next_seq.wrapping_add(1);
        SensorFrame {
            header,
            acc,
            encoders,
            status: flags,
            battery_v: battery as f32,
        }
    }
}
