//! The validation set and the selection rule: which of a run's iterates `up` hands over.
//!
//! A policy's last iterate is not its best on robots that are not the model: over iterations 10–14
//! of one run the share of certificate runs below 70 % of the nominal mean moved between 9 % and
//! 25 % (docs/results/certificate.md). So the learner's workers run every iterate from
//! `validation.from_iteration` on (and always the last) on a validation set — the nominal robot
//! from each belt base, and `robots_per_cell` robots of each of the bar's cells, `runs_per_robot`
//! runs each from bases spread over the belt —, run as the certificate runs a policy (calibrated,
//! at the gateway's action noise, the measured link jitter; `[certificate]` says how), on robots
//! drawn from the run seed on a stream of their own: neither training nor the certificate ever
//! draws them. The same robots and the same noise serve every iterate, so two iterates differ by
//! the policy alone.
//!
//! The rule ([`select`]): among the validated iterates whose nominal mean run is at least
//! [`BAR_HAND_RATIO`] times the hand gait's, the one with the smallest [shortfall]; on a tie,
//! the later. The shortfall is the mean over the cells' runs of how far each run falls short of
//! [`SHORTFALL_TARGET`] of the iterate's nominal mean run (0 for a run at or above it): a smooth
//! stand-in for the bar's count of runs below 70 %, which on a few runs per cell is mostly zero,
//! and heavier on a run near the floor than on one just below the bar.
//!
//! [shortfall]: ValidationSummary::shortfall

use super::measure::{CertificateConfig, bar_cells};
use super::robots::RobotSet;
use super::{BAR_HAND_RATIO, CellVerdict};
use crate::geometry::BELT;
use crate::mlp::{DeploymentConfig, MlpPolicy};
use crate::params::{ParamError, SimConfig};
use serde::{Deserialize, Serialize};

/// Keys the validation robots apart from every other draw ("validate").
const VALIDATION_STREAM: u64 = 0x7661_6c69_6461_7465;

/// A run's shortfall is measured below this fraction of the nominal mean run.
pub const SHORTFALL_TARGET: f64 = 0.85;

/// `[validation]` of a training configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValidationConfig {
    /// Robots drawn per bar cell; 0 switches validation (and selection) off: `up` hands over
    /// the last iterate.
    pub robots_per_cell: usize,
    /// Runs of each drawn robot, each from its own base and with its own noise and jitter.
    pub runs_per_robot: usize,
    /// Length of one run (s).
    pub seconds: f64,
    /// The first iterate validated (the policy after this iteration, 0-based); the last is
    /// validated always.
    pub from_iteration: usize,
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self {
            robots_per_cell: 2,
            runs_per_robot: 2,
            seconds: 60.0,
            // Earlier iterates are not worth their runs: validated from iteration 8, seeds 0–4
            // chose iterates 9–14 (docs/results/certificate.md, "Selection: the iterate chosen
            // on a validation set"), and each validated iterate adds about 4 % to `up`'s wall time.
            from_iteration: 9,
        }
    }
}

impl ValidationConfig {
    /// Checks every field; the error names it (`validation.…`) and its value.
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(self.seconds.is_finite() && self.seconds > 0.0 && self.seconds <= 600.0) {
            let v = self.seconds;
            return Err(ParamError::new(
                "validation.seconds",
                v,
                "must be in (0, 600]",
            ));
        }
        if self.robots_per_cell > 100 {
            let v = self.robots_per_cell;
            return Err(ParamError::new(
                "validation.robots_per_cell",
                v,
                "at most 100",
            ));
        }
        if !(1..=20).contains(&self.runs_per_robot) {
            let v = self.runs_per_robot;
            return Err(ParamError::new(
                "validation.runs_per_robot",
                v,
                "must be in [1, 20]",
            ));
        }
        Ok(())
    }

    pub fn is_on(&self) -> bool {
        self.robots_per_cell > 0
    }

    /// Whether the policy after iteration `k` (0-based) of a run of `iterations` is validated.
    pub fn validates(&self, k: usize, iterations: usize) -> bool {
        self.is_on() && k < iterations && (k >= self.from_iteration || k + 1 == iterations)
    }
}

/// One run of the validation set: robot `robot` of the [`RobotSet`] (cell `cell`, index `k` in
/// it) from `base`, its repeat `run`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationJob {
    pub robot: usize,
    pub cell: Option<usize>,
    pub k: usize,
    pub base: usize,
    pub run: u64,
}

/// The validation robots and runs of one training run.
pub struct ValidationSet {
    robots: RobotSet,
    jobs: Vec<ValidationJob>,
}

