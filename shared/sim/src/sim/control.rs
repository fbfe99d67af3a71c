//! The control step: a command to the motors, then one control period of physics steps, and
//! the accelerometer estimates over it. [`Simulator::step_control`] does it all at once, as
//! training does; the emulator does it in parts, giving each command between the physics steps
//! at which it arrives ([`Simulator::begin_control_step`], [`Simulator::advance_to_substep`],
//! [`Simulator::command`], [`Simulator::end_control_step`]).

use super::{Invalid, Simulator};
use crate::state::RODS;

impl Simulator {
    /// One control step: commands the targets (they apply after the control delay, at once
    /// without one), then runs `control_period_s / dt_s` physics steps and updates the
    /// accelerometer estimates. Returns the invalid reason, if the state blew up.
    pub fn step_control(&mut self, targets: &[f64]) -> Option<Invalid> {
        self.command(targets);
        self.begin_control_step();
        self.advance_to_substep(self.config.sim.substeps());
        self.end_control_step()
    }

    /// Gives the motors a command now: it applies after the control delay and, with a link
    /// jitter, a delay drawn for it ([`super::link`]).
    pub fn command(&mut self, targets: &[f64]) {
        let extra_steps = match &mut self.jitter {
            Some(j) => (j.draw_ms() / (self.config.sim.dt_s * 1e3)).round() as u64,
            None => 0,
        };
        self.motors.command_after(targets, extra_steps);
    }

    /// Starts a control step: remembers what the accelerometer estimates and the `acc6-prev`
    /// observation are taken against. [`Simulator::step_control`] is this, the physics steps
    /// of one control period ([`Simulator::advance_to_substep`]) and
    /// [`Simulator::end_control_step`]; the emulator gives commands between the physics steps,
    /// when they arrive.
    pub fn begin_control_step(&mut self) {
        self.previous_acc6 = Some(super::sensors::acc6_readings(self));
        self.rod_vel_at_control_start = self.rod_velocities();
        self.substep = 0;
    }

    /// Runs physics steps until `substep` of the current control step have been taken (at most
    /// the control period's; fewer if the state blew up).
    pub fn advance_to_substep(&mut self, substep: usize) {
        let end = substep.min(self.config.sim.substeps());
        while self.substep < end {
            self.step_physics();
            self.substep += 1;
            if self.invalid.is_some() {
                break;
            }
        }
    }

    /// Ends a control step begun with [`Simulator::begin_control_step`] once its physics steps
    /// are taken: updates the accelerometer estimates over it. Returns the invalid reason, if
    /// the state blew up.
    pub fn end_control_step(&mut self) -> Option<Invalid> {
        let v = self.rod_velocities();
        let period = self.config.sim.control_period_s;
        for r in 0..RODS {
            for k in 0..3 {
                self.rod_accel[r][k] = (v[r][k] - self.rod_vel_at_control_start[r][k]) / period;
            }
        }
        self.invalid
    }
}
