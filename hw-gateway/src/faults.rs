//! The hardware faults the paper blames for rolling only one step at a time, as the emulator
//! applies them: communication latency and loss on the link, motor inconsistency and asymmetry on
//! the robot.
//!
//! - Latency: every datagram, both ways, is delivered `latency` after it was sent ([`DelayLine`]).
//! - Loss: every datagram, both ways, is lost with probability `drop`.
//! - Motor inconsistency (`spread` S) and asymmetry (`asymmetry` A) are the trainer's
//!   `randomization.motor_spread` and `randomization.asymmetry`: [`FaultConfig::randomization`]
//!   maps them onto a [`RandomizationConfig`], and the emulator draws its robot with
//!   [`tt4_shared::randomization::Perturbation::draw`] like every training rollout (motor i at
//!   f_i ~ U[1 − S, 1 + S] times the nominal speed; cable i's physical rest length = encoder
//!   reading + a_i · l_nominal, a_i ~ U[−A, A]; the encoders cannot see it).
//!
//! **Link latency and control delay.** The trainer's `randomization.latency_ms` d is a control
//! delay: the command computed from the observation at step t acts d after t. On the robot that
//! is the loop latency L (sensor frame read → command acting, the emulator report's
//! `control_delay`). The emulator applies every command at the physics step it arrives on, so a
//! link of one-way latency ℓ gives the control delay 2ℓ plus the gateway's own time, as on the
//! robot; `randomization.latency_ms` of the emulated robot comes on top (delay inside the robot,
//! the same model as training's).

use std::collections::VecDeque;
use std::time::Instant;
use tt4_shared::randomization::RandomizationConfig;

/// Fault settings of the emulator.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FaultConfig {
    /// One-way delay of every datagram (ms).
    pub latency_ms: f64,
    /// Probability that a datagram is lost, each way.
    pub drop: f64,
    /// Relative spread of the motor speeds (`randomization.motor_spread`).
    pub motor_spread: f64,
    /// Relative spread of the cables' physical rest lengths (`randomization.asymmetry`).
    pub asymmetry: f64,
    /// Seeds the robot's draw (through `tt4_shared::seed::perturbation_seed`) and, separately,
    /// the losses.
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
        // The robot's ranges are the trainer's and are checked there, under their own names.
        let flags = self.randomization(&RandomizationConfig::default());
        check("motor-spread", self.motor_spread, 0.0, f64::MAX)?;
        check("asymmetry", self.asymmetry, 0.0, f64::MAX)?;
        flags.validate().map_err(|e| e.to_string())
    }

    /// `base` with the motor spread and asymmetry of these flags where they are set (> 0).
    pub fn randomization(&self, base: &RandomizationConfig) -> RandomizationConfig {
        let mut r = base.clone();
        if self.motor_spread > 0.0 {
            r.motor_spread = self.motor_spread;
        }
        if self.asymmetry > 0.0 {
            r.asymmetry = self.asymmetry;
        }
        r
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
    fn the_flags_are_the_trainers_ranges() {
        let c = FaultConfig {
            motor_spread: 0.3,
            asymmetry: 0.05,
            seed: 7,
            ..FaultConfig::default()
        };
        let base = RandomizationConfig {
            rod_mass: 0.1,
            motor_spread: 0.1,
            ..RandomizationConfig::default()
        };
        let r = c.randomization(&base);
        assert_eq!((r.motor_spread, r.asymmetry, r.rod_mass), (0.3, 0.05, 0.1));
        // Unset flags leave the file's ranges alone.
        assert_eq!(FaultConfig::default().randomization(&base), base);
        c.validate().unwrap();
        assert!(FaultConfig { drop: 1.5, ..c }.validate().is_err());
        let e = FaultConfig {
            motor_spread: 0.95,
            ..c
        }
        .validate()
        .unwrap_err();
        assert!(e.contains("randomization.motor_spread"), "{e}");
        assert!(
            FaultConfig {
                asymmetry: -0.1,
                ..c
            }
            .validate()
            .is_err()
        );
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
