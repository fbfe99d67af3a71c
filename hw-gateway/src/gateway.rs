//! The gateway's control loop: newest valid sensor frame → observation → pilot → safety clamp →
//! command, once per cycle, with the link watchdog.
//!
//! A cycle starts as soon as a valid sensor frame arrives (so the command leaves within
//! microseconds of the measurement), or when the frame is overdue: half a period after it was
//! expected. A cycle without a frame resends the last command (a hold); on the
//! [`GatewayConfig::relax_after`]-th such cycle in a row the gateway sends RELAX instead, exactly
//! `relax_after` periods after the last valid frame, and keeps sending it every period until a
//! valid frame arrives, when the pilot restarts from a reset. These deadlines are absolute,
//! counted from the last valid frame, so late wake-ups never add up. The gateway starts in the
//! RELAX state: its RELAX frames are what tells the robot where the gateway is. Cycle latency is
//! the time from receiving the frame to having sent its command.

use crate::auth::Auth;
use crate::latency::{LatencyLog, LatencySummary};
use crate::link::{LinkStats, Received, RobotLink};
use crate::pilot::{Decision, ObsBuilder, Pilot};
use crate::protocol::{Header, SensorFrame};
use crate::safety::{MotorLimits, Watchdog};
use crate::signal::StopSignal;
use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, ToSocketAddrs};
use std::time::{Duration, Instant};
use tt4_shared::params::SimConfig;
use tt4_shared::state::ACTION_DIM;

/// Settings of the gateway.
#[derive(Clone, Debug)]
pub struct GatewayConfig {
    pub robot: SocketAddr,
    pub bind: SocketAddr,
    /// The control period (the robot's frame interval).
    pub period: Duration,
    pub limits: MotorLimits,
    /// Cycles in a row without a valid frame before RELAX.
    pub relax_after: u32,
    /// Frames delayed by more than this beyond the best delay seen are stale.
    pub max_age: Duration,
    /// Log the cycle latency every this many cycles.
    pub log_every: u64,
    /// Frame authentication (the pre-shared key, or the keyless loopback mode).
    pub auth: Auth,
}

impl GatewayConfig {
    /// Defaults for the robot at `robot`, authenticated by `auth`: bind any port on the matching
    /// interface, the simulator's control period and motor window, RELAX after 3 cycles, stale
    /// after 2 periods.
    pub fn new(robot: SocketAddr, sim: &SimConfig, auth: Auth) -> Self {
        let period = Duration::from_secs_f64(sim.sim.control_period_s);
        Self {
            auth,
            robot,
            bind: default_bind(robot),
            period,
            limits: MotorLimits::from_config(sim, sim.sim.control_period_s),
            relax_after: 3,
            max_age: 2 * period,
            log_every: 600,
        }
    }
}

/// Port 0 on loopback for a loopback robot, else on every interface of its family.
pub fn default_bind(robot: SocketAddr) -> SocketAddr {
    let ip = match robot.ip() {
        IpAddr::V4(a) if a.is_loopback() => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V6(a) if a.is_loopback() => IpAddr::V6(Ipv6Addr::LOCALHOST),
        IpAddr::V4(_) => IpAddr::V4(Ipv4Addr::UNSPECIFIED),
        IpAddr::V6(_) => IpAddr::V6(Ipv6Addr::UNSPECIFIED),
    };
    SocketAddr::new(ip, 0)
}

/// Parses `udp://HOST:PORT` (or plain `HOST:PORT`), resolving the host name.
pub fn parse_robot_url(url: &str) -> Result<SocketAddr> {
    let rest = match url.split_once("://") {
        Some(("udp", rest)) => rest,
        Some((scheme, _)) => bail!("robot address {url:?}: scheme {scheme:?}, expected udp://"),
        None => url,
    };
    rest.to_socket_addrs()
        .with_context(|| format!("robot address {url:?}: expected udp://HOST:PORT"))?
        .next()
        .with_context(|| format!("robot address {url:?} resolves to nothing"))
}

