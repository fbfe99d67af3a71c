//! The hand-engineered punctuated-rolling gait ([`PunctuatedRolling`], the simulator's state
//! machine) run from sensor frames alone.
//!
//! The simulator's gait reads the 96-d state; on the robot it gets what the sensors give:
//! - the ground face from the six IMU readings ([`FaceSignatures`]), which is unambiguous: the
//!   readings fix "up" in the body frame, and no two faces share a signature;
//! - "released" from the encoders (every motor within 1 cm of nominal, as in the simulator);
//! - "at rest" from the IMUs instead of the CoM speed: the readings match a face's at-rest
//!   signature (cosine, norm) and barely changed since the last frame;
//! - the step direction from the face alone. Yaw (and so the world heading) is invisible to
//!   accelerometers, so instead of "the closed neighbour toward +x" the gait rolls along the
//!   default belt ([`BELT`]) in its cyclic order, which is what the simulator's gait does from
//!   every belt base: rolling about the belt's fixed axis keeps one heading.

use crate::pilot::{Decision, Pilot};
use crate::protocol::SensorFrame;
use crate::sensing::FaceSignatures;
use tt4_shared::controller::hand::{PunctuatedRolling, edge_cable, step_cable};
use tt4_shared::geometry::{self, BELT};
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::state::{ACTION_DIM, RODS};

/// Every motor this close to nominal counts as released (m), as in the simulator's gait.
const RELEASED_TOLERANCE_M: f64 = 0.01;
/// At rest: cosine to the face signature, relative norm error, and largest change of one reading
/// since the last frame (m/s²). Measured on the simulator's gait: at rest 0.9998 / 0.02 / 0.19,
/// while tipping below 0.95 / above 0.05 / above 1.
const REST_COSINE: f64 = 0.995;
const REST_NORM_ERROR: f64 = 0.05;
const REST_CHANGE_M_PER_S2: f64 = 0.4;

/// The punctuated-rolling gait on sensor frames.
pub struct SensorHand {
    signatures: FaceSignatures,
    space: ObservationSpace,
    gait: PunctuatedRolling,
    previous: Option<[f64; RODS]>,
}

impl SensorHand {
    /// The gait for the robot of `config`, cycling every `period_s` seconds of robot time.
    pub fn new(config: &SimConfig, period_s: f64) -> Self {
        Self {
            signatures: FaceSignatures::new(config),
            space: ObservationSpace::acc6(),
            gait: PunctuatedRolling::new(&config.robot, period_s),
            previous: None,
        }
    }

    /// The next face and the cable to contract from ground face `face`.
    pub fn plan(face: usize) -> Option<(usize, usize)> {
        if geometry::is_closed(face) {
            let next = geometry::belt_successor(face).or_else(|| {
                // An axis face of the belt: any neighbour is on the belt; take the first.
                geometry::closed_neighbours(face)
                    .into_iter()
                    .map(|(_, c)| c)
                    .find(|c| BELT.contains(c))
            })?;
            return Some((next, step_cable(face, next)?));
        }
        // An open face: roll onto a closed neighbour (the forward one when both are on the
        // belt) by contracting the cable on the edge they share.
        let closed: Vec<usize> = geometry::face_neighbours(face)
            .into_iter()
            .filter(|&g| geometry::is_closed(g))
            .collect();
        let next = closed
            .iter()
            .copied()
            .find(|&g| {
                closed
                    .iter()
                    .any(|&h| geometry::belt_successor(h) == Some(g))
            })
            .or_else(|| closed.iter().copied().find(|g| BELT.contains(g)))
            .or_else(|| closed.first().copied())?;
        Some((next, edge_cable(face, next)?))
    }
}

impl Pilot for SensorHand {
    fn name(&self) -> &str {
        "hand"
    }

    fn obs_space(&self) -> &ObservationSpace {
        &self.space
    }

    fn reset(&mut self) {
        self.gait.reset();
        self.previous = None;
    }

    fn act(
        &mut self,
        t: u64,
        frame: &SensorFrame,
        _obs: &[f64],
        u: &mut [f64; ACTION_DIM],
    ) -> Decision {
        let acc = frame.acc.map(|a| a as f64);
        let estimate = self.signatures.classify(&acc);
        let nominal = self.gait.nominal_m();
        let previous = self.previous;
        let ready = || {
            let released = frame
                .encoders
                .iter()
                .all(|&l| (l as f64 - nominal).abs() < RELEASED_TOLERANCE_M);
            let settled = previous.is_some_and(|p| {
                p.iter()
                    .zip(&acc)
                    .all(|(a, b)| (a - b).abs() < REST_CHANGE_M_PER_S2)
            });
            released
                && estimate.cosine > REST_COSINE
                && (estimate.norm_ratio - 1.0).abs() < REST_NORM_ERROR
                && settled
        };
        self.gait.act(t, estimate.face, ready, Self::plan, u);
        self.previous = Some(acc);
        Decision::Command
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tt4_shared::geometry::{CLOSED_FACES, FACES, FACES_NODES};

    #[test]
    fn the_belt_plan_matches_the_lookup_table_and_covers_every_face() {
        for (i, &f) in BELT.iter().enumerate() {
            let (next, cable) = SensorHand::plan(f).unwrap();
            assert_eq!(next, BELT[(i + 1) % BELT.len()]);
            assert_eq!(step_cable(f, next), Some(cable));
        }
        for f in 0..FACES {
            let (next, cable) = SensorHand::plan(f).unwrap_or_else(|| panic!("face {f}"));
            assert!(CLOSED_FACES.contains(&next), "face {f} -> {next}");
            let (a, b) = tt4_shared::geometry::CABLES_NODES[cable];
            assert!(
                FACES_NODES[f].contains(&a) && FACES_NODES[f].contains(&b),
                "face {f}: cable {cable} is not on it"
            );
        }
    }
}
