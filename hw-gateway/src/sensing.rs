//! What the six 1-D rod accelerometers say about the robot: the ground face and whether it is at
//! rest.
//!
//! At rest every IMU reads the rod-axis component of the specific force f = −g, i.e. g times the
//! cosine between its rod axis and "up". The rods come in three parallel pairs along the body
//! axes, so the six readings carry the three body-frame components of up (each twice): the
//! orientation up to yaw, which is exactly what decides the ground face. Each of the 20 faces has
//! a gravity signature (the six readings when standing on it, computed from the Jessen geometry);
//! the ground face is the signature with the largest cosine similarity to the readings.

use tt4_shared::geometry::{self, FACES, RODS_NODES};
use tt4_shared::params::SimConfig;
use tt4_shared::state::RODS;

/// The gravity signatures of the 20 faces.
#[derive(Clone, Debug)]
pub struct FaceSignatures {
    /// Unit-norm signature of each face (the readings divided by their norm).
    unit: [[f64; RODS]; FACES],
    /// Norm of the at-rest readings, g·√2 for three orthogonal rod pairs (m/s²).
    rest_norm: f64,
}

/// The face the readings match best.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaceEstimate {
    pub face: usize,
    /// Cosine similarity between the readings and the face's signature (1 = exact).
    pub cosine: f64,
    /// Norm of the readings over the at-rest norm (1 at rest, whatever the orientation).
    pub norm_ratio: f64,
}

impl FaceSignatures {
    pub fn new(config: &SimConfig) -> Self {
        let nodes = geometry::jessen_nodes(config.robot.rod_length_m);
        let axes: [[f64; 3]; RODS] = std::array::from_fn(|r| {
            let (a, b) = RODS_NODES[r];
            unit3(sub3(nodes[a], nodes[b]))
        });
        let mut unit = [[0.0; RODS]; FACES];
        let mut norm_sum = 0.0;
        for (f, sig) in unit.iter_mut().enumerate() {
            let up = geometry::face_normal(&nodes, f).map(|v| -v);
            for (s, axis) in sig.iter_mut().zip(&axes) {
                *s = dot3(*axis, up);
            }
            let n = norm(sig);
            norm_sum += n;
            sig.iter_mut().for_each(|s| *s /= n);
        }
        Self {
            unit,
            rest_norm: config.sim.gravity_m_per_s2 * norm_sum / FACES as f64,
        }
    }

    /// The readings (m/s²) expected at rest on `face`.
    pub fn at_rest(&self, face: usize) -> [f64; RODS] {
        self.unit[face].map(|s| s * self.rest_norm)
    }

    /// The best-matching face of six rod-axis readings (m/s²).
    pub fn classify(&self, acc: &[f64; RODS]) -> FaceEstimate {
        let n = norm(acc);
        let mut best = FaceEstimate {
            face: 0,
            cosine: f64::NEG_INFINITY,
            norm_ratio: n / self.rest_norm,
        };
        if !(n > 0.0 && n.is_finite()) {
            return best;
        }
        for (f, sig) in self.unit.iter().enumerate() {
            let c = sig.iter().zip(acc).map(|(s, a)| s * a).sum::<f64>() / n;
            if c > best.cosine {
                best.face = f;
                best.cosine = c;
            }
        }
        best
    }
}

fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn unit3(a: [f64; 3]) -> [f64; 3] {
    let n = dot3(a, a).sqrt();
    a.map(|v| v / n)
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tt4_shared::geometry::CLOSED_FACES;
    use tt4_shared::obs::{ObservationSpace, Observe};
    use tt4_shared::sim::Simulator;

    #[test]
    fn every_face_has_its_own_signature() {
        let s = FaceSignatures::new(&SimConfig::default());
        for f in 0..FACES {
            let e = s.classify(&s.at_rest(f));
            assert_eq!(e.face, f);
            assert!((e.cosine - 1.0).abs() < 1e-12 && (e.norm_ratio - 1.0).abs() < 1e-12);
            for g in 0..FACES {
                let c: f64 = s.unit[f].iter().zip(&s.unit[g]).map(|(a, b)| a * b).sum();
                assert!(g == f || c < 0.9, "faces {f} and {g}: cosine {c}");
            }
        }
    }

    #[test]
    fn the_settled_robot_is_classified_on_its_base_face_at_rest() {
        let config = SimConfig::default();
        let s = FaceSignatures::new(&config);
        let acc6 = ObservationSpace::acc6();
        for &base in &CLOSED_FACES {
            let mut sim = Simulator::settled_on(&config, base).unwrap();
            // One control step at nominal gives the accelerometers a full averaging window.
            let nominal = [config.robot.nominal_rest_length_m(); 24];
            sim.step_control(&nominal);
            let mut o = [0.0; RODS];
            acc6.observe(&sim, &mut o);
            let e = s.classify(&o);
            assert_eq!(e.face, base, "{e:?}");
            // The hand gait's "at rest" thresholds.
            assert!(
                e.cosine > 0.995 && (e.norm_ratio - 1.0).abs() < 0.05,
                "{e:?}"
            );
        }
    }
}
