//! The hand-engineered "punctuated rolling" gait (NTRT `T6RollingController`, E. Zhu): on a closed
//! base face, contract the one bottom-triangle cable that tips the robot onto the next closed face
//! toward the heading, until it lands there (or 3 s pass); release every cable to nominal; wait until
//! the motors are back and the robot is at rest; repeat.
//!
//! The lookup table ([`LOOKUP`]) is NTRT's (`T6RollingController.cpp`, its `node*AP` rows, branch
//! `WorldImporter`, `src/dev/ezhu/6BarTensegrity/controllers/`); [`search_table`] rebuilds it by
//! trying every bottom-triangle cable of every closed face in the simulator, and a test checks the
//! two agree.

use super::Controller;
use crate::geometry::{self, CLOSED_FACES, FACES_NODES};
use crate::params::{ParamError, RobotParams, SimConfig};
use crate::sim::Simulator;
use crate::sim::start::HEADING;
use crate::state::{ACTION_DIM, NODES, REST_OFFSET, VEL_OFFSET, node_positions};

/// Closed → closed steps of NTRT's table: (from, to, cable to contract).
pub const LOOKUP: [(usize, usize, usize); 24] = [
    (0, 2, 0),
    (0, 5, 16),
    (0, 13, 2),
    (2, 0, 1),
    (2, 7, 18),
    (2, 15, 3),
    (5, 0, 17),
    (5, 7, 12),
    (5, 8, 15),
    (7, 2, 19),
    (7, 5, 13),
    (7, 10, 14),
    (8, 10, 9),
    (8, 13, 23),
    (8, 5, 11),
    (10, 8, 8),
    (10, 15, 21),
    (10, 7, 10),
    (13, 8, 22),
    (13, 15, 5),
    (13, 0, 6),
    (15, 10, 20),
    (15, 13, 4),
    (15, 2, 7),
];

/// The cable to contract to roll from closed face `from` to closed face `to`.
pub fn step_cable(from: usize, to: usize) -> Option<usize> {
    LOOKUP
        .iter()
        .find(|&&(f, t, _)| f == from && t == to)
        .map(|&(_, _, c)| c)
}

/// Rest-state thresholds of the reset phase.
const REST_TOLERANCE_M: f64 = 0.01;
const REST_SPEED_M_PER_S: f64 = 0.05;
/// Give up a step after this long (s), as NTRT does.
pub const STEP_TIMEOUT_S: f64 = 3.0;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// All cables at nominal, waiting for the robot to come to rest.
    Reset,
    /// Contracting `cable` until the ground face is `target`, started at control step `since`.
    Step {
        cable: usize,
        target: usize,
        since: u64,
    },
}

/// The punctuated-rolling state machine, whatever senses the robot: the simulator's gait
/// ([`HandEngineered`], from the 96-d state) and the gateway's (from the IMUs and encoders) are
/// this machine with two ways of seeing the ground face and "ready".
#[derive(Clone, Debug)]
pub struct PunctuatedRolling {
    nominal_m: f64,
    contract_m: f64,
    control_period_s: f64,
    phase: Phase,
}

impl PunctuatedRolling {
    /// The gait of `robot` (nominal and contracted rest lengths), stepped every
    /// `control_period_s` seconds.
    pub fn new(robot: &RobotParams, control_period_s: f64) -> Self {
        Self {
            nominal_m: robot.nominal_rest_length_m(),
            contract_m: robot.rest_length_min_m,
            control_period_s,
            phase: Phase::Reset,
        }
    }

    /// Nominal rest length (m): what every cable is released to.
    pub fn nominal_m(&self) -> f64 {
        self.nominal_m
    }

    pub fn reset(&mut self) {
        self.phase = Phase::Reset;
    }

    /// One control step `t` on ground face `face`: a step ends when the robot lands on its
    /// target (or after [`STEP_TIMEOUT_S`]); at reset, once `ready()` (motors released, robot at
    /// rest), `plan(face)` gives the next (target face, cable to contract). Writes the targets.
    pub fn act(
        &mut self,
        t: u64,
        face: usize,
        ready: impl FnOnce() -> bool,
        plan: impl FnOnce(usize) -> Option<(usize, usize)>,
        u: &mut [f64],
    ) {
        if let Phase::Step { target, since, .. } = self.phase {
            let timed_out = t.saturating_sub(since) as f64 * self.control_period_s > STEP_TIMEOUT_S;
            if face == target || timed_out {
                self.phase = Phase::Reset;
            }
        }
        if self.phase == Phase::Reset
            && ready()
            && let Some((target, cable)) = plan(face)
        {
            self.phase = Phase::Step {
                cable,
                target,
                since: t,
            };
        }
        u.fill(self.nominal_m);
        if let Phase::Step { cable, .. } = self.phase {
            u[cable] = self.contract_m;
        }
    }
}

