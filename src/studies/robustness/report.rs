//! The study's report: its table (the draw-mean bar and the same cells judged run by run), the
//! words on how the policy acted, and the files written after every cell.

use super::{BAR, Cell, RobustnessReport, grid};
use crate::plots;
use anyhow::Result;
use std::path::Path;
use tt4_shared::certificate::Certificate;
use tt4_shared::run::write_atomic;

/// How the policy acted, in words.
pub(crate) fn acting(
    action_noise: f64,
    calibration_noise: Option<f64>,
    imu_bias_fitted: bool,
) -> String {
    let mut words = if action_noise > 0.0 {
        format!("The policy samples its actions: white noise of {action_noise} σ per step.")
    } else {
        "The policy acts with its mean.".into()
    };
    if let Some(noise) = calibration_noise {
        words.push_str(&format!(
            " Every robot is calibrated first (cable offsets from its readings at rest on the \
             eight closed faces, {noise} m/s² of noise) and the commands corrected by them."
        ));
        if imu_bias_fitted {
            words.push_str(
                " The six IMU biases are fitted with the offsets and subtracted from the \
                 readings the policy sees.",
            );
        }
    }
    words
}

pub(super) fn table(r: &RobustnessReport) -> String {
    let mut md = format!(
        "# Robustness of {}\n\n{} robots drawn per cell (seed {}; one where the cell fixes the \
         robot: nominal, latency, friction), {} s from each of the six belt bases; a draw's \
         distance is its mean over the bases. {}\n\n\
         | cell | mean (m) | share of nominal | worst draw (m) | worst share | draws below 70 % |\n\
         |---|---|---|---|---|---|\n",
        r.policy,
        r.draws,
        r.seed,
        r.seconds,
        acting(r.action_noise, r.calibration_noise, r.imu_bias_fitted)
    );
    let nominal_m = r.nominal_m();
    for c in &r.cells {
        // How often the bar's threshold fails, not only whether the worst draw does (no
        // threshold when the nominal robot does not roll forward).
        let below = if nominal_m > 0.0 {
            format!("{} of {}", c.draws_below_bar(nominal_m), c.per_draw_m.len())
        } else {
            "—".into()
        };
        md.push_str(&format!(
            "| {} | {:.2} | {:.0} % | {:.2} | {:.0} % | {below} |\n",
            c.name,
            c.mean_m,
            100.0 * c.mean_share,
            c.worst_m,
            100.0 * c.worst_share,
        ));
    }
    if let Some((name, share)) = bar_lowest(r) {
        let (nominal, ratio) = (r.nominal_m(), r.hand_ratio());
        let verdict = if r.bar_met() == Some(true) {
            "met"
        } else {
            "not met"
        };
        md.push_str(&format!(
            "\nBar (≥ 70 % of nominal on the worst draw at 100 ms, ±20 % spread, 5 % asymmetry and \
             the three together; nominal ≥ 2.5× the hand gait): lowest {:.0} % ({name}); nominal \
             {nominal:.2} m = {ratio:.2}× the hand gait ({:.2} m, in at least the nominal rest-length window); {verdict}.\n",
            100.0 * share,
            r.hand_gait_m
        ));
    }
    if let Some(c) = run_by_run(r) {
        md.push_str(&format!(
            "\nRun by run, as the robot judges (each run from one base alone, against the \
             nominal robot's mean run):\n\n{}",
            c.table()
        ));
    }
    md
}

/// The bar's cells judged run by run ([`Certificate::judge`]), once they are all done.
fn run_by_run(r: &RobustnessReport) -> Option<Certificate> {
    let nominal = r.cells.first()?;
    let runs = |c: &Cell| c.per_base_m.iter().flatten().copied().collect::<Vec<f64>>();
    let cells: Vec<(&str, Vec<f64>)> = grid()
        .into_iter()
        .filter(|c| BAR.contains(&c.0))
        .filter_map(|(_, name, _)| {
            let cell = r.cells.iter().find(|c| c.name == name)?;
            Some((name, runs(cell)))
        })
        .collect();
    (cells.len() == BAR.len()).then(|| {
        let how = acting(r.action_noise, r.calibration_noise, r.imu_bias_fitted);
        Certificate::judge(&runs(nominal), r.hand_gait_m, &cells, how)
    })
}

/// The lowest worst-draw share over the bar's cells and that cell's name, once all are done.
pub(super) fn bar_lowest(r: &RobustnessReport) -> Option<(String, f64)> {
    let names: Vec<&str> = grid()
        .into_iter()
        .filter(|c| BAR.contains(&c.0))
        .map(|c| c.1)
        .collect();
    let cells: Vec<&Cell> = r
        .cells
        .iter()
        .filter(|c| names.contains(&c.name.as_str()))
        .collect();
    (cells.len() == BAR.len()).then(|| {
        let low = cells
            .iter()
            .min_by(|a, b| a.worst_share.total_cmp(&b.worst_share))
            .expect("four cells");
        (low.name.clone(), low.worst_share)
    })
}

pub(super) fn write_outputs(out: &Path, r: &RobustnessReport) -> Result<()> {
    let json = serde_json::to_string_pretty(r)?;
    write_atomic(&out.join("study-robustness.json"), json.as_bytes())?;
    write_atomic(&out.join("study-robustness.md"), table(r).as_bytes())?;
    let rows: Vec<(String, [f64; 2])> = r
        .cells
        .iter()
        .map(|c| (c.name.clone(), [c.mean_share, c.worst_share]))
        .collect();
    plots::share_heat_map(
        &out.join("study-robustness.png"),
        &format!("Share of the nominal distance in {} s", r.seconds),
        &["mean over draws", "worst draw"],
        &rows,
    )
}
