//! Where the rods' accelerometers point and what the rod-axis ones read: the sensors the
//! simulator carries, which the observation spaces ([`crate::obs`]) are made of and the control
//! step remembers (`acc6-prev`). The conventions (specific force, the two sensing axes) are
//! documented with the observation spaces.

use super::Simulator;
use crate::geometry::{self, RODS_NODES};
use crate::state::RODS;

/// The six rod-axis accelerometer readings (m/s²; the `acc6` observation block) of the
/// simulator's state.
pub fn acc6_readings(sim: &Simulator) -> [f64; RODS] {
    let frames = sensing_axes(sim);
    let g = sim.config().sim.gravity_m_per_s2;
    let acc = sim.rod_accelerations();
    std::array::from_fn(|r| geometry::dot([acc[r][0], acc[r][1], acc[r][2] + g], frames[r].axis))
}

/// The two sensing axes of a rod (unit vectors, world frame).
#[derive(Clone, Copy, Debug)]
pub struct SensingAxes {
    pub axis: [f64; 3],
    pub radial: [f64; 3],
}

/// The sensing axes of every rod.
pub fn sensing_axes(sim: &Simulator) -> [SensingAxes; RODS] {
    let nodes = sim.nodes();
    let com = sim.com();
    let mut frames = [SensingAxes {
        axis: [0.0; 3],
        radial: [0.0; 3],
    }; RODS];
    for (frame, &(a, b)) in frames.iter_mut().zip(RODS_NODES.iter()) {
        let axis = geometry::normalize(geometry::sub(nodes[a], nodes[b]));
        let centre = [0, 1, 2].map(|k| (nodes[a][k] + nodes[b][k]) / 2.0 - com[k]);
        let along = geometry::dot(centre, axis);
        let radial = geometry::normalize([0, 1, 2].map(|k| centre[k] - along * axis[k]));
        *frame = SensingAxes { axis, radial };
    }
    frames
}
