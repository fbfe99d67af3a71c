//! `tt4-cluster bench ipc`: handoff latency of one 50-step trajectory (header + X, U, O, cost,
//! dO = 6, 50 KB) from a worker thread to a learner thread, each with its own iceoryx2 node,
//! versus the same data serialised (little-endian bytes) over a Unix domain socket pair.
//!
//! Latency of one handoff = from just before the writer starts producing the message (loan, or
//! serialisation) until the reader, woken by the event (or the socket), has read every value.
//! The reader then acknowledges, so handoffs never queue behind each other; the ack is not timed.

use super::trajectory::{TrajectoryHeader, TrajectoryLayout};
use super::{
    EVENT_DATA, IpcError, RunDomain, TrajectoryPublisher, TrajectorySubscriber, iox, now_unix_ns,
};
use serde::Serialize;
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::mpsc;
use std::time::Duration;
use tt4_model::state::{ACTION_DIM, STATE_DIM};

/// Horizon of the benchmark trajectory.
pub const BENCH_HORIZON: usize = 50;
/// Observation dimension of the benchmark trajectory.
pub const BENCH_DIM_O: usize = 6;
/// Handoffs run before measuring (page faults, connection set-up).
const WARMUP: usize = 20;
/// Longest wait for one handoff before the benchmark gives up.
const STALL: Duration = Duration::from_secs(10);
/// Service of the reader's acknowledgements.
const ACK_SERVICE: &str = "tt4/bench/ack";

/// Median and 99th percentile of one transport.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencyStats {
    /// Median latency (µs).
    pub p50_us: f64,
    /// 99th-percentile latency (µs).
    pub p99_us: f64,
}

/// Result of `tt4-cluster bench ipc`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct IpcBenchReport {
    /// Zero-copy handoff through iceoryx2 (loan, write in place, send, event wake-up, read).
    pub iceoryx2: LatencyStats,
    /// Serialise, write to a Unix stream socket, read, deserialise.
    pub socket: LatencyStats,
}

/// Measures `samples` handoffs through each transport (at least 1).
pub fn run(samples: usize) -> Result<IpcBenchReport, IpcError> {
    let samples = samples.max(1);
    let source = Trajectory::synthetic();
    let domain = RunDomain::isolated("benchipc");
    let iceoryx2 = iceoryx2_latencies(&domain, &source, samples);
    // SAFETY: the domain is private to this call and both of its nodes are gone.
    unsafe { domain.remove_node_counter() };
    Ok(IpcBenchReport {
        iceoryx2: stats(iceoryx2?),
        socket: stats(socket_latencies(&source, samples)?),
    })
}

/// The rollout output the writer hands off.
struct Trajectory {
    x: Vec<f64>,
    u: Vec<f64>,
    o: Vec<f64>,
    cost: Vec<f64>,
}

impl Trajectory {
    fn synthetic() -> Self {
        let layout = layout();
        let ramp = |n: usize, scale: f64| (0..n).map(|i| (i as f64 * scale).sin()).collect();
        Self {
            x: ramp(layout.x().len(), 0.01),
            u: ramp(layout.u().len(), 0.02),
            o: ramp(layout.o().len(), 0.03),
            cost: ramp(layout.cost().len(), 0.04),
        }
    }

    fn header(&self, sample: u32) -> TrajectoryHeader {
        TrajectoryHeader {
            horizon: BENCH_HORIZON as u32,
            dim_x: STATE_DIM as u32,
            dim_u: ACTION_DIM as u32,
            dim_o: BENCH_DIM_O as u32,
            sample,
            ..TrajectoryHeader::default()
        }
    }
}

fn layout() -> TrajectoryLayout {
    TrajectoryLayout {
        horizon: BENCH_HORIZON,
        dim_o: BENCH_DIM_O,
    }
}

fn stats(mut latencies_us: Vec<f64>) -> LatencyStats {
    latencies_us.sort_by(f64::total_cmp);
    let at = |q: f64| {
        let i = ((latencies_us.len() - 1) as f64 * q).round() as usize;
        latencies_us[i]
    };
    LatencyStats {
        p50_us: at(0.50),
        p99_us: at(0.99),
    }
}

fn elapsed_us(since_unix_ns: u64) -> f64 {
    now_unix_ns().saturating_sub(since_unix_ns) as f64 * 1e-3
}

/// Reads every value, as the learner would, so the read cannot be optimised away.
fn checksum(parts: [&[f64]; 4]) -> f64 {
    parts.iter().flat_map(|p| p.iter()).sum()
}

