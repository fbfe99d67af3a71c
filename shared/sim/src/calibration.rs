//! Cable-offset calibration: the 24 differences between each cable's physical rest length and its
//! encoder reading (the asymmetry of [`crate::randomization`]), identified from the robot at rest
//! on each of the eight closed faces with every motor held at one command, as its six rod-axis
//! accelerometers read it (`acc6`), and the correction a controller's commands then go through.
//!
//! Identification. Stack the 8 × 6 static readings into y = h(a) + noise, with a the offsets as
//! fractions of the nominal rest length and h the simulator's statics (the robot the
//! randomization and the emulator build, so the model inverted here is the one they apply). The
//! 48 × 24 Jacobian J of h at a = 0 has full rank. In the TT-4 hardware window its singular
//! values are 8–26 m/s² per unit fraction (0.08 m/s² or more per 1 % of offset, against an
//! accelerometer noise of about 0.05 m/s²) except one, about 1 m/s²: every cable longer by the
//! same fraction scales the robot and hardly tilts a rod. That direction is the one estimated
//! least well, and the one that matters least: it keeps the robot symmetric. [`Calibrator`] computes J once and runs chord
//! iterations a ← a + (JᵀJ + λI)⁻¹ Jᵀ (y − h(a)), each one re-simulating h(a) on the eight faces;
//! a step that more than doubles the residual is halved (J at zero can be far from J at a).
//!
//! IMU biases. [`Calibrator::estimate_with_imu_bias`] fits the six accelerometers' additive
//! biases b with the offsets: y = h(a) + E b + noise, E selecting each reading's IMU. A bias is
//! the same on every face while an offset's tilt is not, so the 30 unknowns are identified; fitted
//! alone, the offsets would explain the biases as tilt.
//!
//! Correction. The physical rest length is the encoder reading plus the offset, so a controller
//! that wants rest length u commands u − offset ([`Calibrated`]); the rollout's window clamp
//! comes after, so an offset beyond the window's edge is corrected only up to it. A controller's
//! IMU readings lose the estimated biases before it reads them.

use crate::controller::Controller;
use crate::geometry::CLOSED_FACES;
use crate::obs::{ObservationSpace, Observe};
use crate::params::{ParamError, SimConfig};
use crate::randomization::Perturbation;
use crate::sim::Simulator;
use crate::state::{CABLES, RODS};
use faer::Mat;
use faer::linalg::solvers::Solve;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

mod readings;
pub use readings::{FitCheck, FrameAverage, StaticReadings};

/// Time the robot settles on a face with its motors held before it is read (s).
pub const SETTLE_S: f64 = 2.0;
/// Control steps of the held command over which the readings are averaged.
pub const HOLD_STEPS: usize = 10;
/// Chord iterations of [`Calibrator::estimate`].
pub const ITERATIONS: usize = 8;
/// Tikhonov damping λ of the normal equations ((m/s²)², per unit fraction²).
const DAMPING: f64 = 1e-3;
/// Weight of the prior that the offsets average to zero ((m/s²)² per unit fraction²).
const COMMON_PENALTY: f64 = 1e3;
/// Finite-difference step of the Jacobian (fraction of the nominal rest length).
const STEP: f64 = 0.005;
/// A chord step is accepted unless it multiplies the residual by more than this.
const GROWTH_LIMIT: f64 = 2.0;
/// Halvings of a rejected chord step before the iteration stops where it is.
const HALVINGS: usize = 6;

/// Estimated physical − encoder rest length of each cable (m), and the additive bias of each
/// rod-axis IMU (m/s², rod order; zero when only the offsets were fitted).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub rest_offset_m: [f64; CABLES],
    #[serde(default)]
    pub imu_bias_m_per_s2: [f64; RODS],
}

impl Calibration {
    /// RMS over the cables (m) of this estimate's error on the offsets `truth_m`, each side taken
    /// about its mean: the error in the part of the offsets that makes the robot asymmetric.
    pub fn asymmetry_error_m(&self, truth_m: &[f64; CABLES]) -> f64 {
        let about_mean = |v: &[f64; CABLES]| {
            let mean = v.iter().sum::<f64>() / CABLES as f64;
            v.map(|x| x - mean)
        };
        let (t, e) = (about_mean(truth_m), about_mean(&self.rest_offset_m));
        let sum: f64 = t.iter().zip(&e).map(|(t, e)| (t - e) * (t - e)).sum();
        (sum / CABLES as f64).sqrt()
    }

