//! Kinematics read back from rapier after every physics step: node and anchor positions and
//! velocities, rod frames, and the blow-up checks.

use super::anchor::RodFrame;
use super::{Invalid, Simulator};
use crate::geometry::{self, RODS_NODES};
use crate::state::{CABLES, RODS};
use rapier3d::prelude::*;

impl Simulator {
    /// Reads rod poses and velocities out of rapier, places nodes and anchors, and checks for
    /// blow-ups.
    pub(super) fn refresh_kinematics(&mut self) {
        let half = self.config.robot.rod_length_m / 2.0;
        let max_speed = self.config.sim.max_node_speed_m_per_s;
        let mut rod_vel = [([0.0; 3], [0.0; 3]); RODS];
        for (r, &(a, b)) in RODS_NODES.iter().enumerate() {
            let body = &self.world.bodies[self.rods[r]];
            let rot = *body.rotation();
            let c = from_vec(body.translation());
            let axis = from_vec(rot * Vector::Z);
            let v = from_vec(body.linvel());
            let w = from_vec(body.angvel());
            for (node, s) in [(a, half), (b, -half)] {
                let arm = axis.map(|x| x * s);
                self.nodes[node] = [c[0] + arm[0], c[1] + arm[1], c[2] + arm[2]];
                let wr = geometry::cross(w, arm);
                self.node_vel[node] = [v[0] + wr[0], v[1] + wr[1], v[2] + wr[2]];
            }
            self.frames[r] = RodFrame {
                centre: c,
                x: from_vec(rot * Vector::X),
                y: from_vec(rot * Vector::Y),
                z: axis,
            };
            rod_vel[r] = (v, w);
        }
        for c in 0..CABLES {
            for e in 0..2 {
                let an = &self.anchors[c][e];
                let f = &self.frames[an.rod];
                let arm = an.arm(f);
                let (v, w) = rod_vel[an.rod];
                let wr = geometry::cross(w, arm);
                self.anchor_pos[c][e] = [0, 1, 2].map(|k| f.centre[k] + arm[k]);
                self.anchor_vel[c][e] = [0, 1, 2].map(|k| v[k] + wr[k]);
            }
        }
        if self.invalid.is_some() {
            return;
        }
        let finite = self
            .nodes
            .iter()
            .chain(self.node_vel.iter())
            .all(|p| p.iter().all(|v| v.is_finite()));
        if !finite {
            self.invalid = Some(Invalid::NonFinite);
        } else if self.node_vel.iter().any(|v| geometry::norm(*v) > max_speed) {
            self.invalid = Some(Invalid::NodeTooFast);
        } else {
            let limit = self.build_cable_length * (1.0 + self.config.sim.max_cable_strain);
            let over = self
                .anchor_pos
                .iter()
                .any(|[a, b]| geometry::norm(geometry::sub(*a, *b)) > limit);
            if over {
                self.invalid = Some(Invalid::CableOverstrained);
            }
        }
    }

    pub(super) fn rod_centres(&self) -> [[f64; 3]; RODS] {
        let mut c = [[0.0; 3]; RODS];
        for (r, &(a, b)) in RODS_NODES.iter().enumerate() {
            for k in 0..3 {
                c[r][k] = (self.nodes[a][k] + self.nodes[b][k]) / 2.0;
            }
        }
        c
    }

    pub(super) fn rod_velocities(&self) -> [[f64; 3]; RODS] {
        let mut v = [[0.0; 3]; RODS];
        for (r, &(a, b)) in RODS_NODES.iter().enumerate() {
            for k in 0..3 {
                v[r][k] = (self.node_vel[a][k] + self.node_vel[b][k]) / 2.0;
            }
        }
        v
    }
}

#[inline]
pub(super) fn to_vec(v: [f64; 3]) -> Vector {
    Vector::new(v[0] as f32, v[1] as f32, v[2] as f32)
}

#[inline]
pub(super) fn from_vec(v: Vector) -> [f64; 3] {
    [v.x as f64, v.y as f64, v.z as f64]
}
