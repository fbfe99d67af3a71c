//! The rapier world of one TT-4: six capsule rods, 24 explicit cables with motors, and the ground.
//!
//! [`Simulator`] hides the rapier plumbing (sets, pipeline, broad and narrow phase) behind the
//! robot's own terms: motor targets in, node positions, velocities, rest lengths and rod
//! accelerations out. Cable forces are recomputed from the rods' poses and applied before every
//! physics step (user forces persist in rapier, so each rod's force is reset first). Blow-ups —
//! non-finite values, rapier's NaN quarantine, a node faster than the speed limit, a cable
//! overstretched — mark the simulator invalid with the reason; they never pass silently.
//!
//! Submodules: [`anchor`] (where cables attach to the rods, rod twist), [`cable`] (cable law),
//! [`motors`] (encoder coordinates, per-motor speeds and offsets, control delay), [`link`] (the
//! control delay's per-command jitter), [`perturb`]
//! (setters that turn the built robot into a perturbed one), [`sensors`] (the rods'
//! accelerometers), [`terrain`] (flat, rough, steps,
//! rubble and slope ground), [`start`] (settled start states on a base face), [`statics`] (the
//! settled robot's figures and whether it stands), `kinematics`
//! (nodes, anchors and checks after each step). Its speed is measured by [`crate::bench`].

pub mod anchor;
pub mod cable;
mod control;
mod kinematics;
pub mod link;
pub mod motors;
pub mod perturb;
pub mod sensors;
pub mod start;
pub mod statics;
pub mod terrain;

pub use crate::geometry::node_rod;
use crate::geometry::{self, RODS_NODES};
use crate::params::{ParamError, SimConfig};
use crate::state::{CABLES, NODES, POS_OFFSET, REST_OFFSET, RODS, STATE_DIM, VEL_OFFSET};
use crate::trajectory::Invalid;
use anchor::{Anchor, RodFrame};
use cable::CableLaw;
use kinematics::{from_vec, to_vec};
use link::DelayJitter;
use motors::Motors;
use rapier3d::prelude::*;

/// The rapier state of one world. Everything but the pipeline (pure workspace) is cloneable, which
/// makes settled start states cheap, exact snapshots.
#[derive(Clone)]
struct RapierState {
    params: IntegrationParameters,
    gravity: Vector,
    islands: IslandManager,
    broad_phase: DefaultBroadPhase,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
}

/// One simulated TT-4.
pub struct Simulator {
    config: SimConfig,
    law: CableLaw,
    world: RapierState,
    pipeline: PhysicsPipeline,
    ccd: CCDSolver,
    rods: [RigidBodyHandle; RODS],
    /// Motor positions and targets (encoder coordinates), speeds, offsets and control delay.
    motors: Motors,
    /// The per-command extra delay of the link, if any.
    jitter: Option<DelayJitter>,
    /// Physics steps taken in the current control step (the emulator steps them as commands
    /// arrive).
    substep: usize,
    /// Node positions (m) and velocities (m/s), world frame, refreshed after every physics step.
    nodes: [[f64; 3]; NODES],
    node_vel: [[f64; 3]; NODES],
    /// Rod-centre velocities at the start of the current control step, and the mean rod-centre
    /// acceleration over the last completed control step (m/s²).
    rod_vel_at_control_start: [[f64; 3]; RODS],
    rod_accel: [[f64; 3]; RODS],
    /// The rod-axis accelerometer readings (`acc6`, m/s²) at the start of the current control
    /// step, i.e. what the policy read one control step ago; `None` at a start state.
    previous_acc6: Option<[f64; RODS]>,
    tension: [f64; CABLES],
    /// Cable anchors in their rods' frames, the rods' world frames, and the anchors' world
    /// positions (m) and velocities (m/s), refreshed with the nodes.
    anchors: [[Anchor; 2]; CABLES],
    frames: [RodFrame; RODS],
    anchor_pos: [[[f64; 3]; 2]; CABLES],
    anchor_vel: [[[f64; 3]; 2]; CABLES],
    time_s: f64,
    invalid: Option<Invalid>,
    build_cable_length: f64,
}