    /// No correction: what a robot that is its model needs.
    pub fn none() -> Self {
        Self {
            rest_offset_m: [0.0; CABLES],
            imu_bias_m_per_s2: [0.0; RODS],
        }
    }

    /// RMS over the six IMUs (m/s²) of this estimate's error on the biases `truth_m_per_s2`.
    pub fn imu_bias_error_m_per_s2(&self, truth_m_per_s2: &[f64]) -> f64 {
        let sum: f64 = self
            .imu_bias_m_per_s2
            .iter()
            .zip(truth_m_per_s2)
            .map(|(e, t)| (e - t) * (e - t))
            .sum();
        (sum / RODS as f64).sqrt()
    }

    /// The commands that give the physical rest lengths `u` (m), in place.
    pub fn correct(&self, u: &mut [f64]) {
        for (v, o) in u.iter_mut().zip(&self.rest_offset_m) {
            *v -= o;
        }
    }

    /// True when the IMU biases are to be subtracted from the readings.
    pub fn has_imu_bias(&self) -> bool {
        self.imu_bias_m_per_s2.iter().any(|&b| b != 0.0)
    }

    /// The readings of `space` in `o` without the IMU biases, in place.
    pub fn correct_readings(&self, space: &ObservationSpace, o: &mut [f64]) {
        if self.has_imu_bias() {
            space.subtract_imu_bias(&self.imu_bias_m_per_s2, o);
        }
    }
}

/// A controller whose readings (of `space`) and commands go through a [`Calibration`].
pub struct Calibrated<C> {
    pub inner: C,
    pub calibration: Calibration,
    pub space: ObservationSpace,
    /// The corrected readings (reused across steps).
    corrected: Vec<f64>,
}

impl<C> Calibrated<C> {
    pub fn new(inner: C, calibration: Calibration, space: ObservationSpace) -> Self {
        Self {
            corrected: Vec::with_capacity(space.dim()),
            inner,
            calibration,
            space,
        }
    }
}

impl<C: Controller> Controller for Calibrated<C> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn reset(&mut self) {
        self.inner.reset();
    }
    fn act(&mut self, t: usize, x: &[f64], o: &[f64], noise: &[f64], u: &mut [f64]) {
        if self.calibration.has_imu_bias() {
            self.corrected.clear();
            self.corrected.extend_from_slice(o);
            self.calibration
                .correct_readings(&self.space, &mut self.corrected);
            self.inner.act(t, x, &self.corrected, noise, u);
        } else {
            self.inner.act(t, x, o, noise, u);
        }
        self.calibration.correct(u);
    }
}

/// `robot` made from the settled nominal robot `start`, settled with every motor at
/// `command_m`, then read for [`HOLD_STEPS`] control steps (with its IMU biases and `noise_std`
/// white noise per step, from `rng`).
fn read_at_rest(
    start: &Simulator,
    robot: &Perturbation,
    command_m: f64,
    noise_std: f64,
    rng: &mut ChaCha8Rng,
) -> Result<(usize, Vec<[f64; RODS]>), ParamError> {
    let acc6 = ObservationSpace::acc6();
    let mut sim = start.clone();
    robot.apply(&mut sim);
    // Always settled, unlike `Perturbation::build`: the nominal robot's reading and a perturbed
    // one must share one schedule, or the Jacobian measures the settling instead of the offsets.
    sim.settle(SETTLE_S);
    let u = [command_m; CABLES];
    let bias = robot.sensor_bias(RODS);
    let mut frames = vec![[0.0; RODS]; HOLD_STEPS];
    let mut o = [0.0; RODS];
    for frame in &mut frames {
        sim.step_control(&u);
        acc6.observe(&sim, &mut o);
        for ((r, v), b) in frame.iter_mut().zip(&o).zip(&bias) {
            *r = v + b + noise_std * rng.sample::<f64, _>(StandardNormal);
        }
    }
    Ok((sim.ground_face(), frames))
}

/// The nominal robot settled on each closed face: where every reading starts.
fn closed_face_starts(config: &SimConfig) -> Result<Vec<Simulator>, ParamError> {
    CLOSED_FACES
        .par_iter()
        .map(|&face| Simulator::settled_on(config, face))
        .collect()
}

/// What `robot` reads at rest on the eight closed faces, each reading with white noise of
/// `noise_std` (m/s²) per control step drawn from `seed`.
pub fn measure(
    config: &SimConfig,
    robot: &Perturbation,
    command_m: f64,
    noise_std: f64,
    seed: u64,
) -> Result<StaticReadings, ParamError> {
    measure_from(
        &closed_face_starts(config)?,
        robot,
        command_m,
        noise_std,
        seed,
    )
}

