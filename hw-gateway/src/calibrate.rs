//! The cable-offset calibration on the robot (`tt4_shared::calibration` is the estimate): a
//! pilot that holds every motor at the nominal rest length and records the six rod IMUs, the
//! reading of one closed face it makes, and a pilot wrapper that corrects every command by a
//! calibration.
//!
//! The procedure: put the robot on a closed face, run `gateway --controller rest --face F
//! --readings FILE` for [`REST_CYCLES`] cycles (2 s settling, then the last
//! [`calibration::HOLD_STEPS`] frames averaged, as the estimate's model reads it), repeat for the
//! eight closed faces, then `tt4-cluster calibrate --readings FILE --out calibration.json`, and
//! `gateway --policy P --calibration calibration.json`.

use crate::pilot::{Decision, Pilot};
use crate::protocol::SensorFrame;
use crate::sensing::FaceSignatures;
use anyhow::{Result, bail};
use std::sync::{Arc, Mutex};
use tt4_shared::calibration::{self, Calibration, FrameAverage, StaticReadings};
use tt4_shared::geometry::CLOSED_FACES;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::state::{ACTION_DIM, RODS};

/// Cycles of one face's reading: the settling time, then the averaged frames.
pub const REST_CYCLES: u64 = 20 + calibration::HOLD_STEPS as u64;

/// The IMU readings of every frame a [`RestPilot`] saw, shared with whoever runs it.
pub type RestFrames = Arc<Mutex<Vec<[f64; RODS]>>>;

/// Holds every motor at `command_m` and keeps the IMU readings of every frame.
pub struct RestPilot {
    space: ObservationSpace,
    command_m: f64,
    frames: RestFrames,
}

impl RestPilot {
    /// The pilot, and the readings it will have recorded.
    pub fn new(command_m: f64) -> Result<(Self, RestFrames)> {
        let frames = Arc::new(Mutex::new(Vec::new()));
        let pilot = Self {
            space: ObservationSpace::acc6(),
            command_m,
            frames: frames.clone(),
        };
        Ok((pilot, frames))
    }
}

impl Pilot for RestPilot {
    fn name(&self) -> &str {
        "rest"
    }
    fn obs_space(&self) -> &ObservationSpace {
        &self.space
    }
    fn act(
        &mut self,
        _t: u64,
        frame: &SensorFrame,
        _obs: &[f64],
        u: &mut [f64; ACTION_DIM],
    ) -> Decision {
        self.frames
            .lock()
            .expect("rest frames")
            .push(frame.acc.map(f64::from));
        u.fill(self.command_m);
        Decision::Command
    }
}

/// `readings` with the face `face` read from `frames` (their last [`calibration::HOLD_STEPS`]
/// averaged, their spread kept as the readings' noise), replacing an earlier reading of that
/// face; the face the robot rests on, by its gravity signature.
pub fn add_face(
    readings: &mut StaticReadings,
    sim: &SimConfig,
    face: usize,
    frames: &[[f64; RODS]],
) -> Result<usize> {
    if !CLOSED_FACES.contains(&face) {
        bail!("--face {face}: not a closed face (closed: {CLOSED_FACES:?})");
    }
    let n = calibration::HOLD_STEPS;
    if frames.len() < n {
        bail!(
            "{} sensor frames: need at least {n} to average",
            frames.len()
        );
    }
    let average = FrameAverage::of(&frames[frames.len() - n..]);
    let rests = FaceSignatures::new(sim).classify(&average.mean).face;
    readings.put(face, rests, &average);
    Ok(rests)
}

/// Any pilot whose sensor frames lose the calibration's IMU biases before it reads them, and
/// whose commands go through the calibration's offsets before the safety clamp.
pub struct CalibratedPilot {
    /// The inner pilot's name, `, calibrated`.
    name: String,
    inner: Box<dyn Pilot>,
    calibration: Calibration,
    /// The corrected observation (reused across cycles).
    obs: Vec<f64>,
}

impl CalibratedPilot {
    pub fn new(inner: Box<dyn Pilot>, calibration: Calibration) -> Self {
        Self {
            name: format!("{}, calibrated", inner.name()),
            obs: Vec::with_capacity(inner.obs_space().dim()),
            inner,
            calibration,
        }
    }

    /// `pilot` corrected by `calibration`, or `pilot` itself without one.
    pub fn wrap(pilot: Box<dyn Pilot>, calibration: Option<Calibration>) -> Box<dyn Pilot> {
        match calibration {
            Some(calibration) => Box::new(Self::new(pilot, calibration)),
            None => pilot,
        }
    }
}

