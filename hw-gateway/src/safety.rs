//! Limits every command obeys before it leaves the gateway, and the link watchdog.
//!
//! A policy's deployment may limit how fast its targets move ([`RateLimitedPilot`]: the
//! simulator's [`TargetRate`], so the certificate measured in process is the robot's): applied
//! to the pilot's targets, after the calibration and before the clamps below.
//!
//! Targets are clamped, in f32 as they travel, to the rest-length window [min, max] and to within
//! `max_step` of the motor's measured position (the rate limit: the robot is never asked to move
//! a motor faster than `max_step / period`). Non-finite targets hold the motor where it is. When
//! the encoder itself is so far outside the window that both limits cannot hold, the window wins.

use crate::pilot::{Decision, Pilot};
use crate::protocol::SensorFrame;
use anyhow::Result;
use serde::Serialize;
use tt4_shared::controller::rate::TargetRate;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::state::ACTION_DIM;

/// Command limits (m).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MotorLimits {
    pub min_m: f32,
    pub max_m: f32,
    /// Largest distance between a target and the motor's measured position (m).
    pub max_step_m: f32,
}

/// Fastest motor the gateway will drive, the configuration's `robot.motor_speed_m_per_s` (m/s).
/// The TT-4's motors reel at 0.15 m/s (docs/model.md); the rate limit is derived from this speed,
/// so a configuration claiming faster motors would let targets lead them by more than
/// [`STEP_LEAD_CYCLES`] × 0.5 m/s × 0.1 s = 0.1 m per 100-ms cycle. (The simulator accepts up to
/// `tt4_shared::params::bounds::MAX_MOTOR_SPEED_M_PER_S`.)
pub const MAX_MOTOR_SPEED_M_PER_S: f64 = 0.5;

/// Checks a motor speed (m/s) against [`MAX_MOTOR_SPEED_M_PER_S`], before a gateway starts.
pub fn check_motor_speed(speed_m_per_s: f64) -> Result<(), String> {
    if speed_m_per_s > 0.0 && speed_m_per_s <= MAX_MOTOR_SPEED_M_PER_S {
        return Ok(());
    }
    Err(format!(
        "robot.motor_speed_m_per_s = {speed_m_per_s:?}: the gateway drives motors of at most \
         {MAX_MOTOR_SPEED_M_PER_S} m/s (the TT-4's run at 0.15 m/s)"
    ))
}

/// Ratio of the rate limit to the motor's own travel in one cycle: the target may lead the
/// motor by two cycles of travel, so a motor driven by the gateway still runs at full speed.
pub const STEP_LEAD_CYCLES: f64 = 2.0;

impl MotorLimits {
    /// The robot's rest-length window, and a step of [`STEP_LEAD_CYCLES`] cycles of motor travel.
    pub fn from_config(config: &SimConfig, period_s: f64) -> Self {
        let r = &config.robot;
        Self {
            min_m: r.rest_length_min_m as f32,
            max_m: r.rest_length_max_m as f32,
            max_step_m: (STEP_LEAD_CYCLES * r.motor_speed_m_per_s * period_s) as f32,
        }
    }

    /// Checks that the limits describe a non-empty window and a positive step.
    pub fn validate(&self) -> Result<(), String> {
        let finite =
            self.min_m.is_finite() && self.max_m.is_finite() && self.max_step_m.is_finite();
        if !finite || self.min_m >= self.max_m || self.max_step_m <= 0.0 {
            return Err(format!(
                "motor limits [{}, {}] m, step {} m: need min < max and step > 0",
                self.min_m, self.max_m, self.max_step_m
            ));
        }
        Ok(())
    }

    /// The bounds of motor `i`'s target given its encoder position (m).
    pub fn bounds(&self, encoder_m: f32) -> (f32, f32) {
        let lo = self.min_m.max(encoder_m - self.max_step_m);
        let hi = self.max_m.min(encoder_m + self.max_step_m);
        if lo <= hi {
            (lo, hi)
        } else {
            (self.min_m, self.max_m)
        }
    }

