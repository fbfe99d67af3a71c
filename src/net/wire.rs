//! The bytes of the messages that cross hosts: the same messages the processes of one host
//! exchange over iceoryx2 (commands, the policy, the local controllers, trajectories), written
//! field by field in little-endian order. Each crossing costs one copy out of shared memory on
//! the sending host and one copy into a loan on the receiving host; nothing else is converted.
//!
//! Every message starts with [`WIRE_VERSION`]; a reader refuses any other, so two binaries that
//! disagree on a layout fail loudly instead of mixing numbers (the join handshake refuses them
//! before any message flows).

use anyhow::{Result, bail};
use tt4_shared::ipc::{Command, ControllerHeader, TrajectoryHeader};
use tt4_shared::state::{ACTION_DIM, STATE_DIM};

/// Layout version of every message below.
pub const WIRE_VERSION: u32 = 1;

/// Appends little-endian fields to a buffer sized once.
struct Writer(Vec<u8>);

impl Writer {
    fn with_capacity(bytes: usize) -> Self {
        let mut w = Self(Vec::with_capacity(bytes + 4));
        w.u32(WIRE_VERSION);
        w
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64s(&mut self, values: &[f64]) {
        for v in values {
            self.0.extend_from_slice(&v.to_le_bytes());
        }
    }
    fn f32s(&mut self, values: &[f32]) {
        for v in values {
            self.0.extend_from_slice(&v.to_le_bytes());
        }
    }
    fn finish(self) -> Vec<u8> {
        self.0
    }
}

/// Reads the fields back, failing on a short or foreign message.
pub struct Reader<'a> {
    bytes: &'a [u8],
    what: &'static str,
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8], what: &'static str) -> Result<Self> {
        let mut r = Self { bytes, what };
        let version = r.u32()?;
        if version != WIRE_VERSION {
            bail!("{what} message of wire version {version}; this binary speaks {WIRE_VERSION}");
        }
        Ok(r)
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        if self.bytes.len() < n {
            bail!("{} message truncated", self.what);
        }
        let (head, rest) = self.bytes.split_at(n);
        self.bytes = rest;
        Ok(head)
    }
    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into()?))
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into()?))
    }
    /// Fills `out` with the remaining values; their count must match exactly.
    fn f64s_into(&mut self, out: &mut [f64]) -> Result<()> {
        if self.bytes.len() != 8 * out.len() {
            bail!(
                "{} message carries {} bytes for {} values",
                self.what,
                self.bytes.len(),
                out.len()
            );
        }
        for (o, c) in out.iter_mut().zip(self.bytes.chunks_exact(8)) {
            *o = f64::from_le_bytes(c.try_into()?);
        }
        self.bytes = &[];
        Ok(())
    }
    fn rest_f32s(&mut self) -> Result<Vec<f32>> {
        if !self.bytes.len().is_multiple_of(4) {
            bail!("{} message has a ragged tail", self.what);
        }
        let out = self
            .bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        self.bytes = &[];
        Ok(out)
    }
}

pub fn command(c: &Command) -> Vec<u8> {
    let mut w = Writer::with_capacity(size_of::<Command>());
    w.u64(c.seq);
    w.u64(c.policy_version);
    for v in [
        c.kind,
        c.iteration,
        c.sampling,
        c.samples_per_condition,
        c.first_sample,
        c.reserved,
    ] {
        w.u32(v);
    }
    w.u64(c.roster);
    for m in c.condition_mask {
        w.u64(m);
    }
    w.finish()
}

pub fn read_command(bytes: &[u8]) -> Result<Command> {
    let mut r = Reader::new(bytes, "command")?;
    let mut c = Command::shutdown(0);
    c.seq = r.u64()?;
    c.policy_version = r.u64()?;
    c.kind = r.u32()?;
    c.iteration = r.u32()?;
    c.sampling = r.u32()?;
    c.samples_per_condition = r.u32()?;
    c.first_sample = r.u32()?;
    c.reserved = r.u32()?;
    c.roster = r.u64()?;
    for m in c.condition_mask.iter_mut() {
        *m = r.u64()?;
    }
    Ok(c)
}

/// A policy version: (version, iteration, parameters).
pub fn policy(version: u64, iteration: u32, params: &[f32]) -> Vec<u8> {
    let mut w = Writer::with_capacity(12 + 4 * params.len());
    w.u64(version);
    w.u32(iteration);
    w.f32s(params);
    w.finish()
}

pub fn read_policy(bytes: &[u8]) -> Result<(u64, u32, Vec<f32>)> {
    let mut r = Reader::new(bytes, "policy")?;
    Ok((r.u64()?, r.u32()?, r.rest_f32s()?))
}

