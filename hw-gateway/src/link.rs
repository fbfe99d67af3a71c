//! The gateway's end of the UDP link: one socket, the robot's address, validation of every
//! datagram and the counters of what was dropped and why.
//!
//! A datagram is accepted only if it comes from the configured robot address, decodes as a valid
//! sensor frame ([`crate::protocol::decode`]), has a sequence number above the last accepted one
//! (anything else is a replay) and is fresh. Freshness uses the robot's timestamps without a
//! shared clock: the smallest seen `receive time − robot timestamp` estimates the clock offset
//! plus the minimum one-way delay, and a frame whose delay exceeds that by more than `max_age`
//! is stale. The estimate may rise by [`CLOCK_DRIFT_ALLOWANCE`] so a slow robot clock does not
//! make every frame look late. Timestamps must also increase with the sequence number.
//!
//! The socket is not `connect()`ed: the kernel would then drop foreign datagrams silently, and
//! the gateway must count them.

use crate::protocol::{self, DecodeError, Frame, GatewayFrame, Header, MAX_FRAME_LEN, SensorFrame};
use std::io::{self, ErrorKind};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};
use tt4_shared::state::ACTION_DIM;

/// How fast the clock-offset estimate may rise (µs per µs): 1000 ppm, 20× a typical crystal.
pub const CLOCK_DRIFT_ALLOWANCE: f64 = 1e-3;

/// Receive buffer: anything longer than the largest frame is malformed whatever it holds.
const RECV_BUF_LEN: usize = 512;

/// What the link saw (counts of datagrams).
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkStats {
    /// Valid sensor frames.
    pub accepted: u64,
    /// Valid frames replaced by a newer one before a cycle used them.
    pub superseded: u64,
    /// Datagrams from any address other than the robot's.
    pub foreign: u64,
    /// Too short or long, bad magic, unknown or unexpected type, reserved bits, non-finite floats.
    pub malformed: u64,
    pub bad_crc: u64,
    pub wrong_version: u64,
    /// Sequence number not above the last accepted one.
    pub replayed: u64,
    /// Older than `max_age`, or a timestamp not above the last accepted one.
    pub stale: u64,
    /// Frames sent to the robot.
    pub sent: u64,
    pub send_errors: u64,
    pub recv_errors: u64,
}

impl LinkStats {
    /// Datagrams dropped for any reason.
    pub fn dropped(&self) -> u64 {
        self.foreign
            + self.malformed
            + self.bad_crc
            + self.wrong_version
            + self.replayed
            + self.stale
    }
}

/// Replay and freshness state of the robot's sensor stream.
#[derive(Clone, Debug)]
struct SensorGuard {
    last_seq: Option<u32>,
    last_timestamp_us: u64,
    /// Estimate of (gateway clock − robot clock + minimum delay), µs, and when it was set.
    offset: Option<(f64, f64)>,
    max_age_us: f64,
}

enum Reject {
    Replayed,
    Stale,
}

impl SensorGuard {
    fn check(&mut self, h: &Header, received_us: f64) -> Result<(), Reject> {
        if self.last_seq.is_some_and(|s| h.seq <= s) {
            return Err(Reject::Replayed);
        }
        if self.last_seq.is_some() && h.timestamp_us <= self.last_timestamp_us {
            return Err(Reject::Stale);
        }
        let raw = received_us - h.timestamp_us as f64;
        let offset = match self.offset {
            Some((o, at)) => (o + CLOCK_DRIFT_ALLOWANCE * (received_us - at)).min(raw),
            None => raw,
        };
        if raw - offset > self.max_age_us {
            return Err(Reject::Stale);
        }
        self.offset = Some((offset, received_us));
        self.last_seq = Some(h.seq);
        self.last_timestamp_us = h.timestamp_us;
        Ok(())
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
    guard: SensorGuard,
    stats: LinkStats,
    epoch: Instant,
    next_seq: u32,
    recv_buf: [u8; RECV_BUF_LEN],
    send_buf: [u8; MAX_FRAME_LEN],
}

impl RobotLink {
    /// Binds `bind` and talks to the robot at `robot`; frames older than `max_age` are stale.
    pub fn bind(bind: SocketAddr, robot: SocketAddr, max_age: Duration) -> io::Result<Self> {
        let socket = UdpSocket::bind(bind)?;
        Ok(Self {
            socket,
            robot,
            guard: SensorGuard {
                last_seq: None,
                last_timestamp_us: 0,
                offset: None,
                max_age_us: max_age.as_secs_f64() * 1e6,
            },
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

    /// Waits until `deadline` for a valid sensor frame; once one arrives, also takes whatever
    /// else is already queued and returns the newest valid frame. A deadline already past still
    /// takes what is queued.
    pub fn receive_newest(&mut self, deadline: Instant) -> io::Result<Option<Received>> {
        let mut newest = None;
        while newest.is_none() {
            let now = Instant::now();
            if now >= deadline {
                return Ok(self.drain_into(None));
            }
            self.socket.set_read_timeout(Some(deadline - now))?;
            match self.socket.recv_from(&mut self.recv_buf) {
                Ok((n, from)) => newest = self.validate(n, from),
                Err(e) if is_timeout(&e) => return Ok(None),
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
        let frame = match protocol::decode(&self.recv_buf[..n]) {
            Ok(Frame::Sensor(s)) => s,
            Ok(Frame::Gateway(_)) => {
                self.stats.malformed += 1;
                return None;
            }
            Err(DecodeError::BadCrc) => {
                self.stats.bad_crc += 1;
                return None;
            }
            Err(DecodeError::WrongVersion(_)) => {
                self.stats.wrong_version += 1;
                return None;
            }
            Err(_) => {
                self.stats.malformed += 1;
                return None;
            }
        };
        let received_us = (at - self.epoch).as_secs_f64() * 1e6;
        match self.guard.check(&frame.header, received_us) {
            Ok(()) => {
                self.stats.accepted += 1;
                Some(Received { frame, at })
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
        Header { seq, timestamp_us }
    }

    fn send(&mut self, frame: GatewayFrame) {
        let n = frame.encode(&mut self.send_buf);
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

    fn guard(max_age_ms: f64) -> SensorGuard {
        SensorGuard {
            last_seq: None,
            last_timestamp_us: 0,
            offset: None,
            max_age_us: max_age_ms * 1e3,
        }
    }

    fn h(seq: u32, ms: u64) -> Header {
        Header {
            seq,
            timestamp_us: ms * 1000,
        }
    }

    #[test]
    fn sequence_must_increase_and_delays_beyond_max_age_are_stale() {
        let mut g = guard(200.0);
        // Robot clock 5 s behind ours, 10 ms minimum delay.
        assert!(g.check(&h(1, 0), 5_010_000.0).is_ok());
        assert!(g.check(&h(2, 100), 5_110_000.0).is_ok());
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
}
