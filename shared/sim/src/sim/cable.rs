//! The cable and motor model (NTRT `tgBulletSpringCable` + `tgBasicActuator`).
//!
//! A cable is a massless unilateral spring-damper between two rod end points:
//! F = k (l − l0) + c l̇ with |c l̇| clipped to ≤ |k (l − l0)|, and only while l > l0. The motor moves
//! the rest length l0 toward its target at ≤ v_max, after raising the target so that the tension
//! would not exceed T_max, and keeps l0 inside the rest-length window.

use crate::params::RobotParams;

/// Constants of the cable law, copied out of [`RobotParams`] for the hot loop.
#[derive(Clone, Copy, Debug)]
pub struct CableLaw {
    /// k (N/m).
    pub stiffness: f64,
    /// c (N s/m).
    pub damping: f64,
    /// v_max · dt (m per physics step).
    pub max_step_m: f64,
    /// T_max (N).
    pub max_tension: f64,
    /// Rest-length window (m).
    pub min_rest: f64,
    pub max_rest: f64,
}

impl CableLaw {
    pub fn new(robot: &RobotParams, dt_s: f64) -> Self {
        Self {
            stiffness: robot.cable_stiffness_n_per_m,
            damping: robot.cable_damping_ns_per_m,
            max_step_m: robot.motor_speed_m_per_s * dt_s,
            max_tension: robot.max_tension_n,
            min_rest: robot.rest_length_min_m,
            max_rest: robot.rest_length_max_m,
        }
    }

    /// Tension (N, ≥ 0) of a cable of length `l` (m) stretching at `l_dot` (m/s) with rest length `l0`.
    #[inline]
    pub fn tension(&self, l: f64, l_dot: f64, l0: f64) -> f64 {
        if l <= l0 {
            return 0.0;
        }
        let spring = self.stiffness * (l - l0);
        let damper = (self.damping * l_dot).clamp(-spring, spring);
        spring + damper
    }

    /// Advances the rest length one physics step toward `target` (m), for a cable now `l` long.
    #[inline]
    pub fn advance_motor(&self, l0: f64, target: f64, l: f64) -> f64 {
        let target = target.max(l - self.max_tension / self.stiffness);
        let next = l0 + (target - l0).clamp(-self.max_step_m, self.max_step_m);
        next.clamp(self.min_rest, self.max_rest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn law() -> CableLaw {
        CableLaw::new(&RobotParams::tt4_nominal(), 0.001)
    }

    #[test]
    fn slack_cable_pulls_nothing_and_damping_never_pushes() {
        let c = law();
        assert_eq!(c.tension(0.5, 1.0, 0.6), 0.0);
        // Fast shortening would make the damper push; the clip keeps tension at zero, not negative.
        assert_eq!(c.tension(0.61, -100.0, 0.6), 0.0);
        assert!((c.tension(0.61, 0.0, 0.6) - 5.15).abs() < 1e-9);
        assert!((c.tension(0.61, 100.0, 0.6) - 10.3).abs() < 1e-9);
    }

    #[test]
    fn motor_obeys_speed_tension_and_window() {
        let c = law();
        // Speed limit: 0.15 m/s · 1 ms.
        assert!((c.advance_motor(0.6, 0.0, 0.6) - 0.59985).abs() < 1e-12);
        // Tension cap: the target is raised so k (l − target) ≤ T_max.
        // (a 2.3 m cable: its capped target 0.358 m lies inside the window).
        let l = 2.3;
        let capped = l - 1000.0 / 515.0;
        assert!((0.01..0.70).contains(&capped));
        assert!((c.advance_motor(capped, 0.0, l) - capped).abs() < 1e-12);
        assert!((c.advance_motor(capped + 0.01, 0.0, l) - (capped + 0.01 - 0.00015)).abs() < 1e-12);
        // Window.
        assert_eq!(c.advance_motor(0.0101, 0.0, 0.3), 0.01);
        assert_eq!(c.advance_motor(0.6999, 5.0, 0.3), 0.70);
    }
}