/// What one cycle did.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CycleKind {
    /// A fresh frame, and the pilot's clamped command.
    Command,
    /// A fresh frame, but the pilot asked for RELAX (e.g. no policy yet).
    PilotRelax,
    /// No frame: the last command again.
    Hold,
    /// No frame for `relax_after` cycles: RELAX.
    LinkLost,
}

/// One cycle, as the follow mode records it.
#[derive(Clone, Copy, Debug)]
pub struct CycleRecord<'a> {
    pub kind: CycleKind,
    /// The frame the cycle answered (fresh cycles only).
    pub frame: Option<&'a SensorFrame>,
    pub obs: &'a [f64],
    /// The command sent (after the clamp); the last one for holds.
    pub command: &'a [f32; ACTION_DIM],
    /// Frame received → command sent.
    pub latency: Option<Duration>,
    pub policy_version: Option<u64>,
}

/// Counters of the control loop.
#[derive(Clone, Debug, Default, Serialize)]
pub struct GatewayStats {
    pub cycles: u64,
    pub commands: u64,
    pub holds: u64,
    /// RELAX frames sent (link lost, pilot request, shutdown).
    pub relax: u64,
    /// Times the link came back after a RELAX (the first connection included).
    pub link_up: u64,
    /// Times the watchdog tripped on a live link.
    pub link_lost: u64,
    /// Pilot targets that were NaN or infinite (the motor held instead).
    pub non_finite_targets: u64,
    pub policy_switches: u64,
}

/// The gateway's final (or current) report.
#[derive(Clone, Debug, Serialize)]
pub struct GatewayReport {
    pub pilot: String,
    pub obs_space: String,
    pub policy_version: Option<u64>,
    pub robot: String,
    /// `hmac-sha256`, or `none` (the keyless loopback mode).
    pub auth: String,
    pub limits: MotorLimits,
    pub stats: GatewayStats,
    pub link: LinkStats,
    /// Frame received → command sent.
    pub cycle_latency: LatencySummary,
}

/// The gateway: link, pilot, limits and watchdog.
pub struct Gateway {
    config: GatewayConfig,
    link: RobotLink,
    pilot: Box<dyn Pilot>,
    obs: ObsBuilder,
    obs_buf: Vec<f64>,
    raw: [f64; ACTION_DIM],
    command: [f32; ACTION_DIM],
    have_command: bool,
    last_answered: Option<Header>,
    watchdog: Watchdog,
    /// When the last valid frame arrived: every deadline is counted from it.
    anchor: Instant,
    /// Cycles without a frame since `anchor`.
    misses: u32,
    /// Fresh cycles since the link came up (the pilot's t).
    t: u64,
    stats: GatewayStats,
    latency: LatencyLog,
}

impl Gateway {
    pub fn new(config: GatewayConfig, pilot: Box<dyn Pilot>) -> Result<Self> {
        config.limits.validate().map_err(anyhow::Error::msg)?;
        if config.period.is_zero() || config.relax_after == 0 {
            bail!("the gateway needs a period > 0 and relax_after >= 1");
        }
        let obs = ObsBuilder::new(pilot.obs_space().clone())?;
        let link = RobotLink::bind(
            config.bind,
            config.robot,
            config.max_age,
            config.auth.clone(),
        )
        .with_context(|| format!("binding the gateway to {}", config.bind))?;
        // As if the last frame came `relax_after` periods ago: the first cycle RELAXes at once
        // and so announces the gateway to the robot.
        let now = Instant::now();
        let anchor = now
            .checked_sub(config.period * config.relax_after)
            .unwrap_or(now);
        Ok(Self {
            obs_buf: vec![0.0; obs.dim()],
            obs,
            link,
            pilot,
            raw: [0.0; ACTION_DIM],
            command: [0.0; ACTION_DIM],
            have_command: false,
            last_answered: None,
            watchdog: Watchdog::new(config.relax_after),
            anchor,
            misses: config.relax_after - 1,
            t: 0,
            stats: GatewayStats::default(),
            latency: LatencyLog::with_capacity(1 << 16),
            config,
        })
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.link.local_addr()
    }

