//! The robot link protocol, version 1 (`docs/robot-protocol.md`): fixed-size little-endian UDP
//! frames with magic, version, type, sequence number, timestamp, payload and CRC-32.
//!
//! Encoding writes into a caller-provided buffer and decoding reads borrowed bytes: neither
//! allocates, so both run inside the 10 Hz cycle. Decoding checks, in this order: length, magic,
//! version, CRC, type, reserved bits, the type's exact length and finite floats; each failure has
//! its own [`DecodeError`] so the link can count it.

use tt4_shared::state::{ACTION_DIM, RODS};

/// First four bytes of every frame: ASCII `TT4L`.
pub const MAGIC: [u8; 4] = *b"TT4L";
/// The protocol version this build speaks.
pub const VERSION: u8 = 1;
/// Bytes before the payload: magic 4, version 1, type 1, reserved 2, sequence 4, timestamp 8.
pub const HEADER_LEN: usize = 20;
/// Bytes of the trailing CRC-32.
pub const CRC_LEN: usize = 4;
/// Payload of a sensor frame: 6 accelerations, 24 encoders (f32), status (u32), battery (f32).
pub const SENSOR_PAYLOAD_LEN: usize = 4 * RODS + 4 * ACTION_DIM + 4 + 4;
/// Payload of a command frame: answered sequence (u32) and 24 targets (f32).
pub const COMMAND_PAYLOAD_LEN: usize = 4 + 4 * ACTION_DIM;
/// Payload of RELAX and STOP: the answered sequence (u32).
pub const SIGNAL_PAYLOAD_LEN: usize = 4;
/// The largest frame (a sensor frame).
pub const MAX_FRAME_LEN: usize = HEADER_LEN + SENSOR_PAYLOAD_LEN + CRC_LEN;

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
            + CRC_LEN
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
    /// Per-sender sequence number: starts at 1, +1 for every frame sent.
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
    kind: FrameType,
    header: Header,
    payload: impl FnOnce(&mut Writer<'_>),
) -> usize {
    let len = kind.frame_len();
    let mut w = Writer { buf, at: 0 };
    w.bytes(&MAGIC);
    w.bytes(&[VERSION, kind as u8, 0, 0]);
    w.u32(header.seq);
    w.bytes(&header.timestamp_us.to_le_bytes());
    payload(&mut w);
    debug_assert_eq!(w.at, len - CRC_LEN);
    let crc = crc32fast::hash(&buf[..len - CRC_LEN]);
    buf[len - CRC_LEN..len].copy_from_slice(&crc.to_le_bytes());
    len
}

impl SensorFrame {
    /// Writes the frame into `buf`; returns its length.
    pub fn encode(&self, buf: &mut [u8; MAX_FRAME_LEN]) -> usize {
        write_frame(buf, FrameType::Sensor, self.header, |w| {
            self.acc.iter().for_each(|&a| w.f32(a));
            self.encoders.iter().for_each(|&e| w.f32(e));
            w.u32(self.status);
            w.f32(self.battery_v);
        })
    }
}

