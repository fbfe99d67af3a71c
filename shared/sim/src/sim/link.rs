//! The per-command part of the control delay: the jitter a real link adds on top of its
//! latency.
//!
//! A command computed from the observation at control step t reaches the motors
//! `latency + jitter_t` later ([`super::motors::Motors::command_after`]). The latency is one
//! number per robot (a randomization draw); the jitter is drawn again for every command:
//! exponential with mean `mean_ms` (a loaded host's scheduling: most commands a few ms late, a
//! few a dozen), plus, with probability `spike`, a hold-up uniform in `spike_ms` (a stalled
//! process, a retransmitting radio). A command overtaken by a later one is never applied, as
//! the robot drops a frame older than the newest it has taken.
//!
//! On the project's gateway ↔ emulator link at 10 Hz with 50 ms each way, the frame-to-command
//! delay measured 100–103 ms at the median, 109–116 ms at p99 and 221 ms at most over 60-s runs
//! (docs/model.md, "The link"): `mean_ms = 3`, `spike = 0.005`, `spike_ms = [0, 120]` on a
//! latency of 100 ms give a median of 102 ms, p99 ≈ 115 ms and a maximum near 220 ms.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The distribution of a link's per-command extra delay (ms).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JitterModel {
    /// Mean of the exponential part (ms).
    pub mean_ms: f64,
    /// Probability that a command is held up by a spike.
    pub spike: f64,
    /// Range [min, max] of a spike's extra delay (ms).
    pub spike_ms: [f64; 2],
}

impl JitterModel {
    /// No jitter: every command takes exactly the latency.
    pub const NONE: Self = Self {
        mean_ms: 0.0,
        spike: 0.0,
        spike_ms: [0.0, 0.0],
    };

    /// The link measured between the project's gateway and emulator (the module doc), on top of
    /// the latency.
    pub const MEASURED: Self = Self {
        mean_ms: 3.0,
        spike: 0.005,
        spike_ms: [0.0, 120.0],
    };

    pub fn is_none(&self) -> bool {
        self.mean_ms == 0.0 && (self.spike == 0.0 || self.spike_ms == [0.0, 0.0])
    }
}

/// A jitter stream: the model and the generator of one rollout's draws.
#[derive(Clone, Debug)]
pub struct DelayJitter {
    model: JitterModel,
    rng: ChaCha8Rng,
}

impl DelayJitter {
    /// The stream of `model` keyed by `seed` on `stream` (the caller's stream number).
    pub fn new(model: JitterModel, seed: u64, stream: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        Self { model, rng }
    }

    pub fn model(&self) -> &JitterModel {
        &self.model
    }

    /// The next command's extra delay (ms). Both uniforms are drawn every time, so the spike
    /// settings never shift the exponential part's draws.
    pub fn draw_ms(&mut self) -> f64 {
        let u: f64 = self.rng.random();
        let s: f64 = self.rng.random();
        let w: f64 = self.rng.random();
        let m = &self.model;
        let exponential = -m.mean_ms * (1.0 - u).ln();
        let spike = if s < m.spike {
            m.spike_ms[0] + (m.spike_ms[1] - m.spike_ms[0]) * w
        } else {
            0.0
        };
        exponential + spike
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quantile(v: &mut [f64], q: f64) -> f64 {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    }

    #[test]
    fn the_default_link_jitter_gives_the_measured_quantiles_on_a_100_ms_latency() {
        let mut j = DelayJitter::new(JitterModel::MEASURED, 7, 3);
        let mut d: Vec<f64> = (0..200_000).map(|_| 100.0 + j.draw_ms()).collect();
        let (p50, p99, max) = (
            quantile(&mut d, 0.5),
            quantile(&mut d, 0.99),
            quantile(&mut d, 1.0),
        );
        assert!((101.5..103.0).contains(&p50), "p50 {p50}");
        assert!((109.0..120.0).contains(&p99), "p99 {p99}");
        assert!((200.0..260.0).contains(&max), "max {max}");
        assert!(d.iter().all(|&x| x >= 100.0));
    }

    #[test]
    fn the_same_seed_draws_the_same_jitter_and_none_draws_zero() {
        let model = JitterModel {
            mean_ms: 2.0,
            spike: 0.1,
            spike_ms: [10.0, 20.0],
        };
        let a: Vec<f64> = {
            let mut j = DelayJitter::new(model, 1, 3);
            (0..50).map(|_| j.draw_ms()).collect()
        };
        let mut j = DelayJitter::new(model, 1, 3);
        assert!(a.iter().all(|&x| x == j.draw_ms()));
        let mut other = DelayJitter::new(model, 2, 3);
        assert_ne!(a[0], other.draw_ms());
        let mut none = DelayJitter::new(JitterModel::NONE, 1, 3);
        assert!((0..50).all(|_| none.draw_ms() == 0.0));
        assert!(JitterModel::NONE.is_none() && !model.is_none());
    }
}