    /// Writes the clamped command; returns how many raw targets were not finite.
    pub fn clamp(
        &self,
        raw: &[f64; ACTION_DIM],
        encoders: &[f32; ACTION_DIM],
        out: &mut [f32; ACTION_DIM],
    ) -> usize {
        let mut non_finite = 0;
        for ((o, &r), &e) in out.iter_mut().zip(raw).zip(encoders) {
            let (lo, hi) = self.bounds(e);
            let want = if r.is_finite() {
                r as f32
            } else {
                non_finite += 1;
                e
            };
            // A non-finite encoder never passes the decoder, but keep the window on any input.
            *o = if want.is_nan() {
                lo
            } else {
                want.clamp(lo, hi)
            };
        }
        non_finite
    }
}

/// Counts cycles without a valid sensor frame and says when to RELAX.
#[derive(Clone, Copy, Debug)]
pub struct Watchdog {
    missed: u32,
    relax_after: u32,
}

impl Watchdog {
    /// RELAX after `relax_after` cycles in a row without a valid frame. It starts tripped: there
    /// is no link until the first frame arrives.
    pub fn new(relax_after: u32) -> Self {
        assert!(relax_after >= 1, "the watchdog needs at least one cycle");
        Self {
            missed: relax_after,
            relax_after,
        }
    }

    /// A valid frame arrived; returns true if the link was tripped (it has just come back).
    pub fn frame(&mut self) -> bool {
        let was_tripped = self.tripped();
        self.missed = 0;
        was_tripped
    }

    /// A cycle ended without a valid frame; returns true if the robot must now RELAX.
    pub fn miss(&mut self) -> bool {
        self.missed = self.missed.saturating_add(1);
        self.tripped()
    }

    pub fn tripped(&self) -> bool {
        self.missed >= self.relax_after
    }

    pub fn missed(&self) -> u32 {
        self.missed
    }
}

/// Any pilot whose targets move at most a [`TargetRate`]'s step from one command to the next
/// (from the encoders for the first command after the link comes up).
pub struct RateLimitedPilot {
    inner: Box<dyn Pilot>,
    rate: TargetRate,
}

impl RateLimitedPilot {
    /// `pilot` limited by `rate`, or `pilot` itself without one.
    pub fn wrap(pilot: Box<dyn Pilot>, rate: Option<TargetRate>) -> Box<dyn Pilot> {
        match rate {
            Some(rate) => Box::new(Self { inner: pilot, rate }),
            None => pilot,
        }
    }
}