fn measure_from(
    starts: &[Simulator],
    robot: &Perturbation,
    command_m: f64,
    noise_std: f64,
    seed: u64,
) -> Result<StaticReadings, ParamError> {
    let faces = CLOSED_FACES
        .par_iter()
        .zip(starts)
        .enumerate()
        .map(|(k, (&face, start))| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (k as u64).wrapping_mul(0x9E37_79B9));
            let (rests, frames) = read_at_rest(start, robot, command_m, noise_std, &mut rng)?;
            Ok((face, rests, frames))
        })
        .collect::<Result<Vec<_>, ParamError>>()?;
    let mut readings = StaticReadings::new(command_m);
    for (face, rests, frames) in faces {
        readings.put(face, rests, &FrameAverage::of(&frames));
    }
    Ok(readings)
}

/// The model's noise-free readings for offsets `a` (fractions), stacked face by face.
fn model(starts: &[Simulator], a: &[f64; CABLES], command_m: f64) -> Result<Vec<f64>, ParamError> {
    let mut robot = Perturbation::none();
    robot.rest_offset_fraction = *a;
    Ok(measure_from(starts, &robot, command_m, 0.0, 0)?
        .faces
        .iter()
        .flat_map(|f| f.2)
        .collect())
}

/// The statics' Jacobian at a = 0 for one command, ready to estimate any robot's offsets.
pub struct Calibrator {
    /// The robot's nominal rest length l0 (m): offsets are fitted as fractions of it.
    nominal_rest_m: f64,
    starts: Vec<Simulator>,
    command_m: f64,
    jacobian: Mat<f64>,
    /// The faces the nominal robot rests on when put on each closed face.
    nominal_faces: Vec<usize>,
}

impl Calibrator {
    /// Computes J by forward differences (25 × 8 settled robots, in parallel).
    pub fn new(config: &SimConfig, command_m: f64) -> Result<Self, ParamError> {
        let zero = [0.0; CABLES];
        let starts = closed_face_starts(config)?;
        let nominal = measure_from(&starts, &Perturbation::none(), command_m, 0.0, 0)?;
        let y0: Vec<f64> = nominal.faces.iter().flat_map(|f| f.2).collect();
        let columns = (0..CABLES)
            .into_par_iter()
            .map(|i| {
                let mut a = zero;
                a[i] = STEP;
                let y = model(&starts, &a, command_m)?;
                Ok(y.iter().zip(&y0).map(|(p, q)| (p - q) / STEP).collect())
            })
            .collect::<Result<Vec<Vec<f64>>, ParamError>>()?;
        Ok(Self {
            nominal_rest_m: config.robot.nominal_rest_length_m(),
            starts,
            command_m,
            jacobian: Mat::from_fn(y0.len(), CABLES, |r, c| columns[c][r]),
            nominal_faces: nominal.faces.iter().map(|f| f.1).collect(),
        })
    }

    /// [`measure`] at this calibrator's command, from its settled starts.
    pub fn measure(
        &self,
        robot: &Perturbation,
        noise_std: f64,
        seed: u64,
    ) -> Result<StaticReadings, ParamError> {
        measure_from(&self.starts, robot, self.command_m, noise_std, seed)
    }

    /// Singular values of J, largest first (m/s² per unit fraction).
    pub fn singular_values(&self) -> Vec<f64> {
        self.jacobian
            .singular_values()
            .map(|s| s.to_vec())
            .unwrap_or_default()
    }

    /// The readings the fit uses: those of the faces the robot rested on where the nominal robot
    /// does.
    fn fitted_rows(&self, readings: &StaticReadings) -> Vec<usize> {
        let used: Vec<bool> = readings
            .faces
            .iter()
            .zip(&self.nominal_faces)
            .map(|(f, &nominal)| f.1 == nominal)
            .collect();
        (0..readings.faces.len() * RODS)
            .filter(|r| used[r / RODS])
            .collect()
    }

    /// How well `calibration` explains `readings`: the RMS over the fitted readings of reading
    /// minus model (m/s²), and their count. About the readings' own noise when the robot is the
    /// model with those offsets; well above it, the robot is not, or a face was misread.
    pub fn residual_rms(
        &self,
        readings: &StaticReadings,
        calibration: &Calibration,
    ) -> Result<(f64, usize), ParamError> {
        let rows = self.fitted_rows(readings);
        let a = calibration.rest_offset_m.map(|o| o / self.nominal_rest_m);
        let h = model(&self.starts, &a, self.command_m)?;
        let y: Vec<f64> = readings.faces.iter().flat_map(|f| f.2).collect();
        let bias = &calibration.imu_bias_m_per_s2;
        let sum: f64 = rows
            .iter()
            .map(|&r| (y[r] - h[r] - bias[r % RODS]).powi(2))
            .sum();
        Ok(((sum / rows.len().max(1) as f64).sqrt(), rows.len()))
    }