impl Pilot for CalibratedPilot {
    fn name(&self) -> &str {
        &self.name
    }
    fn obs_space(&self) -> &ObservationSpace {
        self.inner.obs_space()
    }
    fn reset(&mut self) {
        self.inner.reset();
    }
    fn act(
        &mut self,
        t: u64,
        frame: &SensorFrame,
        obs: &[f64],
        u: &mut [f64; ACTION_DIM],
    ) -> Decision {
        let decision = if self.calibration.has_imu_bias() {
            let mut corrected = *frame;
            for (a, b) in corrected
                .acc
                .iter_mut()
                .zip(&self.calibration.imu_bias_m_per_s2)
            {
                *a = (*a as f64 - b) as f32;
            }
            self.obs.clear();
            self.obs.extend_from_slice(obs);
            let space = self.inner.obs_space();
            self.calibration.correct_readings(space, &mut self.obs);
            self.inner.act(t, &corrected, &self.obs, u)
        } else {
            self.inner.act(t, frame, obs, u)
        };
        self.calibration.correct(u);
        decision
    }
    fn policy_version(&self) -> Option<u64> {
        self.inner.policy_version()
    }
    fn update_policy(&mut self, version: u64, params: &[f32]) -> Result<()> {
        self.inner.update_policy(version, params)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::Header;

    fn frame() -> SensorFrame {
        SensorFrame {
            header: Header::default(),
            acc: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            encoders: [0.6; ACTION_DIM],
            status: 0,
            battery_v: 12.0,
        }
    }

    #[test]
    fn a_face_reading_averages_the_last_frames_and_replaces_an_earlier_one() {
        let sim = SimConfig::default();
        let at_rest = FaceSignatures::new(&sim).at_rest(5);
        let mut frames = vec![[0.0; RODS]; 5];
        frames.extend(std::iter::repeat_n(at_rest, calibration::HOLD_STEPS));
        let mut readings = StaticReadings::new(0.58);
        assert_eq!(add_face(&mut readings, &sim, 5, &frames).unwrap(), 5);
        assert_eq!(add_face(&mut readings, &sim, 0, &frames).unwrap(), 5);
        assert_eq!(add_face(&mut readings, &sim, 5, &frames).unwrap(), 5);
        let faces: Vec<usize> = readings.faces.iter().map(|f| f.0).collect();
        assert_eq!(faces, [0, 5]);
        for (r, w) in readings.faces[1].2.iter().zip(&at_rest) {
            assert!((r - w).abs() < 1e-12);
        }
        // Still frames: no spread. A face read with ±0.1 m/s² about its mean has 0.1 of it,
        // and the readings' noise is that over √HOLD_STEPS, RMS over the faces' IMUs.
        let faces: Vec<usize> = readings.frame_std_m_per_s2.iter().map(|f| f.0).collect();
        assert_eq!(faces, [0, 5]);
        assert!(readings.reading_noise_m_per_s2().unwrap() < 1e-12);
        let shaken: Vec<[f64; RODS]> = (0..calibration::HOLD_STEPS)
            .map(|k| at_rest.map(|a| a + if k % 2 == 0 { 0.1 } else { -0.1 }))
            .collect();
        add_face(&mut readings, &sim, 5, &shaken).unwrap();
        for s in readings.frame_std_m_per_s2[1].1 {
            assert!((s - 0.1).abs() < 1e-9, "{s}");
        }
        let noise = readings.reading_noise_m_per_s2().unwrap();
        let expected = (0.01 / 2.0 / calibration::HOLD_STEPS as f64).sqrt();
        assert!((noise - expected).abs() < 1e-9, "{noise} vs {expected}");
        assert!(add_face(&mut readings, &sim, 1, &frames).is_err());
        assert!(add_face(&mut readings, &sim, 5, &frames[..3]).is_err());
    }

    #[test]
    fn a_calibrated_pilot_commands_the_rest_length_minus_the_offset() {
        let (rest, frames) = RestPilot::new(0.58).unwrap();
        let mut offsets = [0.0; ACTION_DIM];
        offsets[3] = 0.01;
        offsets[7] = -0.02;
        let mut pilot = CalibratedPilot::new(
            Box::new(rest),
            Calibration {
                rest_offset_m: offsets,
                ..Calibration::none()
            },
        );
        assert_eq!(pilot.name(), "rest, calibrated");
        let mut u = [0.0; ACTION_DIM];
        assert_eq!(pilot.act(0, &frame(), &[], &mut u), Decision::Command);
        assert!((u[3] - 0.57).abs() < 1e-12 && (u[7] - 0.60).abs() < 1e-12);
        assert!((u[0] - 0.58).abs() < 1e-12);
        assert_eq!(
            frames.lock().unwrap().as_slice(),
            &[[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]]
        );
        // With IMU biases the inner pilot reads the frame without them.
        let (rest, frames) = RestPilot::new(0.58).unwrap();
        let mut calibration = Calibration::none();
        calibration.imu_bias_m_per_s2 = [0.5, 0.0, -0.5, 1.0, 0.0, 0.25];
        let mut pilot = CalibratedPilot::new(Box::new(rest), calibration);
        let obs = vec![0.0; pilot.obs_space().dim()];
        assert_eq!(pilot.act(0, &frame(), &obs, &mut u), Decision::Command);
        assert_eq!(
            frames.lock().unwrap().as_slice(),
            &[[0.5, 2.0, 3.5, 3.0, 5.0, 5.75]]
        );
    }
}
