//! Start states: the robot settled at rest on a chosen closed base face, oriented so that rolling
//! along that face's belt heads along world +x.

use super::Simulator;
use crate::geometry::{self, BELTS};
use crate::params::{ParamError, SimConfig};
use crate::state::NODES;

/// The heading of every start state (world frame): the belt's rolling direction.
pub const HEADING: [f64; 3] = [1.0, 0.0, 0.0];

/// Drop height of the lowest rod surface above the ground before settling (m).
const DROP_M: f64 = 0.02;

/// The belt used to orient a base face: the default belt when the face is on it, else the first
/// belt that contains it. Returns (axis face, rolling cycle).
fn belt_of(face: usize) -> Option<(usize, [usize; 6])> {
    BELTS
        .iter()
        .find(|(_, _, cycle)| cycle.contains(&face))
        .map(|&(axis, _, cycle)| (axis, cycle))
}

/// Node positions (m, world) of the Jessen robot standing on `base_face`, heading +x along its belt,
/// lowest rod surface `DROP_M` above z = 0.
pub fn oriented_nodes(
    config: &SimConfig,
    base_face: usize,
) -> Result<[[f64; 3]; NODES], ParamError> {
    if !geometry::is_closed(base_face) {
        return Err(ParamError::new(
            "base",
            base_face,
            "must be a closed face: one of 0, 2, 5, 7, 8, 10, 13, 15",
        ));
    }
    let (axis_face, cycle) = belt_of(base_face).expect("every closed face lies on a belt");
    let body = geometry::jessen_nodes(config.robot.rod_length_m);
    let up = geometry::face_normal(&body, base_face).map(|v| -v);
    let axis = geometry::face_normal(&body, axis_face);
    let i = cycle.iter().position(|&f| f == base_face).expect("on belt");
    let next = geometry::face_normal(&body, cycle[(i + 1) % 6]);
    let mut heading = geometry::normalize(geometry::cross(up, axis));
    if geometry::dot(heading, next) < 0.0 {
        heading = heading.map(|v| -v);
    }
    let side = geometry::cross(up, heading);
    let mut world = [[0.0; 3]; NODES];
    for (w, b) in world.iter_mut().zip(body.iter()) {
        *w = [
            geometry::dot(heading, *b),
            geometry::dot(side, *b),
            geometry::dot(up, *b),
        ];
    }
    let lowest = world.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
    let lift = config.robot.rod_radius_m + DROP_M - lowest;
    for p in &mut world {
        p[2] += lift;
    }
    Ok(world)
}

impl Simulator {
    /// The robot dropped onto `base_face` and settled for `sim.settle_s` with every motor at
    /// nominal; the clock restarts at zero and the accelerometers read gravity only.
    pub fn settled_on(config: &SimConfig, base_face: usize) -> Result<Self, ParamError> {
        let nodes = oriented_nodes(config, base_face)?;
        let mut sim = Simulator::with_nodes(config, &nodes)?;
        sim.settle(config.sim.settle_s);
        Ok(sim)
    }

    /// Lets the robot settle for `seconds` with its motors as they are (physics steps only), then
    /// forgets the accelerations and restarts the clock: a start state at rest.
    pub fn settle(&mut self, seconds: f64) {
        let steps = (seconds / self.config.sim.dt_s).round() as usize;
        for _ in 0..steps {
            self.step_physics();
        }
        self.clear_accelerations();
        self.reset_clock();
    }
}
