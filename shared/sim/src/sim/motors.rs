//! The 24 motors as the robot's firmware sees them: positions and targets in encoder coordinates,
//! each motor's own speed, the offset between what its encoder reads and the cable's physical
//! rest length, and the control delay between a command and the moment the motors act on it.
//!
//! - **Encoder coordinates.** Targets, the rest-length window and the positions reported to the
//!   state and observations ([`super::Simulator::rest_lengths`]) are what the motor measures. The
//!   cable law uses the physical rest length, position + offset ([`Motors::physical`]); the
//!   offsets model cut lengths and spool calibration, which no encoder can see. The window is the
//!   motor's travel, so it bounds the encoder position, not the physical length.
//! - **Speeds.** Motor i moves at most `max_step_m[i]` per physics step: the robot's motor speed
//!   times a per-motor factor (1 for the nominal robot).
//! - **Control delay.** A command given with [`Motors::command`] takes effect `delay_steps` physics
//!   steps later; until then the previous target still applies. With no delay a command applies
//!   at once, exactly as [`Motors::set_targets`].
//!
//! With zero offsets, unit speed factors and no delay every operation here is the one the
//! simulator did before per-motor state existed, to the bit (x + 0.0 = x, x · 1.0 = x).

use super::cable::CableLaw;
use crate::state::CABLES;
use std::collections::VecDeque;

/// Motor state of one robot.
#[derive(Clone, Debug)]
pub struct Motors {
    /// Positions (m, encoder coordinates).
    position: [f64; CABLES],
    /// Targets the motors are moving toward (m, encoder coordinates, inside the window).
    target: [f64; CABLES],
    /// Physical rest length minus encoder position, per cable (m).
    offset_m: [f64; CABLES],
    /// Largest move of each motor in one physics step (m).
    max_step_m: [f64; CABLES],
    /// Rest-length window (m, encoder coordinates).
    min_m: f64,
    max_m: f64,
    /// Physics steps between a command and its effect.
    delay_steps: u64,
    /// The last command (m, encoder coordinates, clamped to the window): the targets the motors
    /// will head to once the control delay has passed.
    commanded: [f64; CABLES],
    /// Physics steps taken so far, and the commands waiting for their step.
    step: u64,
    pending: VecDeque<(u64, [f64; CABLES])>,
}

impl Motors {
    /// Every motor at `rest_m`, nominal speed, no offset, no delay.
    pub fn new(law: &CableLaw, rest_m: f64) -> Self {
        Self {
            position: [rest_m; CABLES],
            target: [rest_m; CABLES],
            offset_m: [0.0; CABLES],
            max_step_m: [law.max_step_m; CABLES],
            min_m: law.min_rest,
            max_m: law.max_rest,
            commanded: [rest_m; CABLES],
            delay_steps: 0,
            step: 0,
            pending: VecDeque::new(),
        }
    }

    /// Encoder positions (m).
    pub fn positions(&self) -> &[f64; CABLES] {
        &self.position
    }

    /// Current targets (m, encoder coordinates).
    pub fn targets(&self) -> &[f64; CABLES] {
        &self.target
    }

    /// Physical rest length of cable `c` (m).
    #[inline]
    pub fn physical(&self, c: usize) -> f64 {
        self.position[c] + self.offset_m[c]
    }

    /// Offsets physical − encoder (m).
    pub fn offsets_m(&self) -> &[f64; CABLES] {
        &self.offset_m
    }

    pub fn set_offsets_m(&mut self, offset_m: &[f64; CABLES]) {
        self.offset_m = *offset_m;
    }

    /// Sets each motor's speed to `factor[i]` times the robot's (`law.max_step_m` per step).
    pub fn set_speed_factors(&mut self, law: &CableLaw, factor: &[f64; CABLES]) {
        for (s, f) in self.max_step_m.iter_mut().zip(factor) {
            *s = law.max_step_m * f;
        }
    }

    /// Each motor's largest move per physics step (m).
    pub fn max_steps_m(&self) -> &[f64; CABLES] {
        &self.max_step_m
    }

    /// Sets the control delay (physics steps). Commands already waiting keep their due step.
    pub fn set_delay_steps(&mut self, steps: u64) {
        self.delay_steps = steps;
    }

    pub fn delay_steps(&self) -> u64 {
        self.delay_steps
    }

    /// The last command given with [`Motors::command`] (m, clamped to the window; the start
    /// positions before the first).
    pub fn commanded(&self) -> &[f64; CABLES] {
        &self.commanded
    }

    /// Sets the targets now, clamped to the window; a non-finite target keeps the old one.
    pub fn set_targets(&mut self, targets: &[f64]) {
        let (lo, hi) = (self.min_m, self.max_m);
        for (t, &u) in self.target.iter_mut().zip(targets) {
            *t = if u.is_finite() { u.clamp(lo, hi) } else { *t };
        }
    }

    /// A command: applied after the control delay (at once without one).
    pub fn command(&mut self, targets: &[f64]) {
        self.command_after(targets, 0);
    }

    /// A command applied `extra_steps` physics steps after the control delay (a link's jitter).
    /// Waiting commands due after it are dropped: overtaken, they would reach the robot after a
    /// newer one, which drops them.
    pub fn command_after(&mut self, targets: &[f64], extra_steps: u64) {
        let (lo, hi) = (self.min_m, self.max_m);
        for (c, &u) in self.commanded.iter_mut().zip(targets) {
            *c = if u.is_finite() { u.clamp(lo, hi) } else { *c };
        }
        let due = self.step + self.delay_steps + extra_steps;
        while self.pending.back().is_some_and(|&(d, _)| d > due) {
            self.pending.pop_back();
        }
        if due == self.step {
            self.set_targets(targets);
        } else {
            let mut t = self.target;
            t[..targets.len().min(CABLES)].copy_from_slice(&targets[..targets.len().min(CABLES)]);
            self.pending.push_back((due, t));
        }
    }