fn iceoryx2_latencies(
    domain: &RunDomain,
    source: &Trajectory,
    samples: usize,
) -> Result<Vec<f64>, IpcError> {
    let total = WARMUP + samples;
    let (ready_tx, ready_rx) = mpsc::channel();
    let reader_domain = domain.clone();
    let reader = std::thread::spawn(move || -> Result<Vec<f64>, IpcError> {
        let node = reader_domain.create_node("bench-learner")?;
        let subscriber = TrajectorySubscriber::new(&node, &reader_domain)?;
        let ack =
            super::names::open_event(&node, ACK_SERVICE, reader_domain.ipc().workers_events())?
                .notifier_builder()
                .default_event_id(EVENT_DATA)
                .create()
                .map_err(iox("creating ack notifier"))?;
        let _ = ready_tx.send(());
        let mut latencies = Vec::with_capacity(samples);
        let mut sink = 0.0;
        for i in 0..total {
            let sample = subscriber.receive_timeout(STALL)?.ok_or_else(stalled)?;
            sink += checksum([sample.x(), sample.u(), sample.o(), sample.cost()]);
            let latency = elapsed_us(sample.header().loaned_unix_ns);
            drop(sample);
            if i >= WARMUP {
                latencies.push(latency);
            }
            ack.notify().map_err(iox("acknowledging"))?;
        }
        std::hint::black_box(sink);
        Ok(latencies)
    });
    let node = domain.create_node("bench-worker")?;
    let publisher = TrajectoryPublisher::new(&node, domain, BENCH_HORIZON, BENCH_DIM_O)?;
    let ack = super::names::open_event(&node, ACK_SERVICE, domain.ipc().workers_events())?
        .listener_builder()
        .create()
        .map_err(iox("creating ack listener"))?;
    ready_rx.recv_timeout(STALL).map_err(|_| stalled())?;
    for i in 0..total {
        // loan() stamps the header: the timed span starts here.
        let mut loan = publisher.loan(source.header(i as u32))?;
        let views = loan.buffers();
        views.x.copy_from_slice(&source.x);
        views.u.copy_from_slice(&source.u);
        views.o.copy_from_slice(&source.o);
        views.cost.copy_from_slice(&source.cost);
        loan.send()?;
        let acks = ack
            .timed_wait(|_| {}, STALL)
            .map_err(iox("waiting for ack"))?;
        if acks == 0 {
            return Err(stalled());
        }
    }
    reader.join().map_err(|_| thread_panicked())?
}

fn socket_latencies(source: &Trajectory, samples: usize) -> Result<Vec<f64>, IpcError> {
    let (mut writer, mut reader_end) = UnixStream::pair()?;
    writer.set_read_timeout(Some(STALL))?;
    reader_end.set_read_timeout(Some(STALL))?;
    let total = WARMUP + samples;
    let reader = std::thread::spawn(move || -> Result<Vec<f64>, IpcError> {
        let mut latencies = Vec::with_capacity(samples);
        let mut bytes = Vec::new();
        let mut decoded = Decoded::default();
        let mut sink = 0.0;
        for i in 0..total {
            let mut len = [0u8; 8];
            reader_end.read_exact(&mut len)?;
            bytes.resize(u64::from_le_bytes(len) as usize, 0);
            reader_end.read_exact(&mut bytes)?;
            let header = decoded.decode(&bytes)?;
            sink += checksum([&decoded.x, &decoded.u, &decoded.o, &decoded.cost]);
            if i >= WARMUP {
                latencies.push(elapsed_us(header.loaned_unix_ns));
            }
            reader_end.write_all(&[1])?;
        }
        std::hint::black_box(sink);
        Ok(latencies)
    });
    let mut bytes = Vec::new();
    for i in 0..total {
        let mut header = source.header(i as u32);
        header.loaned_unix_ns = now_unix_ns();
        encode(&header, source, &mut bytes);
        writer.write_all(&bytes)?;
        let mut ack = [0u8; 1];
        writer.read_exact(&mut ack)?;
    }
    reader.join().map_err(|_| thread_panicked())?
}

/// Header fields in declaration order (u64 then u32, little-endian).
fn header_words(h: &TrajectoryHeader) -> ([u64; 6], [u32; 10]) {
    (
        [
            h.run_id,
            h.policy_version,
            h.loaned_unix_ns,
            h.warmup_ns,
            h.settle_ns,
            h.rollout_ns,
        ],
        [
            h.iteration,
            h.condition,
            h.sample,
            h.worker_id,
            h.horizon,
            h.dim_x,
            h.dim_u,
            h.dim_o,
            h.valid,
            h.reason,
        ],
    )
}

