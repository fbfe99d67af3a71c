//! What a settled robot looks like, and whether it stands: the figures docs/model.md and
//! docs/robots.md quote for a robot at rest (CoM height, parallel-rod spacing, cable tensions),
//! and the check that refuses a description whose structure collapses or flies apart when it is
//! dropped on a base and left to settle.

use super::Simulator;
use crate::geometry::{self, RODS_NODES};
use crate::params::{ParamError, SimConfig};
use crate::state::{CABLES, RODS};
use crate::trajectory::Invalid;

/// A robot settled on one base.
#[derive(Clone, Debug, PartialEq)]
pub struct Statics {
    /// Height of the centre of mass (m).
    pub com_height_m: f64,
    /// Mean distance between the centres of the parallel rod pairs (m).
    pub rod_spacing_m: f64,
    /// The closest approach of two rod axes (m), and the rods it is between.
    pub closest_rods_m: f64,
    pub closest_pair: (usize, usize),
    /// The farthest a node is from the centre of mass (m).
    pub extent_m: f64,
    /// Cable tensions (N): least, mean and largest.
    pub tension_n: [f64; 3],
    /// Cables without tension.
    pub slack_cables: usize,
    /// Why the simulator marked the state blown up while it settled, if it did.
    pub invalid: Option<Invalid>,
}

impl Statics {
    /// Drops the robot onto `base` and lets it settle (`sim.settle_s`); refuses only what the
    /// simulator itself refuses (parameters, a base that is not closed).
    pub fn settled_on(config: &SimConfig, base: usize) -> Result<Self, ParamError> {
        Ok(Self::of(&Simulator::settled_on(config, base)?))
    }

    /// The figures of `sim` as it stands now.
    pub fn of(sim: &Simulator) -> Self {
        let n = sim.nodes();
        let ends = |r: usize| (n[RODS_NODES[r].0], n[RODS_NODES[r].1]);
        let centre = |r: usize| {
            let (a, b) = ends(r);
            [0, 1, 2].map(|k| (a[k] + b[k]) / 2.0)
        };
        let rod_spacing_m = (0..RODS / 2)
            .map(|p| geometry::norm(geometry::sub(centre(2 * p), centre(2 * p + 1))))
            .sum::<f64>()
            / (RODS / 2) as f64;
        let (mut closest_rods_m, mut closest_pair) = (f64::INFINITY, (0, 1));
        for i in 0..RODS {
            for j in i + 1..RODS {
                let (a, b) = ends(i);
                let (c, d) = ends(j);
                let gap = segment_distance(a, b, c, d);
                // NaN (a blown-up state) counts as the closest, so it is never taken for standing.
                if gap.is_nan() || gap < closest_rods_m {
                    (closest_rods_m, closest_pair) = (gap, (i, j));
                }
            }
        }
        let com = sim.com();
        let extent_m = n
            .iter()
            .map(|&p| geometry::norm(geometry::sub(p, com)))
            .fold(0.0, f64::max);
        let t = sim.tensions();
        let tension_n = [
            t.iter().copied().fold(f64::INFINITY, f64::min),
            t.iter().sum::<f64>() / CABLES as f64,
            t.iter().copied().fold(0.0, f64::max),
        ];
        Self {
            com_height_m: com[2],
            rod_spacing_m,
            closest_rods_m,
            closest_pair,
            extent_m,
            tension_n,
            slack_cables: t.iter().filter(|&&x| x.is_nan() || x <= 0.0).count(),
            invalid: sim.invalid(),
        }
    }