    /// Sets positions and targets directly, bypassing the motors and any waiting command.
    pub fn set_positions(&mut self, rest_m: &[f64]) {
        self.position.copy_from_slice(rest_m);
        self.target.copy_from_slice(rest_m);
        self.commanded.copy_from_slice(rest_m);
        self.pending.clear();
    }

    /// Start of a physics step: the commands due now become the targets.
    #[inline]
    pub fn begin_step(&mut self) {
        while let Some(&(due, t)) = self.pending.front() {
            if due > self.step {
                break;
            }
            self.pending.pop_front();
            self.set_targets(&t);
        }
    }

    /// Moves motor `c` one physics step for a cable now `l` long; returns the physical rest
    /// length. Before moving, the target is raised so that the tension k (l − l0) stays ≤ T_max.
    #[inline]
    pub fn advance(&mut self, c: usize, l: f64, law: &CableLaw) -> f64 {
        let o = self.offset_m[c];
        let target = self.target[c].max(l - law.max_tension / law.stiffness - o);
        let e = self.position[c];
        let step = self.max_step_m[c];
        let next = e + (target - e).clamp(-step, step);
        self.position[c] = next.clamp(self.min_m, self.max_m);
        self.position[c] + o
    }

    /// End of a physics step.
    #[inline]
    pub fn end_step(&mut self) {
        self.step += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::RobotParams;

    fn law() -> CableLaw {
        CableLaw::new(&RobotParams::tt4_nominal(), 0.001)
    }

    #[test]
    fn nominal_motors_move_exactly_as_the_cable_law() {
        let law = law();
        let mut m = Motors::new(&law, 0.6);
        m.set_targets(&[0.0; CABLES]);
        for _ in 0..500 {
            let expect = law.advance_motor(m.positions()[3], 0.01, 0.6);
            m.begin_step();
            assert_eq!(m.advance(3, 0.6, &law), expect);
            m.end_step();
        }
    }

    #[test]
    fn offsets_shift_only_the_physical_length_and_speeds_are_per_motor() {
        let law = law();
        let mut m = Motors::new(&law, 0.6);
        let mut off = [0.0; CABLES];
        off[1] = 0.02;
        m.set_offsets_m(&off);
        let mut f = [1.0; CABLES];
        f[2] = 0.5;
        m.set_speed_factors(&law, &f);
        m.set_targets(&[0.5; CABLES]);
        m.begin_step();
        let p: Vec<f64> = (0..3).map(|c| m.advance(c, 0.6, &law)).collect();
        m.end_step();
        // 0.15 m/s · 1 ms = 0.15 mm per step; motor 2 at half speed.
        assert!((m.positions()[0] - 0.59985).abs() < 1e-12);
        assert!((m.positions()[1] - 0.59985).abs() < 1e-12);
        assert!((m.positions()[2] - 0.599925).abs() < 1e-12);
        assert!((p[1] - (0.59985 + 0.02)).abs() < 1e-12);
        assert_eq!(p[0], m.positions()[0]);
    }

    #[test]
    fn a_delayed_command_applies_after_its_delay_and_the_old_one_holds_until_then() {
        let law = law();
        let mut m = Motors::new(&law, 0.6);
        m.set_delay_steps(30);
        m.command(&[0.55; CABLES]);
        // The last command is known at once (the `command` observation), while the old target
        // still applies.
        assert_eq!(m.commanded()[0], 0.55);
        for s in 0..40 {
            m.begin_step();
            let want = if s < 30 { 0.6 } else { 0.55 };
            assert_eq!(m.targets()[0], want, "step {s}");
            m.end_step();
        }
        // Longer than a control step: commands queue and apply in order.
        m.set_delay_steps(150);
        m.command(&[0.60; CABLES]);
        for _ in 0..100 {
            m.begin_step();
            m.end_step();
        }
        m.command(&[0.62; CABLES]);
        assert_eq!(m.commanded()[0], 0.62);
        let mut seen = Vec::new();
        for _ in 0..200 {
            m.begin_step();
            if seen.last() != Some(&m.targets()[0]) {
                seen.push(m.targets()[0]);
            }
            m.end_step();
        }
        assert_eq!(seen, vec![0.55, 0.60, 0.62]);
    }

    #[test]
    fn a_jittered_command_overtaken_by_a_later_one_never_applies() {
        let law = law();
        let mut m = Motors::new(&law, 0.6);
        m.set_delay_steps(10);
        let run = |m: &mut Motors, steps: usize, seen: &mut Vec<f64>| {
            for _ in 0..steps {
                m.begin_step();
                if seen.last() != Some(&m.targets()[0]) {
                    seen.push(m.targets()[0]);
                }
                m.end_step();
            }
        };
        let mut seen = Vec::new();
        m.command_after(&[0.55; CABLES], 50); // due at step 60
        run(&mut m, 5, &mut seen);
        m.command_after(&[0.58; CABLES], 0); // due at 15: overtakes the first
        run(&mut m, 100, &mut seen);
        assert_eq!(seen, vec![0.6, 0.58]);
        // In order, both apply at their own steps.
        m.command_after(&[0.52; CABLES], 5);
        m.command_after(&[0.53; CABLES], 8);
        let mut seen = Vec::new();
        run(&mut m, 30, &mut seen);
        assert_eq!(seen, vec![0.58, 0.52, 0.53]);
    }
}