/// One condition's local controller (K, k, chol Σ flattened, as on iceoryx2).
pub fn controller(h: &ControllerHeader, flat: &[f64]) -> Vec<u8> {
    let mut w = Writer::with_capacity(12 + 8 * flat.len());
    w.u32(h.iteration);
    w.u32(h.condition);
    w.u32(h.horizon);
    w.f64s(flat);
    w.finish()
}

/// The (iteration, condition, horizon) of a controller message, and a reader positioned on its
/// values for [`read_values_into`].
pub fn read_controller_header(bytes: &[u8]) -> Result<(u32, u32, u32, Reader<'_>)> {
    let mut r = Reader::new(bytes, "controller")?;
    Ok((r.u32()?, r.u32()?, r.u32()?, r))
}

/// A trajectory: its header and the whole payload (X, U, O, cost).
pub fn trajectory(h: &TrajectoryHeader, payload: &[f64]) -> Vec<u8> {
    let mut w = Writer::with_capacity(88 + 8 * payload.len());
    for v in [
        h.run_id,
        h.policy_version,
        h.warmup_ns,
        h.settle_ns,
        h.rollout_ns,
    ] {
        w.u64(v);
    }
    for v in [
        h.iteration,
        h.condition,
        h.sample,
        h.worker_id,
        h.horizon,
        h.dim_o,
        h.valid,
        h.reason,
    ] {
        w.u32(v);
    }
    w.f64s(payload);
    w.finish()
}

/// The header of a trajectory message, and a reader positioned on its payload.
pub fn read_trajectory_header(bytes: &[u8]) -> Result<(TrajectoryHeader, Reader<'_>)> {
    let mut r = Reader::new(bytes, "trajectory")?;
    let mut h = TrajectoryHeader {
        run_id: r.u64()?,
        policy_version: r.u64()?,
        warmup_ns: r.u64()?,
        settle_ns: r.u64()?,
        rollout_ns: r.u64()?,
        ..Default::default()
    };
    h.iteration = r.u32()?;
    h.condition = r.u32()?;
    h.sample = r.u32()?;
    h.worker_id = r.u32()?;
    h.horizon = r.u32()?;
    h.dim_o = r.u32()?;
    h.valid = r.u32()?;
    h.reason = r.u32()?;
    h.dim_x = STATE_DIM as u32;
    h.dim_u = ACTION_DIM as u32;
    Ok((h, r))
}

/// Writes the values a reader is positioned on into `out` (a loan's payload).
pub fn read_values_into(mut r: Reader<'_>, out: &mut [f64]) -> Result<()> {
    r.f64s_into(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tt4_shared::assignment::Roster;
    use tt4_shared::ipc::SamplingMode;

    #[test]
    fn every_message_reads_back_what_was_written() {
        let mut c = Command::start_iteration(9, 3, 11, SamplingMode::LocalController, 5)
            .with_first_sample(5)
            .with_roster(Roster(0b1000_0011));
        c.assign(7, 2).unwrap();
        assert_eq!(read_command(&command(&c)).unwrap(), c);

        let params = [1.5f32, -2.0, f32::MIN_POSITIVE];
        assert_eq!(
            read_policy(&policy(4, 2, &params)).unwrap(),
            (4, 2, params.to_vec())
        );

        let h = TrajectoryHeader {
            run_id: 77,
            policy_version: 3,
            iteration: 2,
            condition: 5,
            sample: 14,
            worker_id: 9,
            horizon: 2,
            dim_o: 6,
            valid: 0,
            reason: 3,
            warmup_ns: 11,
            settle_ns: 12,
            rollout_ns: 13,
            ..Default::default()
        };
        let payload: Vec<f64> = (0..10).map(|i| i as f64 * 0.25 - 1.0).collect();
        let bytes = trajectory(&h, &payload);
        let (back, r) = read_trajectory_header(&bytes).unwrap();
        assert_eq!((back.run_id, back.sample, back.reason), (77, 14, 3));
        assert_eq!(
            (back.warmup_ns, back.settle_ns, back.rollout_ns),
            (11, 12, 13)
        );
        let mut out = vec![0.0; 10];
        read_values_into(r, &mut out).unwrap();
        assert_eq!(out, payload);
    }

    #[test]
    fn a_foreign_or_short_message_is_refused() {
        let mut bytes = command(&Command::shutdown(1));
        bytes[0] = 99;
        let e = read_command(&bytes).unwrap_err().to_string();
        assert!(e.contains("wire version 99"), "{e}");
        let bytes = command(&Command::shutdown(1));
        assert!(read_command(&bytes[..20]).is_err());
        let bytes = trajectory(&Default::default(), &[1.0, 2.0]);
        let (_, r) = read_trajectory_header(&bytes).unwrap();
        assert!(read_values_into(r, &mut [0.0; 3]).is_err());
    }
}
