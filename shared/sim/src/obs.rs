//! Reading an observation space ([`ObservationSpace`], defined with the model in
//! `tt4_model::obs_space`, re-exported here) off the simulator: [`Observe::observe`] writes
//! what the sensors of a space read in the simulator's current state, and [`add_noise`] the
//! additive sensor noise of a rollout.

pub use tt4_model::obs_space::*;

use crate::geometry::{self, RODS_NODES};
use crate::sim::Simulator;
use crate::sim::sensors::{acc6_readings, sensing_axes};
use crate::state::{CABLES, RODS};
use rand::Rng;
use rand_distr::StandardNormal;

/// What a space reads in the simulator.
pub trait Observe {
    /// Writes the observation of the simulator's current state into `out` (length `dim()`).
    fn observe(&self, sim: &Simulator, out: &mut [f64]);
}

impl Observe for ObservationSpace {
    fn observe(&self, sim: &Simulator, out: &mut [f64]) {
        assert_eq!(
            out.len(),
            self.dim(),
            "observation buffer of {}",
            self.name()
        );
        let frames = sensing_axes(sim);
        let g = [0.0, 0.0, -sim.config().sim.gravity_m_per_s2];
        let acc = sim.rod_accelerations();
        let specific = |r: usize, gravity: bool| -> [f64; 3] {
            if gravity {
                geometry::sub(acc[r], g)
            } else {
                acc[r]
            }
        };
        let mut i = 0;
        for &block in self.blocks() {
            match block {
                ObsBlock::Acc12 { gravity } => {
                    for (r, frame) in frames.iter().enumerate() {
                        let f = specific(r, gravity);
                        out[i] = geometry::dot(f, frame.axis);
                        out[i + 1] = geometry::dot(f, frame.radial);
                        i += 2;
                    }
                }
                ObsBlock::Acc6 { gravity } => {
                    for (r, frame) in frames.iter().enumerate() {
                        out[i] = geometry::dot(specific(r, gravity), frame.axis);
                        i += 1;
                    }
                }
                ObsBlock::Acc3 { gravity } => {
                    for r in ACC3_RODS {
                        out[i] = geometry::dot(specific(r, gravity), frames[r].axis);
                        i += 1;
                    }
                }
                ObsBlock::Gravity => {
                    let up = g.map(|v| -v);
                    for frame in &frames {
                        out[i] = geometry::dot(up, frame.axis);
                        out[i + 1] = geometry::dot(up, frame.radial);
                        i += 2;
                    }
                }
                ObsBlock::Rods => {
                    let nodes = sim.nodes();
                    for &(a, b) in &RODS_NODES {
                        out[i..i + 3].copy_from_slice(&geometry::sub(nodes[a], nodes[b]));
                        i += 3;
                    }
                }
                ObsBlock::Motors => {
                    out[i..i + CABLES].copy_from_slice(sim.rest_lengths());
                    i += CABLES;
                }
                ObsBlock::Command => {
                    out[i..i + CABLES].copy_from_slice(sim.motors().commanded());
                    i += CABLES;
                }
                ObsBlock::Acc6Previous => {
                    let previous = match sim.previous_acc6() {
                        Some(p) => *p,
                        None => acc6_readings(sim),
                    };
                    out[i..i + RODS].copy_from_slice(&previous);
                    i += RODS;
                }
                ObsBlock::Compass => {
                    for frame in &frames {
                        out[i] = frame.axis[0];
                        i += 1;
                    }
                }
            }
        }
    }
}

/// Adds independent Gaussian sensor noise of standard deviation `std` to every entry.
pub fn add_noise(out: &mut [f64], std: f64, rng: &mut impl Rng) {
    if std > 0.0 {
        for v in out {
            *v += std * rng.sample::<f64, _>(StandardNormal);
        }
    }
}