/// Length prefix (u64) + header + X, U, O, cost as little-endian f64.
fn encode(header: &TrajectoryHeader, t: &Trajectory, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&0u64.to_le_bytes());
    let (wide, narrow) = header_words(header);
    wide.iter()
        .for_each(|w| out.extend_from_slice(&w.to_le_bytes()));
    narrow
        .iter()
        .for_each(|w| out.extend_from_slice(&w.to_le_bytes()));
    for v in t.x.iter().chain(&t.u).chain(&t.o).chain(&t.cost) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let len = (out.len() - 8) as u64;
    out[..8].copy_from_slice(&len.to_le_bytes());
}

/// The reader's owned copy of a deserialised trajectory (buffers reused across messages).
#[derive(Default)]
struct Decoded {
    x: Vec<f64>,
    u: Vec<f64>,
    o: Vec<f64>,
    cost: Vec<f64>,
}

impl Decoded {
    fn decode(&mut self, bytes: &[u8]) -> Result<TrajectoryHeader, IpcError> {
        const HEADER_BYTES: usize = 6 * 8 + 10 * 4;
        let malformed = |detail: &str| IpcError::Malformed {
            channel: "bench socket",
            detail: detail.to_owned(),
        };
        if bytes.len() < HEADER_BYTES {
            return Err(malformed("short header"));
        }
        let u64_at = |i: usize| u64::from_le_bytes(bytes[8 * i..8 * i + 8].try_into().unwrap());
        let u32_at =
            |i: usize| u32::from_le_bytes(bytes[48 + 4 * i..52 + 4 * i].try_into().unwrap());
        let h = TrajectoryHeader {
            run_id: u64_at(0),
            policy_version: u64_at(1),
            loaned_unix_ns: u64_at(2),
            warmup_ns: u64_at(3),
            settle_ns: u64_at(4),
            rollout_ns: u64_at(5),
            iteration: u32_at(0),
            condition: u32_at(1),
            sample: u32_at(2),
            worker_id: u32_at(3),
            horizon: u32_at(4),
            dim_x: u32_at(5),
            dim_u: u32_at(6),
            dim_o: u32_at(7),
            valid: u32_at(8),
            reason: u32_at(9),
        };
        let t = h.horizon as usize;
        let sizes = [t * STATE_DIM, t * ACTION_DIM, t * h.dim_o as usize, t];
        let body = &bytes[HEADER_BYTES..];
        if body.len() != 8 * sizes.iter().sum::<usize>() {
            return Err(malformed("payload length disagrees with header"));
        }
        let mut values = body
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()));
        for (dst, n) in [&mut self.x, &mut self.u, &mut self.o, &mut self.cost]
            .into_iter()
            .zip(sizes)
        {
            dst.clear();
            dst.extend(values.by_ref().take(n));
        }
        Ok(h)
    }
}

fn stalled() -> IpcError {
    IpcError::Io(std::io::Error::new(
        std::io::ErrorKind::TimedOut,
        "benchmark handoff stalled",
    ))
}

fn thread_panicked() -> IpcError {
    IpcError::Io(std::io::Error::other("benchmark thread panicked"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn socket_encoding_round_trips() {
        let t = Trajectory::synthetic();
        let mut h = t.header(9);
        h.policy_version = 4;
        let mut bytes = Vec::new();
        encode(&h, &t, &mut bytes);
        let mut d = Decoded::default();
        assert_eq!(d.decode(&bytes[8..]).unwrap(), h);
        assert_eq!((d.x.clone(), d.u.clone()), (t.x.clone(), t.u.clone()));
        assert_eq!((d.o.clone(), d.cost.clone()), (t.o.clone(), t.cost.clone()));
        assert!(d.decode(&bytes[8..bytes.len() - 8]).is_err());
    }

    #[test]
    fn bench_reports_ordered_percentiles() {
        let report = run(30).unwrap();
        for s in [report.iceoryx2, report.socket] {
            assert!(s.p50_us > 0.0 && s.p50_us <= s.p99_us, "{report:?}");
        }
        let json = serde_json::to_value(report).unwrap();
        assert!(json["iceoryx2"]["p50_us"].is_f64() && json["socket"]["p99_us"].is_f64());
    }

    #[test]
    fn percentiles_pick_ranks() {
        let s = stats((1..=100).map(f64::from).collect());
        assert_eq!((s.p50_us, s.p99_us), (51.0, 99.0));
    }
}
