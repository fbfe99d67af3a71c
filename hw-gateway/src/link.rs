//! The gateway's end of the UDP link: one socket, the robot's address, validation of every
//! datagram and the counters of what was dropped and why.
//!
//! A datagram is accepted only if it comes from the configured robot address, decodes as a valid
//! sensor frame whose tag verifies ([`crate::protocol::decode`]), answers this gateway's session
//! (so it was made after the gateway started: no older recording passes), is not a replay and is
//! fresh. Replays are judged per robot session: within the current one the sequence number must
//! rise; a session never seen before is a rebooted robot, whose sequence restarts, and the guard
//! re-syncs to it; a session it replaced is a replay. Only an authenticated frame can move any
//! of this state, so a forged frame (a huge sequence number, say) cannot lock the robot out.
//!
//! Freshness uses the robot's timestamps without a shared clock: the smallest seen `receive
//! time − robot timestamp` estimates the clock offset plus the minimum one-way delay, and a frame
//! whose delay exceeds that by more than `max_age` is stale. The estimate may rise by
//! [`CLOCK_DRIFT_ALLOWANCE`] so a slow robot clock does not make every frame look late.
//! Timestamps must also increase with the sequence number.
//!
//! The socket is not `connect()`ed: the kernel would then drop foreign datagrams silently, and
//! the gateway must count them.

use crate::auth::Auth;
use crate::protocol::{
    self, DecodeRejects, Frame, GatewayFrame, Header, MAX_FRAME_LEN, SensorFrame,
};
use std::io::{self, ErrorKind};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};
use tt4_shared::state::ACTION_DIM;

/// How fast the clock-offset estimate may rise (µs per µs): 1000 ppm, 20× a typical crystal.
pub const CLOCK_DRIFT_ALLOWANCE: f64 = 1e-3;

/// Receive buffer: anything longer than the largest frame is malformed whatever it holds.
const RECV_BUF_LEN: usize = 512;

/// Robot sessions remembered as replaced (their frames are replays); the oldest is forgotten.
const MAX_RETIRED_SESSIONS: usize = 64;

/// A socket timeout wakes on the kernel's tick, several ms late (cycles of 104–108 ms): the last
/// stretch before a deadline is waited out in short sleeps between non-blocking reads.
const PRECISE_WINDOW: Duration = Duration::from_millis(10);
const PRECISE_POLL: Duration = Duration::from_micros(200);

/// What the link saw (counts of datagrams).
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkStats {
    /// Valid sensor frames.
    pub accepted: u64,
    /// Valid frames replaced by a newer one before a cycle used them.
    pub superseded: u64,
    /// Datagrams from any address other than the robot's.
    pub foreign: u64,
    /// Refused by the decoder, or a gateway's frame type.
    #[serde(flatten)]
    pub decode: DecodeRejects,
    /// Authenticated, but answering another gateway session: sent before the robot heard this
    /// gateway (normal for the first frame or two), or a recording.
    pub wrong_session: u64,
    /// Sequence number not above the last accepted one, or a replaced robot session.
    pub replayed: u64,
    /// Older than `max_age`, or a timestamp not above the last accepted one.
    pub stale: u64,
    /// Times a new robot session was accepted (the first included): robot (re)boots.
    pub sessions: u64,
    /// Frames sent to the robot.
    pub sent: u64,
    pub send_errors: u64,
    pub recv_errors: u64,
}

impl LinkStats {
    /// Datagrams dropped for any reason.
    pub fn dropped(&self) -> u64 {
        self.foreign + self.decode.total() + self.wrong_session + self.replayed + self.stale
    }
}

/// Replay and freshness state of the robot's sensor stream (authenticated frames only).
#[derive(Clone, Debug)]
struct SensorGuard {
    /// This gateway's session: every accepted frame answers it.
    own_session: u32,
    /// The robot's current session and the newest sequence number accepted in it.
    robot: Option<(u32, u32)>,
    /// Robot sessions replaced by a newer one, oldest first.
    retired: Vec<u32>,
    last_timestamp_us: u64,
    /// Estimate of (gateway clock − robot clock + minimum delay), µs, and when it was set.
    offset: Option<(f64, f64)>,
    max_age_us: f64,
}