impl ValidationSet {
    /// The set of a run seeded `run_seed`: robots per `validation`, run as `deploy` and
    /// `deployment` say.
    pub fn new(
        sim: &SimConfig,
        validation: &ValidationConfig,
        deploy: &CertificateConfig,
        deployment: &DeploymentConfig,
        run_seed: u64,
    ) -> Result<Self, ParamError> {
        validation.validate()?;
        let settings = CertificateConfig {
            seconds: validation.seconds,
            ..deploy.clone()
        };
        let robots = RobotSet::draw(
            sim,
            &settings,
            deployment,
            run_seed,
            VALIDATION_STREAM,
            validation.robots_per_cell,
        )?;
        // The nominal robot once from each base (its mean is the yardstick), then run r of
        // robot k of each cell from base (k·R + r) mod 6 of the belt.
        let mut jobs: Vec<ValidationJob> = BELT
            .iter()
            .map(|&base| ValidationJob {
                robot: 0,
                cell: None,
                k: 0,
                base,
                run: 0,
            })
            .collect();
        let runs = validation.runs_per_robot;
        for (i, r) in robots.robots().iter().enumerate().skip(1) {
            for run in 0..runs {
                jobs.push(ValidationJob {
                    robot: i,
                    cell: r.cell,
                    k: r.k,
                    base: BELT[(r.k * runs + run) % BELT.len()],
                    run: run as u64,
                });
            }
        }
        Ok(Self { robots, jobs })
    }

    pub fn jobs(&self) -> &[ValidationJob] {
        &self.jobs
    }

    /// The distance (m) of job `j` with `policy`.
    pub fn run(&self, policy: &MlpPolicy, j: usize) -> Result<f64, ParamError> {
        let job = &self.jobs[j];
        self.robots.run(policy, job.robot, job.base, job.run)
    }

    /// The figures of the policy after iteration `policy_iteration` from the distances of every
    /// job, in job order.
    pub fn judge(&self, policy_iteration: usize, distances_m: &[f64]) -> ValidationSummary {
        assert_eq!(distances_m.len(), self.jobs.len(), "one distance per job");
        let of = |cell: Option<usize>| -> Vec<f64> {
            self.jobs
                .iter()
                .zip(distances_m)
                .filter(|(j, _)| j.cell == cell)
                .map(|(_, &d)| d)
                .collect()
        };
        let nominal = of(None);
        let nominal_m = nominal.iter().sum::<f64>() / nominal.len() as f64;
        let cells: Vec<CellVerdict> = bar_cells()
            .iter()
            .enumerate()
            .map(|(c, (_, name, _))| CellVerdict::judge(name, &of(Some(c)), nominal_m))
            .collect();
        let fraction = |d: f64| if nominal_m > 0.0 { d / nominal_m } else { 0.0 };
        let shortfalls: Vec<f64> = self
            .jobs
            .iter()
            .zip(distances_m)
            .filter(|(j, _)| j.cell.is_some())
            .map(|(_, &d)| (SHORTFALL_TARGET - fraction(d)).max(0.0))
            .collect();
        ValidationSummary {
            policy_iteration,
            nominal_m,
            nominal_runs: nominal.len(),
            shortfall: shortfalls.iter().sum::<f64>() / shortfalls.len().max(1) as f64,
            cells,
        }
    }
}

/// What the validation set says of one iterate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationSummary {
    /// The iterate: the policy after this iteration (`policies/policy-KKK.safetensors`).
    pub policy_iteration: usize,
    /// The nominal robot's mean run (m) and the number of runs it is the mean of.
    pub nominal_m: f64,
    pub nominal_runs: usize,
    /// Mean over the cells' runs of max(0, [`SHORTFALL_TARGET`] − run / nominal mean run).
    pub shortfall: f64,
    /// Each bar cell's runs, judged as the certificate judges them.
    pub cells: Vec<CellVerdict>,
}

/// The iterate `up` hands over, and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    pub rule: String,
    /// The hand-engineered gait's mean run (m) on the nominal robot, the eligibility yardstick.
    pub hand_gait_m: f64,
    /// The policy after this iteration is `policy.safetensors`.
    pub chosen: usize,
    /// The last iterate (`policy-last.safetensors`).
    pub last: usize,
    /// Some iterate passed the eligibility gate (else the last is handed over).
    pub eligible: bool,
    pub candidates: Vec<ValidationSummary>,
}

/// The rule of the module doc over `candidates`; `last` is the run's last iterate.
pub fn select(candidates: Vec<ValidationSummary>, hand_gait_m: f64, last: usize) -> Selection {
    let best = candidates
        .iter()
        .filter(|c| c.nominal_m >= BAR_HAND_RATIO * hand_gait_m)
        .min_by(|a, b| {
            a.shortfall
                .total_cmp(&b.shortfall)
                .then(b.policy_iteration.cmp(&a.policy_iteration))
        })
        .map(|c| c.policy_iteration);
    Selection {
        rule: rule(),
        hand_gait_m,
        chosen: best.unwrap_or(last),
        last,
        eligible: best.is_some(),
        candidates,
    }
}

/// The selection rule in words.
pub fn rule() -> String {
    format!(
        "among the validated iterates whose nominal mean run is ≥ {BAR_HAND_RATIO}× the hand \
         gait's, the smallest shortfall (mean over the bar cells' runs of max(0, {SHORTFALL_TARGET} \
         − run / nominal mean run)); on a tie the later; if none is eligible, the last"
    )
}

#[cfg(test)]
mod tests;
