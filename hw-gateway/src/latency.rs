//! Latency records: a fixed ring of the most recent samples (no allocation after creation) and
//! their percentiles.

use serde::Serialize;
use std::time::Duration;

/// The last `capacity` latencies, in µs.
#[derive(Clone, Debug)]
pub struct LatencyLog {
    samples_us: Vec<f64>,
    next: usize,
    total: u64,
}

/// Percentiles of a [`LatencyLog`] (µs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Samples ever recorded.
    pub count: u64,
    /// Samples the percentiles are computed over (the most recent ones).
    pub window: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    pub mean_us: f64,
}

impl LatencyLog {
    pub fn with_capacity(capacity: usize) -> Self {
        assert!(capacity > 0, "a latency log needs room for one sample");
        Self {
            samples_us: Vec::with_capacity(capacity),
            next: 0,
            total: 0,
        }
    }

    pub fn record(&mut self, d: Duration) {
        self.record_us(d.as_secs_f64() * 1e6);
    }

    pub fn record_us(&mut self, us: f64) {
        if self.samples_us.len() < self.samples_us.capacity() {
            self.samples_us.push(us);
        } else {
            self.samples_us[self.next] = us;
        }
        self.next = (self.next + 1) % self.samples_us.capacity();
        self.total += 1;
    }

    /// Nearest-rank percentiles of the window (allocates: call it for reports, not per cycle).
    pub fn summary(&self) -> LatencySummary {
        let mut s = self.samples_us.clone();
        if s.is_empty() {
            return LatencySummary::default();
        }
        s.sort_by(f64::total_cmp);
        let rank = |p: f64| s[((p * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1];
        LatencySummary {
            count: self.total,
            window: s.len(),
            p50_us: rank(0.50),
            p99_us: rank(0.99),
            max_us: s[s.len() - 1],
            mean_us: s.iter().sum::<f64>() / s.len() as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank_over_the_recent_window() {
        let mut log = LatencyLog::with_capacity(100);
        for us in 1..=100 {
            log.record_us(us as f64);
        }
        let s = log.summary();
        assert_eq!((s.p50_us, s.p99_us, s.max_us), (50.0, 99.0, 100.0));
        assert_eq!(s.mean_us, 50.5);
        for _ in 0..100 {
            log.record(Duration::from_micros(1000));
        }
        let s = log.summary();
        assert_eq!((s.count, s.window, s.p50_us), (200, 100, 1000.0));
        assert_eq!(LatencyLog::with_capacity(3).summary().count, 0);
    }
}