    /// Whether the structure stands: the simulator found no blow-up, every figure finite, the CoM at least a quarter of a rod
    /// length high and no two rods through each other (else it collapsed), no node farther from
    /// the CoM than a rod's length (else it flew apart), and some cable in tension. The error
    /// says what was measured.
    pub fn stands(&self, config: &SimConfig) -> Result<(), String> {
        let (length, radius) = (config.robot.rod_length_m, config.robot.rod_radius_m);
        let figures = format!(
            "settled: CoM {:.3} m high, parallel rods {:.3} m apart, rods {} and {} {:.4} m apart, \
             nodes up to {:.3} m from the CoM, tensions {:.2}–{:.2} N ({} slack){}",
            self.com_height_m,
            self.rod_spacing_m,
            self.closest_pair.0,
            self.closest_pair.1,
            self.closest_rods_m,
            self.extent_m,
            self.tension_n[0],
            self.tension_n[2],
            self.slack_cables,
            self.invalid
                .map_or(String::new(), |why| format!(", the simulator: {why:?}"))
        );
        let finite = [self.com_height_m, self.extent_m, self.closest_rods_m]
            .iter()
            .chain(&self.tension_n)
            .all(|x| x.is_finite());
        if !finite {
            return Err(format!("the structure blew up when settled ({figures})"));
        }
        // A tensegrity stands on its rods' span: the six-bar's CoM settles at 0.42 of a rod
        // length. Lying flat, the rods rest on the ground and on each other (a radius or two).
        if self.com_height_m < length / 4.0 {
            return Err(format!(
                "the structure collapses when settled: its CoM is lower than a quarter of a rod \
                 length ({:.3} m) ({figures})",
                length / 4.0
            ));
        }
        if self.closest_rods_m < radius {
            return Err(format!(
                "the structure collapses when settled: two rods pass through each other \
                 (closer than a rod's radius, {radius} m) ({figures})"
            ));
        }
        if self.extent_m > length {
            return Err(format!(
                "the structure flies apart when settled: a node farther from the CoM than a \
                 rod's length ({length} m) ({figures})"
            ));
        }
        // Finite and in shape, yet the simulator saw a node too fast or a cable overstretched.
        if let Some(why) = self.invalid {
            return Err(format!(
                "the structure blew up when settled ({why:?}) ({figures})"
            ));
        }
        if self.slack_cables == CABLES {
            return Err(format!("no cable holds tension when settled ({figures})"));
        }
        Ok(())
    }
}

/// The shortest distance (m) between the segments ab and cd (Ericson, "Real-Time Collision
/// Detection", §5.1.9).
fn segment_distance(a: [f64; 3], b: [f64; 3], c: [f64; 3], d: [f64; 3]) -> f64 {
    use geometry::{dot, norm, sub};
    let (d1, d2, r) = (sub(b, a), sub(d, c), sub(a, c));
    let (aa, ee, f) = (dot(d1, d1), dot(d2, d2), dot(d2, r));
    let (c1, b1) = (dot(d1, r), dot(d1, d2));
    let denom = aa * ee - b1 * b1;
    let mut s = if denom > 1e-12 {
        ((b1 * f - c1 * ee) / denom).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut t = (b1 * s + f) / ee;
    if t < 0.0 {
        t = 0.0;
        s = (-c1 / aa).clamp(0.0, 1.0);
    } else if t > 1.0 {
        t = 1.0;
        s = ((b1 - c1) / aa).clamp(0.0, 1.0);
    }
    let p = [0, 1, 2].map(|k| a[k] + s * d1[k]);
    let q = [0, 1, 2].map(|k| c[k] + t * d2[k]);
    norm(sub(p, q))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_closest_points() {
        let o = [0.0, 0.0, 0.0];
        // Crossing at right angles 0.5 apart.
        let d = segment_distance(o, [1.0, 0.0, 0.0], [0.5, -1.0, 0.5], [0.5, 1.0, 0.5]);
        assert!((d - 0.5).abs() < 1e-12, "{d}");
        // Parallel, end to end.
        let d = segment_distance(o, [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]);
        assert!((d - 1.0).abs() < 1e-12, "{d}");
    }

    #[test]
    fn the_tt4_stands_and_cables_too_weak_to_hold_it_collapse() {
        let config = SimConfig::default();
        let tt4 = Statics::settled_on(&config, 0).unwrap();
        tt4.stands(&config).unwrap();
        assert!(tt4.slack_cables == 0 && tt4.closest_rods_m > 0.2, "{tt4:?}");
        let mut weak = config.clone();
        weak.robot.cable_stiffness_n_per_m = 5.0;
        weak.robot.pretension_n = 0.05;
        let e = Statics::settled_on(&weak, 0)
            .unwrap()
            .stands(&weak)
            .unwrap_err();
        assert!(e.contains("collapses") && e.contains("tensions"), "{e}");
        // Cables far too stiff for a 5-ms step: it flies apart, and the simulator says why.
        let mut stiff = config.clone();
        stiff.robot.cable_stiffness_n_per_m = 1e5;
        stiff.sim.dt_s = 0.005;
        let s = Statics::settled_on(&stiff, 0).unwrap();
        let e = s.stands(&stiff).unwrap_err();
        assert!(s.invalid.is_some(), "{s:?}");
        assert!(
            e.contains("flies apart") && e.contains("the simulator"),
            "{e}"
        );
    }
}
