//! The drawn robots a certificate or a validation set runs a policy on: the nominal robot and
//! `robots_per_cell` robots of each of the bar's cells, drawn from a run seed on a stream of their
//! own, each calibrated at rest (when asked) the first time one of its runs needs it.
//!
//! Robot k of cell c on stream S is `Perturbation::draw(ranges_c, perturbation_seed(seed))` with
//! seed = `rollout_seed(run_seed ^ S, 1 + c, k, 0)`; run r of robot i (cell index c_i, 0 for the
//! nominal robot) takes its action noise from `rollout_seed(run_seed ^ S, c_i, k, 1 + r)` and its
//! link jitter from the robot's r-th jitter stream ([`Perturbation::run`]). Nothing depends on
//! which process runs which run, or in which order.

use super::measure::{CertificateConfig, bar_cells};
use crate::calibration::Calibrator;
use crate::controller::rate::TargetRate;
use crate::evaluation::{Deployment, policy_on_robot};
use crate::mlp::{DeploymentConfig, MlpPolicy};
use crate::params::{ParamError, SimConfig};
use crate::randomization::Perturbation;
use crate::rollout::RolloutSummary;
use crate::seed::{perturbation_seed, rollout_seed};
use std::sync::OnceLock;

/// One drawn robot: its cell (`None`: the nominal robot), its index in the cell, its body.
pub struct DrawnRobot {
    pub cell: Option<usize>,
    pub k: usize,
    pub robot: Perturbation,
    deployment: OnceLock<Deployment>,
}

/// The nominal robot (index 0), then `robots_per_cell` robots of each bar cell, cell by cell.
pub struct RobotSet {
    sim: SimConfig,
    settings: CertificateConfig,
    stream_seed: u64,
    calibrator: Option<Calibrator>,
    target_rate: Option<TargetRate>,
    robots: Vec<DrawnRobot>,
}

/// The `emulate-robot --seed` of robot `k` of cell `cell` on `stream` for a run seeded `run_seed`.
pub fn stream_robot_seed(stream: u64, run_seed: u64, cell: usize, k: usize) -> u64 {
    rollout_seed(run_seed ^ stream, 1 + cell as u64, k as u64, 0)
}

impl RobotSet {
    /// Draws the robots; runs go as `settings` (action noise, calibration) and `deployment` (the
    /// limits on the commands) say.
    pub fn draw(
        sim: &SimConfig,
        settings: &CertificateConfig,
        deployment: &DeploymentConfig,
        run_seed: u64,
        stream: u64,
        robots_per_cell: usize,
    ) -> Result<Self, ParamError> {
        settings.validate()?;
        deployment.validate()?;
        let calibrator = settings
            .calibrate
            .then(|| Calibrator::new(sim, sim.robot.nominal_rest_length_m()))
            .transpose()?;
        let mut robots = vec![DrawnRobot {
            cell: None,
            k: 0,
            robot: Perturbation::none(),
            deployment: OnceLock::new(),
        }];
        for (c, (_, _, ranges)) in bar_cells().iter().enumerate() {
            for k in 0..robots_per_cell {
                let draw = perturbation_seed(stream_robot_seed(stream, run_seed, c, k));
                robots.push(DrawnRobot {
                    cell: Some(c),
                    k,
                    robot: Perturbation::draw(ranges, draw),
                    deployment: OnceLock::new(),
                });
            }
        }
        Ok(Self {
            sim: sim.clone(),
            settings: settings.clone(),
            stream_seed: run_seed ^ stream,
            calibrator,
            target_rate: TargetRate::of(deployment, sim),
            robots,
        })
    }

    pub fn robots(&self) -> &[DrawnRobot] {
        &self.robots
    }

    /// The index of robot `k` of `cell` (`None`: the nominal robot).
    pub fn index(&self, cell: Option<usize>, k: usize) -> usize {
        self.robots
            .iter()
            .position(|r| r.cell == cell && r.k == k)
            .expect("robot drawn")
    }

    /// How robot `i` is run: its calibration (the nominal robot is the model and runs
    /// uncalibrated), measured once and kept, and the deployment's limits (every robot, the
    /// nominal one too).
    pub fn deployment(&self, i: usize) -> Result<&Deployment, ParamError> {
        let r = &self.robots[i];
        if let Some(d) = r.deployment.get() {
            return Ok(d);
        }
        let calibration = match (&self.calibrator, r.cell) {
            (Some(cal), Some(c)) => {
                let c = 1 + c as u64;
                let noise_seed = rollout_seed(self.stream_seed, c, r.k as u64, u64::MAX);
                let noise = self.settings.calibration_noise_m_per_s2;
                let readings = cal.measure(&r.robot, noise, noise_seed)?;
                Some(cal.estimate_with_imu_bias(&readings)?)
            }
            _ => None,
        };
        // Two threads may both measure it: the same readings, so either value is the value.
        let _ = r.deployment.set(Deployment {
            action_noise: self.settings.action_noise,
            calibration,
            target_rate: self.target_rate.clone(),
        });
        Ok(r.deployment.get().expect("set above"))
    }

    /// Run `run` of robot `i` from `base`: the distance along the heading (m) in
    /// `settings.seconds`.
    pub fn run(
        &self,
        policy: &MlpPolicy,
        i: usize,
        base: usize,
        run: u64,
    ) -> Result<f64, ParamError> {
        self.run_summary(policy, i, base, run).map(|s| s.distance_m)
    }

    /// [`RobotSet::run`] with the whole summary: the faces rolled over and where it ended.
    pub fn run_summary(
        &self,
        policy: &MlpPolicy,
        i: usize,
        base: usize,
        run: u64,
    ) -> Result<RolloutSummary, ParamError> {
        let r = &self.robots[i];
        let c = r.cell.map_or(0, |c| 1 + c as u64);
        let noise_seed = rollout_seed(self.stream_seed, c, r.k as u64, 1 + run);
        let deployment = self.deployment(i)?;
        let on = r.robot.run(run);
        policy_on_robot(
            &self.sim,
            policy,
            base,
            self.settings.seconds,
            noise_seed,
            &on,
            deployment,
        )
    }
}
