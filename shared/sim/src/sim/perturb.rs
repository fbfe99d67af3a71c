//! Setters that turn a built (or settled) robot into a different one: rod masses, friction,
//! cable stiffness and damping, the motors' rest-length offsets and speeds, and the control delay.
//! [`crate::randomization::Perturbation::apply`] uses them with one draw.
//!
//! Why setters on the live world rather than a rebuilt simulator: a settled start state is a
//! clone of one settled world, and rebuilding would discard it. rapier recomputes a body's mass
//! properties from its colliders at the next step (a collider's `set_mass` flags the change;
//! inertia scales with the mass at the same shape) and combines contact friction from the
//! colliders' materials afresh at every step, so changing them in place is exact. Cable stiffness
//! and damping live in the cable law, which is read on every step. Setting a value equal to the
//! current one changes nothing, to the bit: the nominal draw leaves the simulator untouched.

use super::Simulator;
use crate::state::{CABLES, RODS};

impl Simulator {
    /// Sets the mass of each rod (kg, indexed as [`crate::geometry::RODS_NODES`]).
    pub fn set_rod_masses_kg(&mut self, masses_kg: &[f64; RODS]) {
        for (&h, &m) in self.rods.iter().zip(masses_kg) {
            let colliders: Vec<_> = self.world.bodies[h].colliders().to_vec();
            for c in colliders {
                if let Some(co) = self.world.colliders.get_mut(c) {
                    co.set_mass(m as f32);
                }
            }
        }
    }

    /// Rod masses (kg), as rapier holds them.
    pub fn rod_masses_kg(&self) -> [f64; RODS] {
        std::array::from_fn(|r| {
            let b = &self.world.bodies[self.rods[r]];
            b.colliders()
                .iter()
                .map(|&c| self.world.colliders[c].mass() as f64)
                .sum()
        })
    }

    /// Sets the friction coefficient of every collider: rods, ground and terrain blocks (they
    /// combine by their average, so this is the rod–ground friction).
    pub fn set_friction(&mut self, mu: f64) {
        let mu = mu as f32;
        let unchanged = self.world.colliders.iter().all(|(_, c)| c.friction() == mu);
        if !unchanged {
            for (_, c) in self.world.colliders.iter_mut() {
                c.set_friction(mu);
            }
        }
    }

    /// Friction coefficient of the rods.
    pub fn friction(&self) -> f64 {
        let h = self.world.bodies[self.rods[0]].colliders()[0];
        self.world.colliders[h].friction() as f64
    }

    /// Cable stiffness and damping at `stiffness_factor` and `damping_factor` times the robot's
    /// parameters (not compounding: a second call replaces the first).
    pub fn scale_cables(&mut self, stiffness_factor: f64, damping_factor: f64) {
        let r = &self.config.robot;
        self.law.stiffness = r.cable_stiffness_n_per_m * stiffness_factor;
        self.law.damping = r.cable_damping_ns_per_m * damping_factor;
    }

    /// Cable stiffness (N/m) and damping (N s/m) in use.
    pub fn cable_stiffness_damping(&self) -> (f64, f64) {
        (self.law.stiffness, self.law.damping)
    }

    /// Physical rest length minus encoder reading of each cable (m).
    pub fn set_rest_offsets_m(&mut self, offsets_m: &[f64; CABLES]) {
        self.motors.set_offsets_m(offsets_m);
    }

    /// Each motor's speed as a factor of the robot's `motor_speed_m_per_s`.
    pub fn set_motor_speed_factors(&mut self, factors: &[f64; CABLES]) {
        self.motors.set_speed_factors(&self.law, factors);
    }

    /// The control delay: a command given to [`Simulator::step_control`] takes effect
    /// `delay_ms` later, rounded to whole physics steps.
    pub fn set_control_delay_ms(&mut self, delay_ms: f64) {
        let steps = (delay_ms / (self.config.sim.dt_s * 1e3)).round();
        self.motors.set_delay_steps(steps.max(0.0) as u64);
    }

    /// The control delay in use (ms, whole physics steps).
    pub fn control_delay_ms(&self) -> f64 {
        self.motors.delay_steps() as f64 * self.config.sim.dt_s * 1e3
    }

    /// Each command's extra delay on top of the control delay ([`super::link`]); `None`, or a
    /// model without jitter, gives every command exactly the control delay.
    pub fn set_delay_jitter(&mut self, jitter: Option<super::link::DelayJitter>) {
        self.jitter = jitter.filter(|j| !j.model().is_none());
    }
}