impl GatewayFrame {
    /// Writes the frame into `buf`; returns its length.
    pub fn encode(&self, buf: &mut [u8; MAX_FRAME_LEN]) -> usize {
        match self {
            Self::Command {
                header,
                answers,
                targets,
            } => write_frame(buf, FrameType::Command, *header, |w| {
                w.u32(*answers);
                targets.iter().for_each(|&t| w.f32(t));
            }),
            Self::Relax { header, answers } => {
                write_frame(buf, FrameType::Relax, *header, |w| w.u32(*answers))
            }
            Self::Stop { header, answers } => {
                write_frame(buf, FrameType::Stop, *header, |w| w.u32(*answers))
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

/// Decodes and validates one datagram.
pub fn decode(b: &[u8]) -> Result<Frame, DecodeError> {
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
    let body = b.len() - CRC_LEN;
    if crc32fast::hash(&b[..body]) != u32_at(b, body) {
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
    let header = Header {
        seq: u32_at(b, 8),
        timestamp_us: u64::from_le_bytes(b[12..20].try_into().expect("8 bytes")),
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
mod tests {
    use super::*;

    fn sensor() -> SensorFrame {
        SensorFrame {
            header: Header {
                seq: 7,
                timestamp_us: 1_234_567,
            },
            acc: [5.5, -5.5, 1.0, 2.0, 3.0, -4.0],
            encoders: std::array::from_fn(|i| 0.5 + 0.001 * i as f32),
            status: status::EMULATED,
            battery_v: 12.3,
        }
    }

    #[test]
    fn frames_round_trip_with_their_documented_lengths() {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let s = sensor();
        let n = s.encode(&mut buf);
        assert_eq!(n, 152);
        assert_eq!(decode(&buf[..n]), Ok(Frame::Sensor(s)));
        let c = GatewayFrame::Command {
            header: Header {
                seq: 3,
                timestamp_us: 99,
            },
            answers: 7,
            targets: [0.6; ACTION_DIM],
        };
        let n = c.encode(&mut buf);
        assert_eq!(n, 124);
        assert_eq!(decode(&buf[..n]), Ok(Frame::Gateway(c)));
        for f in [
            GatewayFrame::Relax {
                header: Header::default(),
                answers: 0,
            },
            GatewayFrame::Stop {
                header: Header::default(),
                answers: 4,
            },
        ] {
            let n = f.encode(&mut buf);
            assert_eq!(n, 28);
            assert_eq!(decode(&buf[..n]), Ok(Frame::Gateway(f)));
        }
    }

    #[test]
    fn the_wire_layout_is_little_endian_as_documented() {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = sensor().encode(&mut buf);
        assert_eq!(&buf[..8], b"TT4L\x01\x01\x00\x00");
        assert_eq!(&buf[8..12], &7u32.to_le_bytes());
        assert_eq!(&buf[12..20], &1_234_567u64.to_le_bytes());
        assert_eq!(&buf[20..24], &5.5f32.to_le_bytes());
        let crc = crc32fast::hash(&buf[..n - 4]);
        assert_eq!(&buf[n - 4..n], &crc.to_le_bytes());
    }

    #[test]
    fn the_crc_and_the_example_frame_of_the_spec_match() {
        // docs/robot-protocol.md: CRC-32/ISO-HDLC (zlib) and its RELAX example.
        assert_eq!(crc32fast::hash(b"123456789"), 0xCBF4_3926);
        let mut buf = [0u8; MAX_FRAME_LEN];
        let relax = GatewayFrame::Relax {
            header: Header {
                seq: 1,
                timestamp_us: 0,
            },
            answers: 0,
        };
        let n = relax.encode(&mut buf);
        let hex: Vec<String> = buf[..n].iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(
            hex.join(" "),
            "54 54 34 4c 01 03 00 00 01 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 d8 c8 ee 41"
        );
    }

    #[test]
    fn every_corruption_is_named() {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = sensor().encode(&mut buf);
        let good = buf;
        assert_eq!(decode(&good[..27]), Err(DecodeError::TooShort(27)));
        let mut b = good;
        b[0] = b'X';
        assert_eq!(decode(&b[..n]), Err(DecodeError::BadMagic));
        b = good;
        b[4] = 2;
        assert_eq!(decode(&b[..n]), Err(DecodeError::WrongVersion(2)));
        b = good;
        b[30] ^= 0x10;
        assert_eq!(decode(&b[..n]), Err(DecodeError::BadCrc));
        // Re-sealed with a valid CRC, the structural checks still apply.
        let reseal = |b: &mut [u8; MAX_FRAME_LEN], len: usize| {
            let crc = crc32fast::hash(&b[..len - 4]);
            b[len - 4..len].copy_from_slice(&crc.to_le_bytes());
        };
        b = good;
        b[5] = 9;
        reseal(&mut b, n);
        assert_eq!(decode(&b[..n]), Err(DecodeError::UnknownType(9)));
        b = good;
        b[7] = 1;
        reseal(&mut b, n);
        assert_eq!(decode(&b[..n]), Err(DecodeError::Reserved));
        b = good;
        reseal(&mut b, n - 4);
        let err = decode(&b[..n - 4]);
        assert_eq!(
            err,
            Err(DecodeError::WrongLength {
                got: n - 4,
                expected: n
            })
        );
        b = good;
        b[20..24].copy_from_slice(&f32::NAN.to_le_bytes());
        reseal(&mut b, n);
        assert_eq!(decode(&b[..n]), Err(DecodeError::NonFinite));
    }
}
