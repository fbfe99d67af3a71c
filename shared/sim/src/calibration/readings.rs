//! What the robot read at rest ([`StaticReadings`]: each closed face's averaged IMU readings
//! and how much its frames spread), and how far a fit of them is to be trusted ([`FitCheck`]).

use super::HOLD_STEPS;
use crate::geometry::CLOSED_FACES;
use crate::state::RODS;
use serde::{Deserialize, Serialize};

/// The robot at rest on each closed face, every motor held at `command_m`: the face it settled
/// on and its averaged `acc6` reading (m/s²).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StaticReadings {
    pub command_m: f64,
    /// (face it was put on, face it rests on, reading), one per closed face.
    pub faces: Vec<(usize, usize, [f64; RODS])>,
    /// (face it was put on, standard deviation of each IMU over the frames averaged into that
    /// face's reading, m/s²): what the readings' noise is. Readings files written before it
    /// have none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub frame_std_m_per_s2: Vec<(usize, [f64; RODS])>,
}

impl StaticReadings {
    /// No face read yet.
    pub fn new(command_m: f64) -> Self {
        Self {
            command_m,
            faces: Vec::new(),
            frame_std_m_per_s2: Vec::new(),
        }
    }

    /// Records `average` as the reading of `face`, where the robot rests on `rests`,
    /// replacing an earlier reading of the face; faces kept in [`CLOSED_FACES`] order.
    pub fn put(&mut self, face: usize, rests: usize, average: &FrameAverage) {
        self.faces.retain(|f| f.0 != face);
        self.faces.push((face, rests, average.mean));
        self.frame_std_m_per_s2.retain(|f| f.0 != face);
        self.frame_std_m_per_s2.push((face, average.std));
        let order = |f: usize| CLOSED_FACES.iter().position(|&c| c == f);
        self.faces.sort_by_key(|f| order(f.0));
        self.frame_std_m_per_s2.sort_by_key(|f| order(f.0));
    }

    /// The faces read without their frames' spread (by a gateway from before it was recorded).
    pub fn faces_without_spread(&self) -> Vec<usize> {
        self.faces
            .iter()
            .map(|f| f.0)
            .filter(|&face| !self.frame_std_m_per_s2.iter().any(|s| s.0 == face))
            .collect()
    }

    /// The noise of the averaged readings (m/s² RMS over the faces and IMUs: each frame spread
    /// over √[`HOLD_STEPS`]); None unless every face read has its spread.
    pub fn reading_noise_m_per_s2(&self) -> Option<f64> {
        let spread: Vec<&[f64; RODS]> = self
            .faces
            .iter()
            .map(|f| {
                let s = self.frame_std_m_per_s2.iter().find(|s| s.0 == f.0)?;
                Some(&s.1)
            })
            .collect::<Option<_>>()?;
        if spread.is_empty() {
            return None;
        }
        let variance: f64 = spread.iter().flat_map(|s| s.iter()).map(|s| s * s).sum();
        Some((variance / (spread.len() * RODS * HOLD_STEPS) as f64).sqrt())
    }
}

/// Each IMU's mean and standard deviation over the frames of one face (m/s²).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameAverage {
    pub mean: [f64; RODS],
    pub std: [f64; RODS],
}

impl FrameAverage {
    /// Of `frames` (one `acc6` reading per control step). The mean is summed in frame order,
    /// then divided, as the simulated readings of every recorded calibration were (the
    /// gateway's summed each frame over n until 2026-12-17: the last bit may differ).
    pub fn of(frames: &[[f64; RODS]]) -> Self {
        let n = frames.len().max(1) as f64;
        let mut sum = [0.0; RODS];
        for f in frames {
            for (s, v) in sum.iter_mut().zip(f) {
                *s += v;
            }
        }
        let mean = sum.map(|s| s / n);
        let mut std = [0.0; RODS];
        for (k, s) in std.iter_mut().enumerate() {
            let ss: f64 = frames.iter().map(|f| (f[k] - mean[k]).powi(2)).sum();
            *s = (ss / n).sqrt();
        }
        Self { mean, std }
    }
}

/// A fit that leaves more than this beyond three times the readings' noise is suspect (m/s²
/// RMS). The model itself leaves 0.005–0.02 m/s² on robots that are it (offsets up to 5 %, IMU
/// biases up to ±0.3 m/s², readings noise-free or with 0.05 m/s² per step), and at most
/// 0.04 m/s² where it is not in ways the calibration does not model (rod masses ±20 %, cable
/// stiffness ±40 %, friction 0.5), its offsets still within 2.3 mm; measured 2026-12-16.
const SUSPECT_M_PER_S2: f64 = 0.1;
/// Beyond this (m/s² RMS, again beyond three times the noise) the fit explains nothing: two
/// faces' readings swapped, or an IMU read with its sign reversed, left 5–11 m/s² and offsets
/// of metres (measured 2026-12-16).
const UNEXPLAINED_M_PER_S2: f64 = 1.0;

/// How well a calibration explains the readings it was fitted to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FitCheck {
    /// About the readings' noise: the robot is the model with these offsets.
    Explained,
    /// Well above the noise: the robot differs from the model in more than its offsets (and IMU
    /// biases), and the offsets may carry some of that difference.
    Suspect,
    /// The fit explains nothing: a face misread, an IMU wired or mounted otherwise.
    Unexplained,
}

impl FitCheck {
    /// The check of a fit's residual (m/s² RMS, [`super::Calibrator::residual_rms`]) against
    /// the readings' noise (m/s², [`StaticReadings::reading_noise_m_per_s2`]; 0 when unknown).
    pub fn of(residual_m_per_s2: f64, noise_m_per_s2: f64) -> Self {
        let beyond_noise = residual_m_per_s2 - 3.0 * noise_m_per_s2;
        if beyond_noise.is_nan() || beyond_noise > UNEXPLAINED_M_PER_S2 {
            Self::Unexplained
        } else if beyond_noise > SUSPECT_M_PER_S2 {
            Self::Suspect
        } else {
            Self::Explained
        }
    }
}
