//! The robot link protocol, version 2 (`docs/robot-protocol.md`): fixed-size little-endian UDP
//! frames with magic, version, type, the sender's session, the peer session it answers,
//! sequence number, timestamp, payload, authentication tag ([`crate::auth`]) and CRC-32.
//!
//! Encoding writes into a caller-provided buffer and decoding reads borrowed bytes: neither
//! allocates, so both run inside the 10 Hz cycle. Decoding checks, in this order: length, magic,
//! version, CRC, type, reserved bits, the type's exact length, the tag and finite floats; each
//! failure has its own [`DecodeError`] so the link can count it. The tag is checked before any
//! payload field is read: nothing from a sender without the key is interpreted.

use crate::auth::{Auth, TAG_LEN};
use tt4_shared::state::{ACTION_DIM, RODS};

/// First four bytes of every frame: ASCII `TT4L`.
pub const MAGIC: [u8; 4] = *b"TT4L";
/// The protocol version this build speaks.
pub const VERSION: u8 = 2;
/// Bytes before the payload: magic 4, version 1, type 1, reserved 2, session 4, peer session 4,
/// sequence 4, timestamp 8.
pub const HEADER_LEN: usize = 28;
/// Bytes of the trailing CRC-32.
pub const CRC_LEN: usize = 4;
/// Bytes after the payload: the tag, then the CRC-32.
pub const TRAILER_LEN: usize = TAG_LEN + CRC_LEN;
/// Payload of a sensor frame: 6 accelerations, 24 encoders (f32), status (u32), battery (f32).
pub const SENSOR_PAYLOAD_LEN: usize = 4 * RODS + 4 * ACTION_DIM + 4 + 4;
/// Payload of a command frame: answered sequence (u32) and 24 targets (f32).
pub const COMMAND_PAYLOAD_LEN: usize = 4 + 4 * ACTION_DIM;
/// Payload of RELAX and STOP: the answered sequence (u32).
pub const SIGNAL_PAYLOAD_LEN: usize = 4;
/// The largest frame (a sensor frame).
pub const MAX_FRAME_LEN: usize = HEADER_LEN + SENSOR_PAYLOAD_LEN + TRAILER_LEN;

/// Status bits of a sensor frame.
pub mod status {
    /// The robot is executing RELAX (every motor driven to its nominal rest length).
    pub const RELAXED: u32 = 1 << 0;
    /// The robot is stopped (every motor holds its position).
    pub const STOPPED: u32 = 1 << 1;
    /// The battery is below its warning voltage.
    pub const BATTERY_LOW: u32 = 1 << 2;
    /// The frame comes from the emulator, not from hardware.
    pub const EMULATED: u32 = 1 << 3;
    /// Emulator only: the simulator blew up and the robot no longer moves.
    pub const SIM_INVALID: u32 = 1 << 4;
}

/// Frame types (byte 5).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum FrameType {
    /// Robot → gateway: IMU readings, encoders, status, battery.
    Sensor = 1,
    /// Gateway → robot: 24 motor targets (rest lengths, m).
    Command = 2,
    /// Gateway → robot: drive every motor to its nominal rest length and hold it there.
    Relax = 3,
    /// Gateway → robot: hold every motor where it is.
    Stop = 4,
}

impl FrameType {
    fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            1 => Self::Sensor,
            2 => Self::Command,
            3 => Self::Relax,
            4 => Self::Stop,
            _ => return None,
        })
    }

    /// Exact length of a frame of this type (bytes).
    pub const fn frame_len(self) -> usize {
        HEADER_LEN
            + TRAILER_LEN
            + match self {
                Self::Sensor => SENSOR_PAYLOAD_LEN,
                Self::Command => COMMAND_PAYLOAD_LEN,
                Self::Relax | Self::Stop => SIGNAL_PAYLOAD_LEN,
            }
    }
}

/// Fields every frame carries.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Header {
    /// The sender's session: random and non-zero, new at every start of the sender, so that its
    /// sequence numbers may restart (a rebooted robot) without looking replayed.
    pub session: u32,
    /// The session of the newest frame the sender accepted from its peer (0: none yet). A frame
    /// counts only if this is the receiver's own session: it was made after the receiver
    /// started, so no recording from an earlier session can pass for it.
    pub peer_session: u32,
    /// Per-sender sequence number within the session: starts at 1, +1 for every frame sent.
    pub seq: u32,
    /// Sensor frames: the robot clock at sampling (µs since robot start). Gateway frames: the
    /// timestamp of the sensor frame they answer (0 for none), so the robot can time the loop.
    pub timestamp_us: u64,
}