    pub fn config(&self) -> &GatewayConfig {
        &self.config
    }

    pub fn pilot_mut(&mut self) -> &mut dyn Pilot {
        self.pilot.as_mut()
    }

    pub fn link_stats(&self) -> &LinkStats {
        self.link.stats()
    }

    /// This gateway's session on the link (random, new at every start).
    pub fn session(&self) -> u32 {
        self.link.session()
    }

    /// Whether the watchdog holds the robot relaxed.
    pub fn link_lost(&self) -> bool {
        self.watchdog.tripped()
    }

    /// When the current cycle ends if no frame arrives: miss k is due k periods after the last
    /// valid frame, plus half a period of grace for a frame that is merely late, except from the
    /// `relax_after`-th miss on: RELAX comes exactly `relax_after` periods after the last frame.
    fn deadline(&self) -> Instant {
        let k = self.misses + 1;
        let grace = if k < self.config.relax_after {
            self.config.period / 2
        } else {
            Duration::ZERO
        };
        self.anchor + self.config.period * k + grace
    }

    /// Runs one cycle (waiting for a frame or the deadline); `record` sees what it did.
    pub fn cycle(&mut self, record: &mut dyn FnMut(&CycleRecord<'_>)) -> CycleKind {
        let received = match self.link.receive_newest(self.deadline()) {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!("gateway socket: {e}");
                None
            }
        };
        self.stats.cycles += 1;
        let kind = match received {
            Some(r) => self.fresh_cycle(r, record),
            None => self.missed_cycle(record),
        };
        if self.config.log_every > 0 && self.stats.cycles.is_multiple_of(self.config.log_every) {
            let s = self.latency.summary();
            tracing::info!(
                cycles = self.stats.cycles,
                p50_us = s.p50_us,
                p99_us = s.p99_us,
                dropped = self.link.stats().dropped(),
                "gateway cycle latency"
            );
        }
        kind
    }