#[derive(Debug)]
enum Reject {
    WrongSession,
    Replayed,
    Stale,
}

impl SensorGuard {
    fn new(own_session: u32, max_age_us: f64) -> Self {
        Self {
            own_session,
            robot: None,
            retired: Vec::new(),
            last_timestamp_us: 0,
            offset: None,
            max_age_us,
        }
    }

    /// Accepts or rejects an authenticated frame's header; `Ok(true)`: a new robot session.
    fn check(&mut self, h: &Header, received_us: f64) -> Result<bool, Reject> {
        if h.peer_session != self.own_session {
            return Err(Reject::WrongSession);
        }
        let new_session = match self.robot {
            Some((session, last_seq)) if session == h.session => {
                if h.seq <= last_seq {
                    return Err(Reject::Replayed);
                }
                if h.timestamp_us <= self.last_timestamp_us {
                    return Err(Reject::Stale);
                }
                false
            }
            _ if self.retired.contains(&h.session) => return Err(Reject::Replayed),
            // A rebooted robot: its sequence numbers and clock restart.
            _ => true,
        };
        let raw = received_us - h.timestamp_us as f64;
        let offset = match self.offset {
            Some((o, at)) if !new_session => {
                (o + CLOCK_DRIFT_ALLOWANCE * (received_us - at)).min(raw)
            }
            _ => raw,
        };
        if raw - offset > self.max_age_us {
            return Err(Reject::Stale);
        }
        if new_session && let Some((old, _)) = self.robot {
            if self.retired.len() == MAX_RETIRED_SESSIONS {
                self.retired.remove(0);
            }
            self.retired.push(old);
        }
        self.offset = Some((offset, received_us));
        self.robot = Some((h.session, h.seq));
        self.last_timestamp_us = h.timestamp_us;
        Ok(new_session)
    }
}

/// A valid sensor frame and when it arrived.
#[derive(Clone, Copy, Debug)]
pub struct Received {
    pub frame: SensorFrame,
    pub at: Instant,
}

/// The gateway's socket and validation.
pub struct RobotLink {
    socket: UdpSocket,
    robot: SocketAddr,
    auth: Auth,
    guard: SensorGuard,
    stats: LinkStats,
    epoch: Instant,
    next_seq: u32,
    recv_buf: [u8; RECV_BUF_LEN],
    send_buf: [u8; MAX_FRAME_LEN],
}

impl RobotLink {
    /// Binds `bind` and talks to the robot at `robot`, sealing and checking frames with
    /// `auth`; frames older than `max_age` are stale. Starts a new gateway session.
    pub fn bind(
        bind: SocketAddr,
        robot: SocketAddr,
        max_age: Duration,
        auth: Auth,
    ) -> io::Result<Self> {
        let socket = UdpSocket::bind(bind)?;
        Ok(Self {
            socket,
            robot,
            auth,
            guard: SensorGuard::new(protocol::new_session(), max_age.as_secs_f64() * 1e6),
            stats: LinkStats::default(),
            epoch: Instant::now(),
            next_seq: 1,
            recv_buf: [0; RECV_BUF_LEN],
            send_buf: [0; MAX_FRAME_LEN],
        })
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub fn robot(&self) -> SocketAddr {
        self.robot
    }

    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }

    /// This gateway's session (random, new at every start).
    pub fn session(&self) -> u32 {
        self.guard.own_session
    }