impl Clone for Simulator {
    fn clone(&self) -> Self {
        Self {
            config: self.config.clone(),
            law: self.law,
            world: self.world.clone(),
            pipeline: PhysicsPipeline::new(),
            ccd: CCDSolver::new(),
            rods: self.rods,
            motors: self.motors.clone(),
            jitter: self.jitter.clone(),
            substep: self.substep,
            nodes: self.nodes,
            node_vel: self.node_vel,
            rod_vel_at_control_start: self.rod_vel_at_control_start,
            rod_accel: self.rod_accel,
            previous_acc6: self.previous_acc6,
            tension: self.tension,
            anchors: self.anchors,
            frames: self.frames,
            anchor_pos: self.anchor_pos,
            anchor_vel: self.anchor_vel,
            time_s: self.time_s,
            invalid: self.invalid,
            build_cable_length: self.build_cable_length,
        }
    }
}

impl Simulator {
    /// Builds the robot at the Jessen equilibrium with node positions `nodes_world` (m, world frame),
    /// every rest length at nominal, at rest.
    pub fn with_nodes(
        config: &SimConfig,
        nodes_world: &[[f64; 3]; NODES],
    ) -> Result<Self, ParamError> {
        config.validate()?;
        let robot = &config.robot;
        let mut params = IntegrationParameters {
            dt: config.sim.dt_s as f32,
            num_solver_iterations: config.sim.solver_iterations,
            // Rolling capsules move a few mm per 1 ms step, far below their radius: no CCD needed.
            max_ccd_substeps: 0,
            ..Default::default()
        };
        params.length_unit = 1.0;
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        terrain::insert_ground(&mut colliders, &config.sim.terrain, config.sim.friction);
        let half = (robot.rod_length_m / 2.0 - robot.rod_radius_m) as f32;
        let mut rods = [RigidBodyHandle::invalid(); RODS];
        for (r, &(a, b)) in RODS_NODES.iter().enumerate() {
            let pa = nodes_world[a];
            let pb = nodes_world[b];
            let centre = [
                (pa[0] + pb[0]) / 2.0,
                (pa[1] + pb[1]) / 2.0,
                (pa[2] + pb[2]) / 2.0,
            ];
            let axis = geometry::normalize(geometry::sub(pa, pb));
            let rot = Rotation::from_rotation_arc(
                Vector::Z,
                Vector::new(axis[0] as f32, axis[1] as f32, axis[2] as f32),
            );
            let body = RigidBodyBuilder::dynamic()
                .pose(Pose::from_parts(
                    Vector::new(centre[0] as f32, centre[1] as f32, centre[2] as f32),
                    rot,
                ))
                .can_sleep(false)
                .build();
            let h = bodies.insert(body);
            let collider = ColliderBuilder::capsule_z(half, robot.rod_radius_m as f32)
                .mass(robot.rod_mass_kg as f32)
                .friction(config.sim.friction as f32)
                .friction_combine_rule(CoefficientCombineRule::Average)
                .restitution(0.0)
                .restitution_combine_rule(CoefficientCombineRule::Min);
            colliders.insert_with_parent(collider, h, &mut bodies);
            rods[r] = h;
        }
        let l0 = robot.nominal_rest_length_m();
        let g = config.sim.gravity_m_per_s2 as f32;
        let law = CableLaw::new(robot, config.sim.dt_s);
        let mut sim = Self {
            config: config.clone(),
            law,
            world: RapierState {
                params,
                gravity: Vector::new(0.0, 0.0, -g),
                islands: IslandManager::new(),
                broad_phase: DefaultBroadPhase::default(),
                narrow_phase: NarrowPhase::new(),
                bodies,
                colliders,
                impulse_joints: ImpulseJointSet::new(),
                multibody_joints: MultibodyJointSet::new(),
                soft_bodies: SoftBodySet::new(),
            },
            pipeline: PhysicsPipeline::new(),
            ccd: CCDSolver::new(),
            rods,
            motors: Motors::new(&law, l0),
            jitter: None,
            substep: 0,
            nodes: [[0.0; 3]; NODES],
            node_vel: [[0.0; 3]; NODES],
            rod_vel_at_control_start: [[0.0; 3]; RODS],
            rod_accel: [[0.0; 3]; RODS],
            previous_acc6: None,
            tension: [0.0; CABLES],
            anchors: [[Anchor {
                rod: 0,
                axial_m: 0.0,
                radial_body: [1.0, 0.0],
                radius_m: 0.0,
            }; 2]; CABLES],
            frames: [RodFrame::default(); RODS],
            anchor_pos: [[[0.0; 3]; 2]; CABLES],
            anchor_vel: [[[0.0; 3]; 2]; CABLES],
            time_s: 0.0,
            invalid: None,
            build_cable_length: robot.build_cable_length_m(),
        };
        sim.refresh_kinematics();
        sim.anchors = anchor::build_anchors(
            &sim.nodes,
            &sim.frames,
            robot.rod_length_m,
            robot.cable_anchor_radius_m,
        );
        sim.refresh_kinematics();
        Ok(sim)
    }