/// The punctuated-rolling controller of the simulator: it reads the ground face, the motors and
/// the CoM speed from the state, and steps toward the heading.
#[derive(Clone, Debug)]
pub struct HandEngineered {
    gait: PunctuatedRolling,
}

impl HandEngineered {
    pub fn new(config: &SimConfig) -> Self {
        Self {
            gait: PunctuatedRolling::new(&config.robot, config.sim.control_period_s),
        }
    }

    /// Plans the next step from ground face `face` (nodes relative to the CoM, world frame): the
    /// closed face toward the heading and the cable to contract.
    fn plan(nodes: &[[f64; 3]; NODES], face: usize) -> Option<(usize, usize)> {
        let toward = |g: usize| geometry::dot(geometry::face_normal(nodes, g), HEADING);
        if geometry::is_closed(face) {
            let (_, next) = geometry::closed_neighbours(face)
                .into_iter()
                .max_by(|a, b| toward(a.1).total_cmp(&toward(b.1)))?;
            Some((next, step_cable(face, next)?))
        } else {
            // An open face: roll onto the better of its two closed neighbours by contracting the
            // cable on the edge they share (NTRT's open → closed recovery entries).
            let next = geometry::face_neighbours(face)
                .into_iter()
                .filter(|&g| geometry::is_closed(g))
                .max_by(|&a, &b| toward(a).total_cmp(&toward(b)))?;
            Some((next, edge_cable(face, next)?))
        }
    }
}

/// The cable on the edge that faces `a` and `b` share.
pub fn edge_cable(a: usize, b: usize) -> Option<usize> {
    let shared: Vec<usize> = FACES_NODES[a]
        .into_iter()
        .filter(|n| FACES_NODES[b].contains(n))
        .collect();
    geometry::cable_between(*shared.first()?, *shared.get(1)?)
}

impl Controller for HandEngineered {
    fn name(&self) -> &str {
        "hand"
    }

    fn reset(&mut self) {
        self.gait.reset();
    }

    fn act(&mut self, t: usize, x: &[f64], _o: &[f64], _noise: &[f64], u: &mut [f64]) {
        debug_assert_eq!(x.len(), VEL_OFFSET + 60);
        let nodes = node_positions(x);
        let face = geometry::ground_face(&nodes, [0.0, 0.0, -1.0]);
        let nominal = self.gait.nominal_m();
        let ready = || {
            let rest = &x[REST_OFFSET..REST_OFFSET + ACTION_DIM];
            let released = rest.iter().all(|l| (l - nominal).abs() < REST_TOLERANCE_M);
            let v = crate::cost::StepCost::com_velocity(x);
            released && geometry::norm(v) < REST_SPEED_M_PER_S
        };
        self.gait
            .act(t as u64, face, ready, |f| Self::plan(&nodes, f), u);
    }
}

/// One entry found by [`search_table`]: contracting `cable` on closed face `from` landed on `landed`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct SearchedStep {
    pub from: usize,
    pub cable: usize,
    pub landed: usize,
}

/// Builds the lookup table in the simulator: on each closed face, contract each of its three
/// (bottom-triangle) cables alone for up to `STEP_TIMEOUT_S` + 1 s and record the closed face it
/// lands on. Entries that do not tip onto a neighbouring closed face are left out.
pub fn search_table(config: &SimConfig) -> Result<Vec<SearchedStep>, ParamError> {
    let mut out = Vec::new();
    let nominal = config.robot.nominal_rest_length_m();
    let steps = ((STEP_TIMEOUT_S + 1.0) / config.sim.control_period_s) as usize;
    for &from in &CLOSED_FACES {
        let start = Simulator::settled_on(config, from)?;
        for (a, b) in geometry::face_edges(from) {
            let cable = geometry::cable_between(a, b).expect("closed faces are all cables");
            let mut sim = start.clone();
            let mut u = [nominal; ACTION_DIM];
            u[cable] = config.robot.rest_length_min_m;
            for _ in 0..steps {
                if sim.step_control(&u).is_some() {
                    break;
                }
                let face = sim.ground_face();
                if face != from && geometry::is_closed(face) {
                    break;
                }
            }
            let landed = sim.ground_face();
            let neighbour = geometry::closed_neighbours(from)
                .iter()
                .any(|&(_, c)| c == landed);
            if sim.invalid().is_none() && neighbour {
                out.push(SearchedStep {
                    from,
                    cable,
                    landed,
                });
            }
        }
    }
    Ok(out)
}