    /// `hmac-sha256`, or `none` in the keyless loopback mode.
    pub fn auth_name(&self) -> &'static str {
        self.auth.name()
    }

    /// Waits until `deadline` for a valid sensor frame; once one arrives, also takes whatever
    /// else is already queued and returns the newest valid frame. A deadline already past still
    /// takes what is queued. Returns within a fraction of a ms of `deadline`.
    pub fn receive_newest(&mut self, deadline: Instant) -> io::Result<Option<Received>> {
        let mut newest = None;
        while newest.is_none() {
            let now = Instant::now();
            if now >= deadline {
                return Ok(self.drain_into(None));
            }
            let wait = deadline - now;
            if wait <= PRECISE_WINDOW {
                let r = self.drain_into(None);
                if r.is_some() {
                    return Ok(r);
                }
                std::thread::sleep(wait.min(PRECISE_POLL));
                continue;
            }
            self.socket.set_read_timeout(Some(wait - PRECISE_WINDOW))?;
            match self.socket.recv_from(&mut self.recv_buf) {
                Ok((n, from)) => newest = self.validate(n, from),
                Err(e) if is_timeout(&e) => {}
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(_) => self.stats.recv_errors += 1,
            }
        }
        Ok(self.drain_into(newest))
    }

    /// Processes every datagram already queued, without waiting; returns the newest valid one.
    pub fn drain(&mut self) -> io::Result<Option<Received>> {
        Ok(self.drain_into(None))
    }

    fn drain_into(&mut self, mut newest: Option<Received>) -> Option<Received> {
        if self.socket.set_nonblocking(true).is_err() {
            self.stats.recv_errors += 1;
            return newest;
        }
        loop {
            match self.socket.recv_from(&mut self.recv_buf) {
                Ok((n, from)) => {
                    if let Some(r) = self.validate(n, from) {
                        if newest.is_some() {
                            self.stats.superseded += 1;
                        }
                        newest = Some(r);
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if is_timeout(&e) => break,
                Err(_) => {
                    self.stats.recv_errors += 1;
                    break;
                }
            }
        }
        if self.socket.set_nonblocking(false).is_err() {
            self.stats.recv_errors += 1;
        }
        newest
    }

    fn validate(&mut self, n: usize, from: SocketAddr) -> Option<Received> {
        if from != self.robot {
            self.stats.foreign += 1;
            return None;
        }
        let at = Instant::now();
        let frame = match protocol::decode(&self.recv_buf[..n], &self.auth) {
            Ok(Frame::Sensor(s)) => s,
            Ok(Frame::Gateway(_)) => {
                self.stats.decode.malformed += 1;
                return None;
            }
            Err(e) => {
                self.stats.decode.count(&e);
                return None;
            }
        };
        let received_us = (at - self.epoch).as_secs_f64() * 1e6;
        match self.guard.check(&frame.header, received_us) {
            Ok(new_session) => {
                self.stats.accepted += 1;
                if new_session {
                    self.stats.sessions += 1;
                    tracing::info!(session = frame.header.session, "robot session");
                }
                Some(Received { frame, at })
            }
            Err(Reject::WrongSession) => {
                self.stats.wrong_session += 1;
                None
            }
            Err(Reject::Replayed) => {
                self.stats.replayed += 1;
                None
            }
            Err(Reject::Stale) => {
                self.stats.stale += 1;
                None
            }
        }
    }

    /// Sends a command answering `answers` (the sensor header it was computed from).
    pub fn send_command(&mut self, answers: Option<Header>, targets: &[f32; ACTION_DIM]) {
        let (answers, timestamp_us) = answered(answers);
        let header = self.next_header(timestamp_us);
        self.send(GatewayFrame::Command {
            header,
            answers,
            targets: *targets,
        });
    }

    /// Sends RELAX.
    pub fn send_relax(&mut self, answers: Option<Header>) {
        let (answers, timestamp_us) = answered(answers);
        let header = self.next_header(timestamp_us);
        self.send(GatewayFrame::Relax { header, answers });
    }

    /// Sends STOP.
    pub fn send_stop(&mut self, answers: Option<Header>) {
        let (answers, timestamp_us) = answered(answers);
        let header = self.next_header(timestamp_us);
        self.send(GatewayFrame::Stop { header, answers });
    }

    fn next_header(&mut self, timestamp_us: u64) -> Header {
        let seq = self.next_seq;
        self.next_seq = self.next_seq.wrapping_add(1);
        Header {
            session: self.guard.own_session,
            peer_session: self.guard.robot.map_or(0, |(s, _)| s),
            seq,
            timestamp_us,
        }
    }

    fn send(&mut self, frame: GatewayFrame) {
        let n = frame.encode(&mut self.send_buf, &self.auth);
        match self.socket.send_to(&self.send_buf[..n], self.robot) {
            Ok(_) => self.stats.sent += 1,
            Err(_) => self.stats.send_errors += 1,
        }
    }
}

fn answered(h: Option<Header>) -> (u32, u64) {
    h.map_or((0, 0), |h| (h.seq, h.timestamp_us))
}

fn is_timeout(e: &io::Error) -> bool {
    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut)
}