impl Pilot for RateLimitedPilot {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn obs_space(&self) -> &ObservationSpace {
        self.inner.obs_space()
    }
    fn reset(&mut self) {
        self.inner.reset();
        self.rate.reset();
    }
    fn act(
        &mut self,
        t: u64,
        frame: &SensorFrame,
        obs: &[f64],
        u: &mut [f64; ACTION_DIM],
    ) -> Decision {
        let decision = self.inner.act(t, frame, obs, u);
        if decision == Decision::Command {
            self.rate.limit(|j| frame.encoders[j] as f64, u);
        }
        decision
    }
    fn policy_version(&self) -> Option<u64> {
        self.inner.policy_version()
    }
    fn update_policy(&mut self, version: u64, params: &[f32]) -> Result<()> {
        self.inner.update_policy(version, params)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_follow_the_robot_window_and_motor_speed() {
        let l = MotorLimits::from_config(&SimConfig::default(), 0.1);
        assert_eq!((l.min_m, l.max_m), (0.01, 0.70));
        assert!((l.max_step_m - 0.03).abs() < 1e-7);
        l.validate().unwrap();
        let bad = MotorLimits { min_m: 0.7, ..l };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn motor_speeds_past_the_gateway_bound_are_refused() {
        for v in [0.15, 0.05, MAX_MOTOR_SPEED_M_PER_S] {
            check_motor_speed(v).unwrap();
        }
        for v in [0.0, 0.51, 10.0, 1e30, f64::INFINITY, f64::NAN] {
            let e = check_motor_speed(v).unwrap_err();
            assert!(
                e.contains("robot.motor_speed_m_per_s") && e.contains("0.5 m/s"),
                "{e}"
            );
        }
    }

    #[test]
    fn the_hardware_profile_sets_the_gateway_limits() {
        use tt4_shared::params::RobotParams;
        let hw = SimConfig {
            robot: RobotParams::preset("tt4-hardware").unwrap(),
            ..SimConfig::default()
        };
        let l = MotorLimits::from_config(&hw, hw.sim.control_period_s);
        assert_eq!((l.min_m, l.max_m), (0.50, 0.66));
        let travel = hw.robot.motor_speed_m_per_s * hw.sim.control_period_s;
        assert!((l.max_step_m as f64 - STEP_LEAD_CYCLES * travel).abs() < 1e-7);
        l.validate().unwrap();
    }

    #[test]
    fn targets_stay_near_the_motor_and_inside_the_window() {
        let l = MotorLimits {
            min_m: 0.01,
            max_m: 0.70,
            max_step_m: 0.03,
        };
        let mut raw = [0.6; ACTION_DIM];
        let mut enc = [0.6f32; ACTION_DIM];
        raw[0] = 0.0;
        raw[1] = 2.0;
        raw[2] = f64::NAN;
        raw[3] = f64::NEG_INFINITY;
        enc[4] = 0.02;
        raw[4] = -1.0;
        enc[5] = 0.9;
        raw[5] = 0.9;
        let mut out = [0.0; ACTION_DIM];
        assert_eq!(l.clamp(&raw, &enc, &mut out), 2);
        assert_eq!(out[0], 0.6 - 0.03);
        assert_eq!(out[1], 0.6 + 0.03);
        assert_eq!((out[2], out[3]), (0.6, 0.6));
        assert_eq!(out[4], 0.01);
        assert_eq!(out[5], 0.70);
        assert_eq!(out[6], 0.6);
    }

    /// Asks for the window's top every cycle; RELAXes on cycle 2.
    struct Greedy(ObservationSpace);

    impl Pilot for Greedy {
        fn name(&self) -> &str {
            "greedy"
        }
        fn obs_space(&self) -> &ObservationSpace {
            &self.0
        }
        fn act(
            &mut self,
            t: u64,
            _: &SensorFrame,
            _: &[f64],
            u: &mut [f64; ACTION_DIM],
        ) -> Decision {
            u.fill(0.66);
            if t == 2 {
                Decision::Relax
            } else {
                Decision::Command
            }
        }
    }

    #[test]
    fn a_rate_limited_pilot_moves_its_targets_one_step_a_cycle_from_the_encoders() {
        let hw = SimConfig::tt4_hardware();
        let deployment = tt4_shared::mlp::DeploymentConfig::default();
        let rate = TargetRate::of(&deployment, &hw);
        let step = 0.8 * hw.robot.motor_speed_m_per_s * hw.sim.control_period_s;
        assert!((rate.as_ref().unwrap().step_m() - step).abs() < 1e-15);
        let mut pilot = RateLimitedPilot::wrap(Box::new(Greedy(ObservationSpace::acc6())), rate);
        let mut frame = SensorFrame {
            header: Default::default(),
            acc: [0.0; 6],
            encoders: [0.55; ACTION_DIM],
            status: 0,
            battery_v: 12.0,
        };
        let mut u = [0.0; ACTION_DIM];
        let mut want = 0.55f32 as f64;
        for t in 0..2 {
            assert_eq!(pilot.act(t, &frame, &[], &mut u), Decision::Command);
            want += step;
            assert!(
                u.iter().all(|&v| (v - want).abs() < 1e-12),
                "cycle {t}: {u:?}"
            );
        }
        // A RELAX passes as it is; after the link comes back the targets start from the
        // encoders again.
        assert_eq!(pilot.act(2, &frame, &[], &mut u), Decision::Relax);
        pilot.reset();
        frame.encoders = [0.6; ACTION_DIM];
        pilot.act(3, &frame, &[], &mut u);
        assert!((u[0] - (0.6f32 as f64 + step)).abs() < 1e-12, "{}", u[0]);
        let none = tt4_shared::mlp::DeploymentConfig::none();
        assert!(TargetRate::of(&none, &hw).is_none());
    }

    #[test]
    fn the_watchdog_relaxes_on_the_third_missed_cycle_and_rearms_on_a_frame() {
        let mut w = Watchdog::new(3);
        assert!(w.tripped());
        assert!(w.frame());
        assert!(!w.miss());
        assert!(!w.miss());
        assert!(w.miss());
        assert!(w.miss());
        assert!(w.frame());
        assert!(!w.frame());
    }
}
