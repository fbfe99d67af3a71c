//! The hardware faults the paper blames for rolling only one step at a time, as the emulator
//! applies them: communication latency and loss, motor inconsistency and asymmetry.
//!
//! - Latency: every datagram, both ways, is delivered `latency` after it was sent ([`DelayLine`]).
//! - Loss: every datagram, both ways, is lost with probability `drop`.
//! - Motor inconsistency (`spread` S): motor i runs at `f_i` times the nominal speed, f_i uniform
//!   in [1 − S, 1 + S], fixed per seed.
//! - Asymmetry (`asymmetry` A): cable i's physical rest length differs from what its encoder
//!   reports by `a_i · l_nominal`, a_i uniform in [−A, A], fixed per seed (cable cut lengths and
//!   spool calibration; the encoders cannot see it).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
use std::time::Instant;
use tt4_shared::state::ACTION_DIM;

/// Fault settings of the emulator.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FaultConfig {
    /// One-way delay of every datagram (ms).
    pub latency_ms: f64,
    /// Probability that a datagram is lost, each way.
    pub drop: f64,
    /// Relative spread of the motor speeds.
    pub motor_spread: f64,
    /// Relative spread of the cables' physical rest lengths.
    pub asymmetry: f64,
    pub seed: u64,
}

impl Default for FaultConfig {
    fn default() -> Self {
        Self {
            latency_ms: 0.0,
            drop: 0.0,
            motor_spread: 0.0,
            asymmetry: 0.0,
            seed: 0,
        }
    }
}

impl FaultConfig {
    pub fn validate(&self) -> Result<(), String> {
        let check = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} = {v}: must be in [{lo}, {hi}]"))
            }
        };
        check("latency-ms", self.latency_ms, 0.0, 10_000.0)?;
        check("drop", self.drop, 0.0, 1.0)?;
        // A spread of 1 would give a motor that never moves.
        check("motor-spread", self.motor_spread, 0.0, 0.9)?;
        check("asymmetry", self.asymmetry, 0.0, 0.2)
    }
}

/// The per-motor draws of one emulated robot.
#[derive(Clone, Debug, PartialEq)]
pub struct MotorFaults {
    /// Speed factor f_i of each motor.
    pub speed_factor: [f64; ACTION_DIM],
    /// Physical rest length minus encoder reading of each cable (m).
    pub offset_m: [f64; ACTION_DIM],
}

impl MotorFaults {
    /// Draws the faults of `config` for a robot of nominal rest length `nominal_m`.
    pub fn draw(config: &FaultConfig, nominal_m: f64) -> Self {
        // A stream of its own, so the loss draws do not shift the robot's build.
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x6d6f_746f_7273);
        let mut speed_factor = [1.0; ACTION_DIM];
        let mut offset_m = [0.0; ACTION_DIM];
        for (f, o) in speed_factor.iter_mut().zip(offset_m.iter_mut()) {
            *f = 1.0 + config.motor_spread * rng.random_range(-1.0..=1.0);
            *o = config.asymmetry * nominal_m * rng.random_range(-1.0..=1.0);
        }
        Self {
            speed_factor,
            offset_m,
        }
    }

    /// The largest speed factor (the simulator's motors must be at least this fast).
    pub fn max_speed_factor(&self) -> f64 {
        self.speed_factor.iter().copied().fold(1.0, f64::max)
    }
}

/// Items in flight, each delivered at its due time, in order.
#[derive(Debug)]
pub struct DelayLine<T> {
    queue: VecDeque<(Instant, T)>,
}

impl<T> DelayLine<T> {
    pub fn with_capacity(n: usize) -> Self {
        Self {
            queue: VecDeque::with_capacity(n),
        }
    }

    pub fn push(&mut self, due: Instant, item: T) {
        self.queue.push_back((due, item));
    }

    /// The oldest item if it is due at `now`.
    pub fn pop_due(&mut self, now: Instant) -> Option<T> {
        if self.queue.front().is_some_and(|(due, _)| *due <= now) {
            self.queue.pop_front().map(|(_, item)| item)
        } else {
            None
        }
    }

    /// When the oldest item is due.
    pub fn next_due(&self) -> Option<Instant> {
        self.queue.front().map(|(due, _)| *due)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn draws_are_seeded_and_within_their_spread() {
        let c = FaultConfig {
            motor_spread: 0.3,
            asymmetry: 0.05,
            seed: 7,
            ..FaultConfig::default()
        };
        let a = MotorFaults::draw(&c, 0.6);
        assert_eq!(a, MotorFaults::draw(&c, 0.6));
        assert_ne!(a, MotorFaults::draw(&FaultConfig { seed: 8, ..c }, 0.6));
        assert!(a.speed_factor.iter().all(|f| (0.7..=1.3).contains(f)));
        assert!(a.offset_m.iter().all(|o| o.abs() <= 0.03));
        assert!(a.speed_factor.iter().any(|f| (f - 1.0).abs() > 0.1));
        let none = MotorFaults::draw(&FaultConfig::default(), 0.6);
        assert_eq!(none.speed_factor, [1.0; ACTION_DIM]);
        assert_eq!(none.offset_m, [0.0; ACTION_DIM]);
        assert!(FaultConfig { drop: 1.5, ..c }.validate().is_err());
    }

    #[test]
    fn the_delay_line_keeps_order_and_due_times() {
        let t0 = Instant::now();
        let mut d = DelayLine::with_capacity(4);
        d.push(t0 + Duration::from_millis(10), 1);
        d.push(t0 + Duration::from_millis(20), 2);
        assert_eq!(d.pop_due(t0), None);
        assert_eq!(d.pop_due(t0 + Duration::from_millis(15)), Some(1));
        assert_eq!(d.pop_due(t0 + Duration::from_millis(15)), None);
        assert_eq!(d.next_due(), Some(t0 + Duration::from_millis(20)));
        assert_eq!(d.pop_due(t0 + Duration::from_millis(30)), Some(2));
    }
}