    /// The configuration this simulator was built from.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Sets the 24 motor targets (rest lengths in encoder coordinates, m) now, without the
    /// control delay; the motors move toward them at their speed limits on every physics step.
    /// Targets are clamped to the rest-length window.
    pub fn set_targets(&mut self, targets: &[f64]) {
        self.motors.set_targets(targets);
    }

    /// Sets the motor positions themselves (encoder coordinates, m), bypassing the motors and any
    /// delayed command (start states, tests).
    pub fn set_rest_lengths(&mut self, rest: &[f64]) {
        self.motors.set_positions(rest);
    }

    /// One physics step of `sim.dt_s`.
    pub fn step_physics(&mut self) {
        let mut force = [[0.0f64; 3]; RODS];
        let mut torque = [[0.0f64; 3]; RODS];
        let centres = self.rod_centres();
        self.motors.begin_step();
        for c in 0..CABLES {
            let [pa, pb] = self.anchor_pos[c];
            let [va, vb] = self.anchor_vel[c];
            let d = geometry::sub(pb, pa);
            let l = geometry::norm(d);
            let l0 = self.motors.advance(c, l, &self.law);
            let u = d.map(|v| v / l);
            let l_dot = geometry::dot(geometry::sub(vb, va), u);
            let t = self.law.tension(l, l_dot, l0);
            self.tension[c] = t;
            // End a is pulled toward b and b toward a.
            for (e, sign) in [(0, 1.0), (1, -1.0)] {
                let r = self.anchors[c][e].rod;
                let f = u.map(|v| sign * t * v);
                let arm = geometry::sub(self.anchor_pos[c][e], centres[r]);
                let tq = geometry::cross(arm, f);
                for k in 0..3 {
                    force[r][k] += f[k];
                    torque[r][k] += tq[k];
                }
            }
        }
        for (r, &h) in self.rods.iter().enumerate() {
            let body = &mut self.world.bodies[h];
            body.reset_forces(false);
            body.reset_torques(false);
            body.add_force(to_vec(force[r]), false);
            body.add_torque(to_vec(torque[r]), false);
        }
        self.step_rapier_only();
        self.motors.end_step();
        self.time_s += self.config.sim.dt_s;
        if self.invalid.is_none() && !self.pipeline.quarantine().is_empty() {
            self.invalid = Some(Invalid::Quarantine);
        }
        self.refresh_kinematics();
    }