/// One sensor frame: what the robot measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorFrame {
    pub header: Header,
    /// Rod-axis specific force of each rod IMU (m/s²): +g·cos(axis, up) at rest.
    pub acc: [f32; RODS],
    /// Motor encoder positions as rest lengths (m), in cable order.
    pub encoders: [f32; ACTION_DIM],
    /// [`status`] bits.
    pub status: u32,
    /// Battery voltage (V).
    pub battery_v: f32,
}

/// A gateway → robot frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GatewayFrame {
    /// Motor targets (rest lengths, m) computed from sensor frame `answers`.
    Command {
        header: Header,
        answers: u32,
        targets: [f32; ACTION_DIM],
    },
    Relax {
        header: Header,
        answers: u32,
    },
    Stop {
        header: Header,
        answers: u32,
    },
}

impl GatewayFrame {
    pub fn header(&self) -> Header {
        match *self {
            Self::Command { header, .. }
            | Self::Relax { header, .. }
            | Self::Stop { header, .. } => header,
        }
    }
}

/// Any decoded frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Frame {
    Sensor(SensorFrame),
    Gateway(GatewayFrame),
}

/// A random non-zero session id from the operating system's generator.
pub fn new_session() -> u32 {
    use rand::TryRngCore;
    loop {
        let id = rand::rngs::OsRng
            .try_next_u32()
            .expect("the operating system's random number generator");
        if id != 0 {
            return id;
        }
    }
}

/// Datagrams refused by [`decode`] or for being the other end's frame type, counted alike by
/// the gateway's link and the robot.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct DecodeRejects {
    /// Too short or long, bad magic, unknown or unexpected type, reserved bits, non-finite floats.
    pub malformed: u64,
    pub bad_crc: u64,
    pub wrong_version: u64,
    /// A tag that does not verify under the key: made without it (or for another key).
    pub unauthenticated: u64,
}

impl DecodeRejects {
    /// Counts one datagram that [`decode`] refused.
    pub fn count(&mut self, e: &DecodeError) {
        match e {
            DecodeError::BadCrc => self.bad_crc += 1,
            DecodeError::WrongVersion(_) => self.wrong_version += 1,
            DecodeError::Unauthenticated => self.unauthenticated += 1,
            _ => self.malformed += 1,
        }
    }

    pub fn total(&self) -> u64 {
        self.malformed + self.bad_crc + self.wrong_version + self.unauthenticated
    }
}

/// Why a datagram is not a valid frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("{0} bytes: shorter than any frame")]
    TooShort(usize),
    #[error("bad magic")]
    BadMagic,
    #[error("protocol version {0}, this build speaks {VERSION}")]
    WrongVersion(u8),
    #[error("CRC-32 mismatch")]
    BadCrc,
    #[error("unknown frame type {0}")]
    UnknownType(u8),
    #[error("reserved bytes are not zero")]
    Reserved,
    #[error("{got} bytes for a frame of {expected}")]
    WrongLength { got: usize, expected: usize },
    #[error("the authentication tag does not verify")]
    Unauthenticated,
    #[error("a float field is NaN or infinite")]
    NonFinite,
}

/// Little-endian cursor over a frame being written.
struct Writer<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Writer<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.at..self.at + b.len()].copy_from_slice(b);
        self.at += b.len();
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.bytes(&v.to_le_bytes());
    }
}