    fn fresh_cycle(&mut self, r: Received, record: &mut dyn FnMut(&CycleRecord<'_>)) -> CycleKind {
        self.anchor = r.at;
        self.misses = 0;
        if self.watchdog.frame() {
            self.stats.link_up += 1;
            self.pilot.reset();
            self.t = 0;
            tracing::info!(robot = %self.config.robot, "robot link up");
        }
        let frame = r.frame;
        let last_command = self.have_command.then_some(&self.command);
        self.obs.build(&frame, last_command, &mut self.obs_buf);
        let decision = self.pilot.act(self.t, &frame, &self.obs_buf, &mut self.raw);
        self.t += 1;
        self.last_answered = Some(frame.header);
        let kind = match decision {
            Decision::Command => {
                let bad = self
                    .config
                    .limits
                    .clamp(&self.raw, &frame.encoders, &mut self.command);
                self.stats.non_finite_targets += bad as u64;
                self.link.send_command(Some(frame.header), &self.command);
                self.have_command = true;
                self.stats.commands += 1;
                CycleKind::Command
            }
            Decision::Relax => {
                self.link.send_relax(Some(frame.header));
                self.have_command = false;
                self.stats.relax += 1;
                CycleKind::PilotRelax
            }
        };
        let latency = r.at.elapsed();
        self.latency.record(latency);
        record(&CycleRecord {
            kind,
            frame: Some(&frame),
            obs: &self.obs_buf,
            command: &self.command,
            latency: Some(latency),
            policy_version: self.pilot.policy_version(),
        });
        kind
    }

    fn missed_cycle(&mut self, record: &mut dyn FnMut(&CycleRecord<'_>)) -> CycleKind {
        let now = Instant::now();
        let was_live = !self.watchdog.tripped();
        // Deadlines that passed while the process did not run (a stall) count as misses too:
        // the cycles are skipped, not sent in a burst.
        let relax = loop {
            self.misses += 1;
            let relax = self.watchdog.miss();
            if self.deadline() > now {
                break relax;
            }
        };
        let kind = if relax {
            if was_live {
                self.stats.link_lost += 1;
                tracing::warn!(
                    missed = self.watchdog.missed(),
                    "no valid sensor frame: RELAX until the link returns"
                );
            }
            self.link.send_relax(None);
            self.have_command = false;
            self.stats.relax += 1;
            CycleKind::LinkLost
        } else {
            // Repeat the last frame; timestamp 0 says it answers no new sensor frame (the robot
            // does not time it).
            let answers = self.last_answered.map(|h| Header {
                timestamp_us: 0,
                ..h
            });
            if self.have_command {
                self.link.send_command(answers, &self.command);
            } else {
                self.link.send_relax(answers);
                self.stats.relax += 1;
            }
            self.stats.holds += 1;
            CycleKind::Hold
        };
        record(&CycleRecord {
            kind,
            frame: None,
            obs: &self.obs_buf,
            command: &self.command,
            latency: None,
            policy_version: self.pilot.policy_version(),
        });
        kind
    }

    /// Switches the pilot's policy between cycles.
    pub fn update_policy(&mut self, version: u64, params: &[f32]) -> Result<()> {
        self.pilot.update_policy(version, params)?;
        self.stats.policy_switches += 1;
        tracing::info!(version, "switched to a new global policy");
        Ok(())
    }

    /// Sends RELAX (three times: it must survive a lossy link) before the gateway exits.
    pub fn shutdown(&mut self) {
        for _ in 0..3 {
            self.link.send_relax(self.last_answered);
        }
        self.stats.relax += 3;
        self.have_command = false;
    }

    pub fn report(&self) -> GatewayReport {
        GatewayReport {
            pilot: self.pilot.name().to_string(),
            obs_space: self.obs.space().name().to_string(),
            policy_version: self.pilot.policy_version(),
            robot: self.config.robot.to_string(),
            auth: self.link.auth_name().to_string(),
            limits: self.config.limits,
            stats: self.stats.clone(),
            link: self.link.stats().clone(),
            cycle_latency: self.latency.summary(),
        }
    }
}

/// Calls between and after cycles (the follow mode).
pub trait CycleHook {
    /// Before each cycle: e.g. switch to a newer policy.
    fn between_cycles(&mut self, gateway: &mut Gateway) -> Result<()>;
    /// After each cycle.
    fn record(&mut self, record: &CycleRecord<'_>);
}

/// Runs cycles until `stop` (or `max_cycles`), then RELAXes the robot.
pub fn run(
    gateway: &mut Gateway,
    stop: &StopSignal,
    mut hook: Option<&mut dyn CycleHook>,
    max_cycles: Option<u64>,
) -> Result<GatewayReport> {
    let mut result = Ok(());
    let mut n = 0;
    while !stop.requested() && max_cycles.is_none_or(|m| n < m) {
        if let Some(h) = hook.as_deref_mut()
            && let Err(e) = h.between_cycles(gateway)
        {
            result = Err(e);
            break;
        }
        match hook.as_deref_mut() {
            Some(h) => gateway.cycle(&mut |r| h.record(r)),
            None => gateway.cycle(&mut |_| {}),
        };
        n += 1;
    }
    gateway.shutdown();
    result.map(|()| gateway.report())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_urls_parse_and_bind_to_the_matching_interface() {
        let a = parse_robot_url("udp://127.0.0.1:9000").unwrap();
        assert_eq!(a, SocketAddr::from(([127, 0, 0, 1], 9000)));
        assert_eq!(parse_robot_url("127.0.0.2:9").unwrap().port(), 9);
        assert!(
            parse_robot_url("localhost:9000")
                .unwrap()
                .ip()
                .is_loopback()
        );
        for bad in ["tcp://127.0.0.1:9000", "udp://127.0.0.1", "udp://", "9000"] {
            assert!(parse_robot_url(bad).is_err(), "{bad}");
        }
        assert_eq!(default_bind(a), SocketAddr::from(([127, 0, 0, 1], 0)));
        let lan = SocketAddr::from(([192, 168, 1, 20], 9000));
        assert_eq!(default_bind(lan), SocketAddr::from(([0, 0, 0, 0], 0)));
    }
}