#[cfg(test)]
mod tests {
    use super::*;

    const OURS: u32 = 0x6A7E;
    const ROBOT: u32 = 0x2B07;

    fn guard(max_age_ms: f64) -> SensorGuard {
        SensorGuard::new(OURS, max_age_ms * 1e3)
    }

    fn h(seq: u32, ms: u64) -> Header {
        hs(ROBOT, seq, ms)
    }

    fn hs(session: u32, seq: u32, ms: u64) -> Header {
        Header {
            session,
            peer_session: OURS,
            seq,
            timestamp_us: ms * 1000,
        }
    }

    #[test]
    fn sequence_must_increase_and_delays_beyond_max_age_are_stale() {
        let mut g = guard(200.0);
        // Robot clock 5 s behind ours, 10 ms minimum delay.
        assert!(g.check(&h(1, 0), 5_010_000.0).unwrap());
        assert!(!g.check(&h(2, 100), 5_110_000.0).unwrap());
        assert!(matches!(
            g.check(&h(2, 200), 5_210_000.0),
            Err(Reject::Replayed)
        ));
        assert!(matches!(
            g.check(&h(1, 300), 5_310_000.0),
            Err(Reject::Replayed)
        ));
        // Sequence up but timestamp not: a bogus clock.
        assert!(matches!(
            g.check(&h(3, 100), 5_310_000.0),
            Err(Reject::Stale)
        ));
        // 250 ms later than the best delay seen: stale; 150 ms: accepted.
        assert!(matches!(
            g.check(&h(4, 300), 5_560_000.0),
            Err(Reject::Stale)
        ));
        assert!(g.check(&h(5, 400), 5_560_000.0).is_ok());
        // A faster frame lowers the estimate.
        assert!(g.check(&h(6, 500), 5_505_000.0).is_ok());
        assert!(matches!(
            g.check(&h(7, 600), 5_810_000.0),
            Err(Reject::Stale)
        ));
    }

    #[test]
    fn a_slow_robot_clock_does_not_make_frames_stale() {
        let mut g = guard(200.0);
        // The robot clock runs 500 ppm slow: after 1000 s its frames look 0.5 s late.
        for k in 0..=10_000u32 {
            let ours = k as f64 * 100_000.0;
            let robot = (ours * (1.0 - 5e-4)) as u64 / 1000;
            assert!(g.check(&h(k + 1, robot), ours).is_ok(), "frame {k}");
        }
    }

    #[test]
    fn a_rebooted_robot_is_resynced_and_its_old_session_is_a_replay() {
        let mut g = guard(200.0);
        for k in 1..=50 {
            g.check(&h(k, 100 * k as u64), 1e5 * k as f64).unwrap();
        }
        // Rebooted: new session, sequence and clock from the start, 6 s later.
        let reboot = 0x7777;
        assert!(g.check(&hs(reboot, 1, 5), 11e6).unwrap());
        assert!(!g.check(&hs(reboot, 2, 105), 11.1e6).unwrap());
        // Frames of the session it replaced are replays, even with higher numbers.
        assert!(matches!(
            g.check(&h(51, 5_100), 11.2e6),
            Err(Reject::Replayed)
        ));
        assert!(g.check(&hs(reboot, 3, 205), 11.2e6).is_ok());
        // A frame that answers another gateway session never counts, whatever its numbers.
        let mut other = hs(reboot, 9, 305);
        other.peer_session = OURS + 1;
        assert!(matches!(g.check(&other, 11.3e6), Err(Reject::WrongSession)));
        assert!(g.check(&hs(reboot, 4, 305), 11.3e6).is_ok());
    }
}