fn write_frame(
    buf: &mut [u8; MAX_FRAME_LEN],
    auth: &Auth,
    kind: FrameType,
    header: Header,
    payload: impl FnOnce(&mut Writer<'_>),
) -> usize {
    let len = kind.frame_len();
    let body = len - TRAILER_LEN;
    let mut w = Writer { buf, at: 0 };
    w.bytes(&MAGIC);
    w.bytes(&[VERSION, kind as u8, 0, 0]);
    w.u32(header.session);
    w.u32(header.peer_session);
    w.u32(header.seq);
    w.bytes(&header.timestamp_us.to_le_bytes());
    payload(&mut w);
    debug_assert_eq!(w.at, body);
    let tag = auth.tag(&buf[..body]);
    buf[body..body + TAG_LEN].copy_from_slice(&tag);
    let crc = crc32fast::hash(&buf[..len - CRC_LEN]);
    buf[len - CRC_LEN..len].copy_from_slice(&crc.to_le_bytes());
    len
}

impl SensorFrame {
    /// Writes the frame, sealed by `auth`, into `buf`; returns its length.
    pub fn encode(&self, buf: &mut [u8; MAX_FRAME_LEN], auth: &Auth) -> usize {
        write_frame(buf, auth, FrameType::Sensor, self.header, |w| {
            self.acc.iter().for_each(|&a| w.f32(a));
            self.encoders.iter().for_each(|&e| w.f32(e));
            w.u32(self.status);
            w.f32(self.battery_v);
        })
    }
}

impl GatewayFrame {
    /// Writes the frame, sealed by `auth`, into `buf`; returns its length.
    pub fn encode(&self, buf: &mut [u8; MAX_FRAME_LEN], auth: &Auth) -> usize {
        match self {
            Self::Command {
                header,
                answers,
                targets,
            } => write_frame(buf, auth, FrameType::Command, *header, |w| {
                w.u32(*answers);
                targets.iter().for_each(|&t| w.f32(t));
            }),
            Self::Relax { header, answers } => {
                write_frame(buf, auth, FrameType::Relax, *header, |w| w.u32(*answers))
            }
            Self::Stop { header, answers } => {
                write_frame(buf, auth, FrameType::Stop, *header, |w| w.u32(*answers))
            }
        }
    }
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

/// Decodes and validates one datagram; its tag must verify under `auth`.
pub fn decode(b: &[u8], auth: &Auth) -> Result<Frame, DecodeError> {
    let smallest = FrameType::Relax.frame_len();
    if b.len() < smallest {
        return Err(DecodeError::TooShort(b.len()));
    }
    if b[..4] != MAGIC {
        return Err(DecodeError::BadMagic);
    }
    // A different version may lay out (and checksum) its frames differently: reject it first.
    if b[4] != VERSION {
        return Err(DecodeError::WrongVersion(b[4]));
    }
    let crc_at = b.len() - CRC_LEN;
    if crc32fast::hash(&b[..crc_at]) != u32_at(b, crc_at) {
        return Err(DecodeError::BadCrc);
    }
    let kind = FrameType::from_byte(b[5]).ok_or(DecodeError::UnknownType(b[5]))?;
    if b[6] != 0 || b[7] != 0 {
        return Err(DecodeError::Reserved);
    }
    if b.len() != kind.frame_len() {
        return Err(DecodeError::WrongLength {
            got: b.len(),
            expected: kind.frame_len(),
        });
    }
    let body = b.len() - TRAILER_LEN;
    if !auth.verify(&b[..body], &b[body..body + TAG_LEN]) {
        return Err(DecodeError::Unauthenticated);
    }
    let header = Header {
        session: u32_at(b, 8),
        peer_session: u32_at(b, 12),
        seq: u32_at(b, 16),
        timestamp_us: u64::from_le_bytes(b[20..28].try_into().expect("8 bytes")),
    };
    let p = HEADER_LEN;
    Ok(match kind {
        FrameType::Sensor => {
            let acc: [f32; RODS] = std::array::from_fn(|i| f32_at(b, p + 4 * i));
            let e0 = p + 4 * RODS;
            let encoders: [f32; ACTION_DIM] = std::array::from_fn(|i| f32_at(b, e0 + 4 * i));
            let s0 = e0 + 4 * ACTION_DIM;
            let battery_v = f32_at(b, s0 + 4);
            let finite = acc.iter().chain(&encoders).all(|v| v.is_finite());
            if !finite || !battery_v.is_finite() {
                return Err(DecodeError::NonFinite);
            }
            Frame::Sensor(SensorFrame {
                header,
                acc,
                encoders,
                status: u32_at(b, s0),
                battery_v,
            })
        }
        FrameType::Command => {
            let targets: [f32; ACTION_DIM] = std::array::from_fn(|i| f32_at(b, p + 4 + 4 * i));
            if !targets.iter().all(|v| v.is_finite()) {
                return Err(DecodeError::NonFinite);
            }
            Frame::Gateway(GatewayFrame::Command {
                header,
                answers: u32_at(b, p),
                targets,
            })
        }
        FrameType::Relax => Frame::Gateway(GatewayFrame::Relax {
            header,
            answers: u32_at(b, p),
        }),
        FrameType::Stop => Frame::Gateway(GatewayFrame::Stop {
            header,
            answers: u32_at(b, p),
        }),
    })
}

#[cfg(test)]
mod tests;
