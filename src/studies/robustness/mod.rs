//! `study robustness`: one trained policy on robots that are not the training model — loop
//! latency, motor spread, cable asymmetry, rod masses and ground friction, each alone and
//! combined — in simulation, faster than real time. Every cell draws K robots
//! ([`Perturbation::draw`] from the cell's seed and the draw index; one where the cell fixes its
//! robot: nominal, a latency, a friction) and rolls the policy for
//! `seconds` from each of the six belt bases on each; a draw's distance is its mean over the bases.
//! The table reports the mean over draws, the worst draw, and both as shares of the nominal
//! robot's distance. Results are written after every cell; `--resume` keeps cells already done.

mod grid;
mod report;

use anyhow::{Context, Result, bail};
use grid::{BAR, grid, selected};
use rayon::prelude::*;
pub(crate) use report::acting;
use report::{bar_lowest, table, write_outputs};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;
use tt4_shared::calibration::{Calibration, Calibrator};
use tt4_shared::controller::rate::TargetRate;
use tt4_shared::evaluation::{Deployment, policy_on_robot};
use tt4_shared::geometry::BELT;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::{Perturbation, RandomizationConfig};
use tt4_shared::rollout::RolloutSummary;
use tt4_shared::seed::rollout_seed;
use tt4_shared::state::RODS;

/// What one robustness study runs: how many robots per cell, for how long, how the policy acts
/// on them and where the results go.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Robots drawn per cell.
    pub draws: usize,
    /// Seconds of each rollout.
    pub seconds: f64,
    /// Seed of the draws (the same seed gives the same robots for every policy).
    pub seed: u64,
    /// Run-time action noise, in units of the policy's own σ (0: its mean).
    pub action_noise: f64,
    /// Calibrate every drawn robot before its rollouts.
    pub calibration: Option<CalibrationSettings>,
    /// Output directory: study-robustness.{json,md,png}.
    pub out: PathBuf,
    /// Keep the cells already in `<out>/study-robustness.json` for the same policy and settings.
    pub resume: bool,
    /// Only these cells, by key (`nominal` is always run; `bar` names the bar's four); empty:
    /// every cell.
    pub cells: Vec<String>,
}

/// How each drawn robot is calibrated: read at rest on the eight closed faces (every motor at
/// the nominal rest length), its cable offsets estimated, the policy's commands corrected by
/// them ([`tt4_shared::calibration`]).
#[derive(Clone, Copy, Debug)]
pub struct CalibrationSettings {
    /// Accelerometer noise of the readings (m/s² per control step).
    pub noise_m_per_s2: f64,
    /// Fit the six IMUs' biases with the offsets and subtract them from the readings.
    pub imu_bias: bool,
}

