//! Where the cables attach to the rods, and the rod twist that the attachment resists.
//!
//! A TT-4 cable ends at a rod's end cap, on the cap's rim, not on the rod's axis. With anchors on
//! the axis (`cable_anchor_radius_m = 0`), spinning a rod about its own axis costs nothing:
//! its axial inertia is that of a 25-mm tube (≈ 3.6e-5 kg m²) and no cable has a lever arm about
//! the axis, so the capsule's end spheres roll on the ground like ball casters. The hardware cannot
//! do that: a rod that turns winds its eight cables around its caps. With anchors on the rim
//! (`cable_anchor_radius_m` > 0, the default 8 mm, as NTRT's `tgBulletSpringCable` moves its anchors to the
//! rod's edge), a twist φ of a rod against its cables meets a restoring torque
//! ≈ Σ T r sin θ · sin φ (T tension, r anchor radius, θ the cable's angle to the rod), about
//! 0.84 N m/rad at the TT-4's pretension and r = 8 mm, against a ground-friction torque of at most
//! μ N r ≈ 0.1–0.3 N m.
//! The rods therefore turn with the structure, as on the robot. The derivation and the measurements
//! behind the choice are in docs/model.md.
//!
//! An anchor is fixed in its rod's body frame: an axial station (±L/2, the node) plus a radial
//! offset of length `anchor radius` pointing, at the build geometry, from the axis toward the cable's
//! other end. Node positions (the state, the observations) stay on the axis.

use crate::geometry::{self, CABLES_NODES, RODS_NODES, node_rod};
use crate::state::{CABLES, NODES, RODS};

/// One cable end, fixed in its rod's frame.
#[derive(Clone, Copy, Debug)]
pub struct Anchor {
    pub rod: usize,
    /// Axial station along the rod's body z axis (m): +L/2 at the rod's first node, −L/2 at its
    /// second (see [`RODS_NODES`]).
    pub axial_m: f64,
    /// Unit radial direction in the rod's body x–y plane, toward the cable's other end at build.
    pub radial_body: [f64; 2],
    /// Radial offset (m): the rod radius for surface anchors, 0 for axis anchors.
    pub radius_m: f64,
}

/// The world-frame axes of one rod's body frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct RodFrame {
    pub centre: [f64; 3],
    pub x: [f64; 3],
    pub y: [f64; 3],
    pub z: [f64; 3],
}

impl Anchor {
    /// The anchor's offset from the rod centre in the world frame (m).
    #[inline]
    pub fn arm(&self, f: &RodFrame) -> [f64; 3] {
        let [rx, ry] = self.radial_body;
        let mut arm = [0.0; 3];
        for k in 0..3 {
            arm[k] = f.z[k] * self.axial_m + (f.x[k] * rx + f.y[k] * ry) * self.radius_m;
        }
        arm
    }

    /// The anchor's radial unit direction in the world frame.
    #[inline]
    pub fn radial_world(&self, f: &RodFrame) -> [f64; 3] {
        let [rx, ry] = self.radial_body;
        [0, 1, 2].map(|k| f.x[k] * rx + f.y[k] * ry)
    }
}

/// The two anchors (node a's end, node b's end) of every cable, computed at the build geometry.
pub fn build_anchors(
    nodes: &[[f64; 3]; NODES],
    frames: &[RodFrame; RODS],
    rod_length_m: f64,
    radius_m: f64,
) -> [[Anchor; 2]; CABLES] {
    let half = rod_length_m / 2.0;
    CABLES_NODES.map(|(a, b)| {
        [(a, b), (b, a)].map(|(own, other)| {
            let rod = node_rod(own);
            let f = &frames[rod];
            let axial_m = if RODS_NODES[rod].0 == own {
                half
            } else {
                -half
            };
            let d = geometry::sub(nodes[other], nodes[own]);
            let (dx, dy) = (geometry::dot(d, f.x), geometry::dot(d, f.y));
            let n = (dx * dx + dy * dy).sqrt();
            Anchor {
                rod,
                axial_m,
                radial_body: [dx / n, dy / n],
                radius_m,
            }
        })
    })
}

/// Signed twist (rad) of each rod against its cables: the mean, over the rod's eight anchors, of
/// the angle about the rod axis from the anchor's radial direction to the direction of its cable
/// (perpendicular part). Zero at the build geometry; a rod that spins winds it up. Anchors on the
/// axis still carry a radial direction, so the measure is defined for both anchor models.
pub fn rod_twist(
    anchors: &[[Anchor; 2]; CABLES],
    frames: &[RodFrame; RODS],
    anchor_pos: &[[[f64; 3]; 2]; CABLES],
) -> [f64; RODS] {
    let mut sum = [0.0; RODS];
    let mut count = [0usize; RODS];
    for c in 0..CABLES {
        for e in 0..2 {
            let an = &anchors[c][e];
            let f = &frames[an.rod];
            let d = geometry::sub(anchor_pos[c][1 - e], anchor_pos[c][e]);
            let radial = an.radial_world(f);
            let tangent = geometry::cross(f.z, radial);
            let angle = geometry::dot(d, tangent).atan2(geometry::dot(d, radial));
            sum[an.rod] += angle;
            count[an.rod] += 1;
        }
    }
    [0, 1, 2, 3, 4, 5].map(|r| sum[r] / count[r] as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::jessen_anchor_length;

    #[test]
    fn axis_anchors_have_the_node_to_node_length() {
        let l = 1.033;
        let axis = jessen_anchor_length(l, 0.0);
        assert!((axis - geometry::jessen_cable_length(l)).abs() < 1e-12);
        // Each end moves by r · sin θ toward the other; at the Jessen geometry a cable meets one of
        // its rods at sin θ = 0.913 and the other at sin θ = 1/√3 = 0.577.
        let surface = jessen_anchor_length(l, 0.0127);
        assert!(
            (axis - surface - 0.0127 * (0.913 + 0.577)).abs() < 2e-4,
            "{surface}"
        );
    }

    #[test]
    fn every_node_belongs_to_the_rod_that_lists_it() {
        for (r, &(a, b)) in RODS_NODES.iter().enumerate() {
            assert_eq!(node_rod(a), r);
            assert_eq!(node_rod(b), r);
        }
    }
}