    /// One rapier step with whatever forces are set, and nothing else: the bare-rapier baseline of
    /// [`crate::bench`]. Rollouts use [`Simulator::step_physics`].
    pub fn step_rapier_only(&mut self) {
        let w = &mut self.world;
        self.pipeline.step(
            w.gravity,
            &w.params,
            &mut w.islands,
            &mut w.broad_phase,
            &mut w.narrow_phase,
            &mut w.bodies,
            &mut w.colliders,
            &mut w.impulse_joints,
            &mut w.multibody_joints,
            &mut w.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
    }

    /// Writes the 96-d state (layout in [`crate::state`]).
    pub fn write_state(&self, x: &mut [f64]) {
        debug_assert_eq!(x.len(), STATE_DIM);
        let com = self.com();
        for i in 0..NODES {
            for k in 0..3 {
                x[POS_OFFSET + 3 * i + k] = self.nodes[i][k] - com[k];
                x[VEL_OFFSET + 3 * i + k] = self.node_vel[i][k];
            }
        }
        x[REST_OFFSET..REST_OFFSET + CABLES].copy_from_slice(self.motors.positions());
    }

    /// Centre of mass (m): the mean of the rod centres, i.e. of the nodes.
    pub fn com(&self) -> [f64; 3] {
        geometry::centroid(&self.nodes)
    }

    /// CoM velocity (m/s).
    pub fn com_velocity(&self) -> [f64; 3] {
        geometry::centroid(&self.node_vel)
    }

    /// Node positions (m, world frame).
    pub fn nodes(&self) -> &[[f64; 3]; NODES] {
        &self.nodes
    }

    /// Node velocities (m/s, world frame).
    pub fn node_velocities(&self) -> &[[f64; 3]; NODES] {
        &self.node_vel
    }

    /// Motor rest lengths as the encoders read them (m); the physical ones differ by the
    /// perturbation's offsets ([`Simulator::physical_rest_lengths`]).
    pub fn rest_lengths(&self) -> &[f64; CABLES] {
        self.motors.positions()
    }

    /// Physical rest lengths l0 the cables pull with (m).
    pub fn physical_rest_lengths(&self) -> [f64; CABLES] {
        std::array::from_fn(|c| self.motors.physical(c))
    }

    /// The motors: targets, speeds, offsets, control delay.
    pub fn motors(&self) -> &Motors {
        &self.motors
    }

    /// Cable tensions (N) of the last physics step.
    pub fn tensions(&self) -> &[f64; CABLES] {
        &self.tension
    }

    /// World positions (m) of each cable's two anchors (node a's end first, see
    /// [`geometry::CABLES_NODES`]).
    pub fn anchor_positions(&self) -> &[[[f64; 3]; 2]; CABLES] {
        &self.anchor_pos
    }

    /// Each rod's angular speed about its own axis (rad/s, signed along the body z axis).
    pub fn rod_axial_spin(&self) -> [f64; RODS] {
        let mut s = [0.0; RODS];
        for (r, &h) in self.rods.iter().enumerate() {
            s[r] = geometry::dot(from_vec(self.world.bodies[h].angvel()), self.frames[r].z);
        }
        s
    }

    /// Each rod's twist against its cables (rad; see [`anchor::rod_twist`]).
    pub fn rod_twist(&self) -> [f64; RODS] {
        anchor::rod_twist(&self.anchors, &self.frames, &self.anchor_pos)
    }

    /// Mean rod-centre acceleration over the last control step (m/s², world frame).
    pub fn rod_accelerations(&self) -> &[[f64; 3]; RODS] {
        &self.rod_accel
    }

    /// The `acc6` readings of one control step ago (m/s²); `None` at a start state.
    pub fn previous_acc6(&self) -> Option<&[f64; RODS]> {
        self.previous_acc6.as_ref()
    }

    /// Forgets the acceleration history (start states are at rest).
    pub fn clear_accelerations(&mut self) {
        self.rod_accel = [[0.0; 3]; RODS];
        self.previous_acc6 = None;
    }

    /// Simulated time since the build (s).
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The face the robot stands on (the one whose outward normal points most downward).
    pub fn ground_face(&self) -> usize {
        geometry::ground_face(&self.nodes, [0.0, 0.0, -1.0])
    }

    /// Why the state blew up, if it did.
    pub fn invalid(&self) -> Option<Invalid> {
        self.invalid
    }

    /// Total mechanical energy (J): rod kinetic energy (translation and rotation), gravitational
    /// potential and elastic energy of the taut cables.
    pub fn energy(&self) -> f64 {
        let g = self.config.sim.gravity_m_per_s2;
        let mut e = 0.0;
        for &h in &self.rods {
            let b = &self.world.bodies[h];
            e += b.kinetic_energy() as f64;
            e += b.mass() as f64 * g * b.translation().z as f64;
        }
        for (c, [a, b]) in self.anchor_pos.iter().enumerate() {
            let l = geometry::norm(geometry::sub(*a, *b));
            let stretch = (l - self.motors.physical(c)).max(0.0);
            e += 0.5 * self.law.stiffness * stretch * stretch;
        }
        e
    }

    /// Clears the cable forces left on the rods (the bare-rapier baseline of [`crate::bench`]).
    pub(crate) fn clear_user_forces(&mut self) {
        for &h in &self.rods {
            let b = &mut self.world.bodies[h];
            b.reset_forces(false);
            b.reset_torques(false);
        }
    }

    /// Resets the clock to zero (a settled start state begins at t = 0).
    pub(crate) fn reset_clock(&mut self) {
        self.time_s = 0.0;
    }
}