impl Settings {
    /// Refuses settings no study can run, naming the flag.
    pub fn validate(&self) -> Result<()> {
        if self.draws == 0 {
            bail!("--draws = 0: must be at least 1");
        }
        if !(self.action_noise.is_finite() && self.action_noise >= 0.0) {
            bail!(
                "--action-noise = {}: must be ≥ 0 (units of the policy's σ)",
                self.action_noise
            );
        }
        if let Some(c) = self.calibration
            && !(c.noise_m_per_s2.is_finite() && c.noise_m_per_s2 >= 0.0)
        {
            bail!(
                "--calibration-noise = {}: must be ≥ 0 (m/s²)",
                c.noise_m_per_s2
            );
        }
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    pub name: String,
    pub ranges: RandomizationConfig,
    /// Per draw: distance (m) from each of the six bases.
    pub per_base_m: Vec<Vec<f64>>,
    /// Per draw and base: the final CoM (x, y) in m, world frame (the bases start near the
    /// origin, heading +x): a robot that turns shows here, not in its distance along x.
    #[serde(default)]
    pub per_base_end_xy_m: Vec<Vec<[f64; 2]>>,
    /// Per draw and base: closed-face transitions (0: the robot never tipped).
    #[serde(default)]
    pub per_base_transitions: Vec<Vec<usize>>,
    /// Per draw: mean over the bases (m).
    pub per_draw_m: Vec<f64>,
    /// `--calibrate`, per draw: RMS error of the estimated cable offsets about their mean (m,
    /// `Calibration::asymmetry_error_m`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub calibration_error_m: Vec<f64>,
    /// `--calibrate-imu-bias`, per draw: RMS error of the six estimated IMU biases (m/s²).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub imu_bias_error_m_per_s2: Vec<f64>,
    pub mean_m: f64,
    pub worst_m: f64,
    /// mean_m and worst_m over the nominal cell's mean.
    pub mean_share: f64,
    pub worst_share: f64,
    pub wall_s: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RobustnessReport {
    pub policy: String,
    /// SHA-256 of the policy file: `--resume` keeps cells of this policy only.
    pub policy_sha256: String,
    pub draws: usize,
    pub seconds: f64,
    pub seed: u64,
    /// `--action-noise`: the policy's run-time noise in units of its σ (0: its mean action).
    #[serde(default)]
    pub action_noise: f64,
    /// `--calibrate`: the readings' noise (m/s²); None: the robots are not calibrated.
    #[serde(default)]
    pub calibration_noise: Option<f64>,
    /// `--calibrate-imu-bias`: the calibration fitted the IMUs' biases with the offsets.
    #[serde(default)]
    pub imu_bias_fitted: bool,
    /// The hand-engineered gait's distance (m, mean over the bases) in `seconds`, on the same
    /// robot with the nominal rest-length window where it can roll (as `up`'s results): the bar
    /// asks the policy's nominal distance to be ≥ 2.5× this.
    #[serde(default)]
    pub hand_gait_m: f64,
    pub cells: Vec<Cell>,
}

/// The bar's share of nominal, and its hand-gait ratio.
const BAR_SHARE: f64 = 0.7;
const BAR_HAND_RATIO: f64 = 2.5;

impl Cell {
    /// Draws whose distance is below the bar's share of `nominal_m`.
    pub fn draws_below_bar(&self, nominal_m: f64) -> usize {
        let limit = BAR_SHARE * nominal_m;
        self.per_draw_m.iter().filter(|&&m| m < limit).count()
    }
}

impl RobustnessReport {
    /// The nominal cell's mean distance (m); 0 before it is done.
    pub fn nominal_m(&self) -> f64 {
        self.cells.first().map_or(0.0, |c| c.mean_m)
    }

    /// The nominal distance over the hand gait's (0 when the hand gait does not roll).
    pub fn hand_ratio(&self) -> f64 {
        if self.hand_gait_m > 0.0 {
            self.nominal_m() / self.hand_gait_m
        } else {
            0.0
        }
    }

    /// The sim-to-real bar's verdict, once its cells are done.
    pub fn bar_met(&self) -> Option<bool> {
        bar_lowest(self).map(|(_, share)| share >= BAR_SHARE && self.hand_ratio() >= BAR_HAND_RATIO)
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The study of `policy`, read from `path`, on `sim`, as written to
/// `<out>/study-robustness.json`.
pub fn study_on(
    a: &Settings,
    path: &Path,
    policy: &MlpPolicy,
    sim: &SimConfig,
) -> Result<RobustnessReport> {
    a.validate()?;
    let only = selected(&a.cells)?;
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create", a.out.display()))?;
    let json_path = a.out.join("study-robustness.json");
    let mut report = RobustnessReport {
        policy: path.display().to_string(),
        policy_sha256: sha256_hex(&bytes),
        draws: a.draws,
        seconds: a.seconds,
        seed: a.seed,
        action_noise: a.action_noise,
        calibration_noise: a.calibration.map(|c| c.noise_m_per_s2),
        imu_bias_fitted: a.calibration.is_some_and(|c| c.imu_bias),
        hand_gait_m: crate::eval::evaluate(
            &crate::eval::ControllerSpec::Hand,
            &sim.for_baselines(),
            a.seconds,
            a.seed,
        )?
        .mean_distance_m,
        cells: Vec::new(),
    };
    let previous = a
        .resume
        .then(|| std::fs::read_to_string(&json_path).ok())
        .flatten()
        .and_then(|t| serde_json::from_str::<RobustnessReport>(&t).ok())
        .filter(|r| {
            (&r.policy_sha256, r.draws, r.seconds, r.seed)
                == (&report.policy_sha256, a.draws, a.seconds, a.seed)
                && (r.action_noise, r.calibration_noise, r.imu_bias_fitted)
                    == (
                        report.action_noise,
                        report.calibration_noise,
                        report.imu_bias_fitted,
                    )
        });
    let subject = Subject {
        policy,
        sim,
        calibrator: a
            .calibration
            .map(|c| Calibrator::new(sim, sim.robot.nominal_rest_length_m()).map(|k| (k, c)))
            .transpose()?,
    };
    let mut nominal = None;
    for (i, (key, name, ranges)) in grid().into_iter().enumerate() {
        if only.as_ref().is_some_and(|o| !o.contains(&key)) {
            continue;
        }
        let kept = previous.as_ref().and_then(|r| {
            r.cells
                .iter()
                .find(|c| c.name == name && c.ranges == ranges)
        });
        let cell = match kept {
            Some(c) => c.clone(),
            None => run_cell(&subject, a, i as u64, name, &ranges, nominal)?,
        };
        nominal.get_or_insert(cell.mean_m);
        eprintln!(
            "{:<44} mean {:>6.2} m ({:>4.0} %) · worst draw {:>6.2} m ({:>4.0} %) · {:.1} s",
            cell.name,
            cell.mean_m,
            100.0 * cell.mean_share,
            cell.worst_m,
            100.0 * cell.worst_share,
            cell.wall_s
        );
        report.cells.push(cell);
        write_outputs(&a.out, &report)?;
    }
    println!("{}", table(&report));
    Ok(report)
}

/// The policy under study, the simulator it runs on and, when robots are calibrated, the
/// calibrator every drawn robot is identified with.
struct Subject<'a> {
    policy: &'a MlpPolicy,
    sim: &'a SimConfig,
    calibrator: Option<(Calibrator, CalibrationSettings)>,
}

fn run_cell(
    subject: &Subject,
    a: &Settings,
    index: u64,
    name: &str,
    ranges: &RandomizationConfig,
    nominal_m: Option<f64>,
) -> Result<Cell> {
    let t0 = Instant::now();
    // The nominal robot, a fixed latency or a fixed friction is one robot: K identical draws
    // would repeat it.
    let draws = if ranges.is_fixed() { 1 } else { a.draws };
    let robots: Vec<Perturbation> = (0..draws as u64)
        .map(|k| Perturbation::draw(ranges, rollout_seed(a.seed, index, k, 0)))
        .collect();
    let sim = subject.sim;
    // Each robot read with its own noise stream (sample 1 of the draw's seed; 0 drew the robot).
    let calibrations = robots
        .par_iter()
        .enumerate()
        .map(|(k, robot)| {
            subject
                .calibrator
                .as_ref()
                .map(|(c, settings)| {
                    let noise_seed = rollout_seed(a.seed, index, k as u64, 1);
                    let readings = c.measure(robot, settings.noise_m_per_s2, noise_seed)?;
                    if settings.imu_bias {
                        c.estimate_with_imu_bias(&readings)
                    } else {
                        c.estimate(&readings)
                    }
                })
                .transpose()
        })
        .collect::<Result<Vec<Option<Calibration>>, _>>()?;
    let nominal_rest_m = sim.robot.nominal_rest_length_m();
    let calibration_error_m = calibrations
        .iter()
        .zip(&robots)
        .filter_map(|(c, r)| {
            Some(
                c.as_ref()?
                    .asymmetry_error_m(&r.rest_offsets_m(nominal_rest_m)),
            )
        })
        .collect();
    let imu_bias_error_m_per_s2 = if a.calibration.is_some_and(|c| c.imu_bias) {
        calibrations
            .iter()
            .zip(&robots)
            .filter_map(|(c, r)| Some(c.as_ref()?.imu_bias_error_m_per_s2(&r.sensor_bias(RODS))))
            .collect()
    } else {
        Vec::new()
    };
    // The policy runs under its own deployment's target limit, as the gateway runs it.
    let target_rate = subject
        .policy
        .profile
        .as_ref()
        .and_then(|p| TargetRate::of(&p.deployment, sim));
    let deployments: Vec<Deployment> = calibrations
        .into_iter()
        .map(|calibration| Deployment {
            action_noise: a.action_noise,
            calibration,
            target_rate: target_rate.clone(),
        })
        .collect();
    let jobs: Vec<(usize, usize)> = (0..draws)
        .flat_map(|k| BELT.iter().map(move |&b| (k, b)))
        .collect();
    let summaries = jobs
        .par_iter()
        .map(|&(k, base)| {
            let robot = &robots[k];
            policy_on_robot(
                sim,
                subject.policy,
                base,
                a.seconds,
                a.seed,
                robot,
                &deployments[k],
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let per_base_m = per_draw(&summaries, |r| r.distance_m);
    let per_base_end_xy_m = per_draw(&summaries, |r| [r.final_com[0], r.final_com[1]]);
    let per_base_transitions = per_draw(&summaries, RolloutSummary::transitions);
    let per_draw_m: Vec<f64> = per_base_m
        .iter()
        .map(|d| d.iter().sum::<f64>() / d.len() as f64)
        .collect();
    let mean_m = per_draw_m.iter().sum::<f64>() / per_draw_m.len() as f64;
    let worst_m = per_draw_m.iter().copied().fold(f64::INFINITY, f64::min);
    let reference = nominal_m.unwrap_or(mean_m);
    let share = |d: f64| if reference > 0.0 { d / reference } else { 0.0 };
    Ok(Cell {
        name: name.to_string(),
        ranges: ranges.clone(),
        per_base_m,
        per_base_end_xy_m,
        per_base_transitions,
        mean_share: share(mean_m),
        worst_share: share(worst_m),
        per_draw_m,
        calibration_error_m,
        imu_bias_error_m_per_s2,
        mean_m,
        worst_m,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// One value per rollout, grouped by draw (the rollouts run draw-major over the six bases).
fn per_draw<T>(summaries: &[RolloutSummary], f: impl Fn(&RolloutSummary) -> T) -> Vec<Vec<T>> {
    summaries
        .chunks(BELT.len())
        .map(|d| d.iter().map(&f).collect())
        .collect()
}

#[cfg(test)]
mod tests {
    /// A cell's robots are drawn from its place in the grid, so the grid only ever grows at the
    /// end: the figures recorded in docs/RESULTS.md stay reproducible.
    #[test]
    fn the_grid_keeps_every_cell_in_its_place() {
        let keys: Vec<&str> = super::grid().iter().map(|c| c.0).collect();
        let recorded = [
            "nominal", "lat50", "lat100", "lat200", "spread10", "spread20", "asym2", "asym5",
            "mass10", "mu05", "three", "worst", "asym05", "imu03",
        ];
        assert_eq!(&keys[..recorded.len()], &recorded[..]);
    }
}