    /// The offsets that explain `readings` (the IMUs taken as unbiased). Faces on which the robot
    /// did not rest where the nominal robot does (it tipped while settling) are left out of the
    /// fit.
    pub fn estimate(&self, readings: &StaticReadings) -> Result<Calibration, ParamError> {
        self.fit(readings, false)
    }

    /// The offsets and the six IMU biases that explain `readings` together. A bias is the same
    /// on every face while an offset's tilt is not, so 30 unknowns from 48 readings are
    /// identified; with the offsets alone, an IMU bias of 0.1 m/s² is read as offsets about as
    /// large as a 5 % robot's (docs/model.md).
    pub fn estimate_with_imu_bias(
        &self,
        readings: &StaticReadings,
    ) -> Result<Calibration, ParamError> {
        self.fit(readings, true)
    }

    fn fit(&self, readings: &StaticReadings, imu_bias: bool) -> Result<Calibration, ParamError> {
        if readings.command_m != self.command_m || readings.faces.len() != CLOSED_FACES.len() {
            return Err(ParamError::new(
                "calibration readings",
                format!("{} faces at {} m", readings.faces.len(), readings.command_m),
                &format!(
                    "need the {} closed faces at the calibrator's command {} m",
                    CLOSED_FACES.len(),
                    self.command_m
                ),
            ));
        }
        let rows = self.fitted_rows(readings);
        let y: Vec<f64> = readings.faces.iter().flat_map(|f| f.2).collect();
        // Unknowns: the 24 offsets (unit fractions), then with `imu_bias` the six biases (m/s²),
        // whose columns select their IMU's reading on every face.
        let unknowns = CABLES + if imu_bias { RODS } else { 0 };
        let j = Mat::from_fn(rows.len(), unknowns, |r, c| {
            if c < CABLES {
                self.jacobian[(rows[r], c)]
            } else {
                (rows[r] % RODS == c - CABLES) as u8 as f64
            }
        });
        let mut normal = j.transpose() * &j;
        // The common offset is pinned at zero: ≈ 1 m/s² per unit fraction, it would drift with
        // every chord step, and as a symmetric change it does not turn the robot.
        for k in 0..unknowns {
            normal[(k, k)] += DAMPING;
        }
        for k in 0..CABLES {
            for l in 0..CABLES {
                normal[(k, l)] += COMMON_PENALTY / CABLES as f64;
            }
        }
        let lu = normal.partial_piv_lu();
        let residual_at = |x: &[f64]| -> Result<(Mat<f64>, f64), ParamError> {
            let a: [f64; CABLES] = std::array::from_fn(|k| x[k]);
            let h = model(&self.starts, &a, self.command_m)?;
            let bias = |row: usize| x.get(CABLES + row % RODS).copied().unwrap_or(0.0);
            let r = Mat::from_fn(rows.len(), 1, |r, _| {
                y[rows[r]] - h[rows[r]] - bias(rows[r])
            });
            let norm = r.norm_l2();
            Ok((r, norm))
        };
        let mut x = vec![0.0; unknowns];
        let (mut residual, mut norm) = residual_at(&x)?;
        'chord: for _ in 0..ITERATIONS {
            let step = lu.solve(j.transpose() * &residual);
            // J is taken at a = 0: far from it (offsets of several per cent on cables the
            // statics are most sensitive to) a full chord step can overshoot and the iteration
            // diverge. A step that more than doubles the residual is halved until it does not.
            let mut scale = 1.0;
            for _ in 0..=HALVINGS {
                let trial: Vec<f64> = (0..unknowns).map(|k| x[k] + scale * step[(k, 0)]).collect();
                let (r, n) = residual_at(&trial)?;
                if n <= GROWTH_LIMIT * norm {
                    (x, residual, norm) = (trial, r, n);
                    continue 'chord;
                }
                scale *= 0.5;
            }
            break;
        }
        Ok(Calibration {
            rest_offset_m: std::array::from_fn(|k| x[k] * self.nominal_rest_m),
            imu_bias_m_per_s2: std::array::from_fn(|r| x.get(CABLES + r).copied().unwrap_or(0.0)),
        })
    }
}

#[cfg(test)]
mod tests;
