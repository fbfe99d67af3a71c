//! The certificate's verdict: whether a policy is safe to deploy, judged as the robot judges it,
//! run by run. For each cell of robots that are not the model (100 ms loop, ±20 % motors, 5 %
//! cable asymmetry, the three together) at most [`BAR_SHARE_BELOW`] of its runs may fall below
//! [`BAR_FRACTION`] of the nominal robot's mean run and none below [`FLOOR_FRACTION`]; the
//! nominal mean must be at least [`BAR_HAND_RATIO`] times the hand-engineered gait's.
//! [`Certificate::judge`] turns the runs' distances into that verdict, which a policy file
//! carries in its metadata. Making the runs needs the simulator: `tt4_shared::certificate`.

use serde::{Deserialize, Serialize};

/// One run of a certificate: cell (`None`: the nominal robot), robot, base, repeat, distance,
/// and how it rolled: the closed faces it rolled over and where it ended across the heading.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    pub cell: Option<usize>,
    pub robot: usize,
    pub base: usize,
    pub run: u64,
    pub distance_m: f64,
    /// Closed-face transitions in the run.
    #[serde(default)]
    pub faces: usize,
    /// CoM displacement across the heading (m, to the left).
    #[serde(default)]
    pub lateral_m: f64,
}

/// A run below this fraction of the nominal mean run counts against the policy.
pub const BAR_FRACTION: f64 = 0.7;
/// At most this share of a cell's runs may fall below [`BAR_FRACTION`].
pub const BAR_SHARE_BELOW: f64 = 0.05;
/// No run may fall below this fraction of the nominal mean run.
pub const FLOOR_FRACTION: f64 = 0.4;
/// The nominal mean run over the hand gait's.
pub const BAR_HAND_RATIO: f64 = 2.5;

/// The name of the nominal robot's own row ([`Certificate::nominal`]).
pub const NOMINAL_ROW: &str = "nominal robot (its own runs; not judged)";

/// One cell's runs, judged.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellVerdict {
    pub name: String,
    pub runs: usize,
    /// Runs below [`BAR_FRACTION`] of the nominal mean run.
    pub runs_below: usize,
    /// `runs_below / runs`.
    pub share_below: f64,
    /// The shortest run (m) and it over the nominal mean run.
    pub worst_run_m: f64,
    pub worst_fraction: f64,
    /// The median run over the nominal mean run.
    pub median_fraction: f64,
    pub passed: bool,
    /// Of the runs below the bar, how many rolled over at least [`BAR_FRACTION`] of the nominal
    /// robot's mean number of faces: they kept rolling and lost their distance to the heading
    /// (a turn), not to rolling (the others stalled or slowed). `None` where the runs' faces
    /// were not recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turned: Option<usize>,
}

/// The verdict on a policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Certificate {
    /// The nominal robot's mean run (m) and the number of runs it is the mean of.
    pub nominal_m: f64,
    pub nominal_runs: usize,
    /// The hand-engineered gait's mean run (m) and the nominal mean over it.
    pub hand_gait_m: f64,
    pub hand_ratio: f64,
    pub cells: Vec<CellVerdict>,
    /// The nominal robot's own runs judged as a cell against their own mean: how far one run of
    /// the model itself falls from its mean, the spread no robustness can remove. Reported, not
    /// part of the bar. `None` in certificates written before it was measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nominal: Option<CellVerdict>,
    /// Every cell passed and the nominal robot beats the hand gait by the ratio.
    pub passed: bool,
    /// How the runs were made (robots, bases, seconds, noise, calibration, link), in words.
    pub how: String,
}

impl CellVerdict {
    /// Judges `runs` (m) against a nominal mean run of `nominal_m`.
    pub fn judge(name: &str, runs: &[f64], nominal_m: f64) -> Self {
        let fraction = |d: f64| if nominal_m > 0.0 { d / nominal_m } else { 0.0 };
        let runs_below = runs
            .iter()
            .filter(|&&d| nominal_m <= 0.0 || d < BAR_FRACTION * nominal_m)
            .count();
        let worst_run_m = if runs.is_empty() {
            0.0
        } else {
            runs.iter().copied().fold(f64::INFINITY, f64::min)
        };
        let mut sorted = runs.to_vec();
        sorted.sort_by(f64::total_cmp);
        let median = match sorted.len() {
            0 => 0.0,
            n if n % 2 == 1 => sorted[n / 2],
            n => 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]),
        };
        let share_below = if runs.is_empty() {
            1.0
        } else {
            runs_below as f64 / runs.len() as f64
        };
        let worst_fraction = fraction(worst_run_m);
        Self {
            name: name.into(),
            runs: runs.len(),
            runs_below,
            share_below,
            worst_run_m,
            worst_fraction,
            median_fraction: fraction(median),
            passed: !runs.is_empty()
                && nominal_m > 0.0
                && share_below <= BAR_SHARE_BELOW
                && worst_fraction >= FLOOR_FRACTION,
            turned: None,
        }
    }
}

impl Certificate {
    /// The verdict from the nominal robot's runs, the hand gait's mean run and each cell's runs
    /// (name, distances in m).
    pub fn judge(
        nominal_runs: &[f64],
        hand_gait_m: f64,
        cells: &[(&str, Vec<f64>)],
        how: String,
    ) -> Self {
        let nominal_m = mean(nominal_runs);
        let hand_ratio = if hand_gait_m > 0.0 {
            nominal_m / hand_gait_m
        } else {
            0.0
        };
        let cells: Vec<CellVerdict> = cells
            .iter()
            .map(|(name, runs)| CellVerdict::judge(name, runs, nominal_m))
            .collect();
        let passed = hand_ratio >= BAR_HAND_RATIO && cells.iter().all(|c| c.passed);
        let nominal = CellVerdict::judge(NOMINAL_ROW, nominal_runs, nominal_m);
        Self {
            nominal_m,
            nominal_runs: nominal_runs.len(),
            hand_gait_m,
            hand_ratio,
            cells,
            nominal: Some(nominal),
            passed,
            how,
        }
    }

    /// Sets every cell's [`CellVerdict::turned`] from the runs the verdict was judged on
    /// (cell `c` of the records is the `c`-th cell; `None` the nominal robot).
    pub fn explain_low_runs(&mut self, runs: &[RunRecord]) {
        let nominal: Vec<f64> = runs
            .iter()
            .filter(|r| r.cell.is_none())
            .map(|r| r.faces as f64)
            .collect();
        let faces_bar = BAR_FRACTION * mean(&nominal);
        let distance_bar = BAR_FRACTION * self.nominal_m;
        let turned = |c: Option<usize>| {
            runs.iter()
                .filter(|r| r.cell == c && r.distance_m < distance_bar)
                .filter(|r| r.faces as f64 >= faces_bar)
                .count()
        };
        for (c, cell) in self.cells.iter_mut().enumerate() {
            cell.turned = Some(turned(Some(c)));
        }
        if let Some(nominal) = &mut self.nominal {
            nominal.turned = Some(turned(None));
        }
    }

    /// "passed" or "FAILED", with the cells that failed.
    pub fn verdict(&self) -> String {
        if self.passed {
            return "passed".into();
        }
        let mut why: Vec<String> = self
            .cells
            .iter()
            .filter(|c| !c.passed)
            .map(|c| {
                let turned = match c.turned {
                    Some(n) if c.runs_below > 0 => format!(" ({n} rolled on and turned)"),
                    _ => String::new(),
                };
                format!(
                    "{}: {} of {} runs below {:.0} %{turned}, worst {:.0} %",
                    c.name,
                    c.runs_below,
                    c.runs,
                    100.0 * BAR_FRACTION,
                    100.0 * c.worst_fraction
                )
            })
            .collect();
        if self.hand_ratio < BAR_HAND_RATIO {
            why.push(format!(
                "nominal {:.2}× the hand gait (needs {BAR_HAND_RATIO}×)",
                self.hand_ratio
            ));
        }
        format!("FAILED ({})", why.join("; "))
    }

    /// The bar in words.
    pub fn rule() -> String {
        format!(
            "in every cell at most {:.0} % of runs below {:.0} % of the nominal robot's mean run \
             and none below {:.0} %; nominal ≥ {BAR_HAND_RATIO}× the hand gait",
            100.0 * BAR_SHARE_BELOW,
            100.0 * BAR_FRACTION,
            100.0 * FLOOR_FRACTION
        )
    }

    /// A Markdown table of the cells, then the verdict.
    pub fn table(&self) -> String {
        let mut md = String::from(
            "| cell | runs | below 70 % | worst run (m) | worst | median | passed | below 70 %: turned / short |\n\
             |---|---|---|---|---|---|---|---|\n",
        );
        // The nominal robot's own row first, with no verdict: the yardstick's own spread.
        let rows = self.nominal.iter().map(|c| (c, "–")).chain(
            self.cells
                .iter()
                .map(|c| (c, if c.passed { "yes" } else { "**no**" })),
        );
        for (c, passed) in rows {
            let how = c.turned.map_or("–".into(), |n| {
                format!("{n} / {}", c.runs_below.saturating_sub(n))
            });
            md.push_str(&format!(
                "| {} | {} | {} ({:.1} %) | {:.2} | {:.0} % | {:.0} % | {passed} | {how} |\n",
                c.name,
                c.runs,
                c.runs_below,
                100.0 * c.share_below,
                c.worst_run_m,
                100.0 * c.worst_fraction,
                100.0 * c.median_fraction,
            ));
        }
        md.push_str(&format!(
            "\nNominal robot {:.2} m a run (mean of {}), {:.2}× the hand gait ({:.2} m). Bar: {}. \
             Verdict: **{}**.{}\n",
            self.nominal_m,
            self.nominal_runs,
            self.hand_ratio,
            self.hand_gait_m,
            Self::rule(),
            self.verdict(),
            if self.cells.iter().any(|c| c.turned.is_some()) {
                " A run below 70 % turned if it rolled over ≥ 70 % of the nominal robot's faces \
                 (it kept rolling, off the line), short if fewer (it stalled or slowed)."
            } else {
                ""
            }
        ));
        md
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The nominal robot's own runs are judged against their own mean and shown first in the
    /// table, without a verdict and without moving the certificate's.
    #[test]
    fn the_nominal_robots_own_spread_is_reported_and_not_judged() {
        let nominal = [8.0, 26.0, 26.0, 20.0]; // mean 20: 8 m is 40 %, below 70 %
        let cell: Vec<f64> = vec![19.0; 30];
        let c = Certificate::judge(&nominal, 5.0, &[("cell", cell)], "test".into());
        assert!(c.passed, "{}", c.verdict());
        let own = c.nominal.as_ref().unwrap();
        assert_eq!((own.runs, own.runs_below), (4, 1));
        assert!((own.worst_fraction - 0.4).abs() < 1e-12);
        let table = c.table();
        let first_row = table.lines().nth(2).unwrap();
        assert!(
            first_row.starts_with(&format!("| {NOMINAL_ROW} | 4 | 1 (25.0 %)"))
                && first_row.contains("| – |"),
            "{table}"
        );
    }

    #[test]
    fn a_cell_fails_on_the_share_below_the_bar_or_on_one_run_below_the_floor() {
        let nominal = [20.0, 20.0];
        let good: Vec<f64> = (0..40).map(|i| 15.0 + 0.1 * i as f64).collect();
        let mut two_low = good.clone();
        two_low[0] = 13.0; // 65 %: 2 of 40 (5 %) still passes
        two_low[1] = 13.5;
        let mut three_low = two_low.clone();
        three_low[2] = 13.9;
        let mut floor = good.clone();
        floor[5] = 7.9; // 39.5 %: one run below the floor fails the cell
        let c = Certificate::judge(
            &nominal,
            5.0,
            &[
                ("good", good),
                ("two low", two_low),
                ("three low", three_low),
                ("floor", floor),
            ],
            "test".into(),
        );
        let passed: Vec<bool> = c.cells.iter().map(|c| c.passed).collect();
        assert_eq!(passed, [true, true, false, false]);
        assert_eq!(c.cells[2].runs_below, 3);
        assert!((c.cells[3].worst_fraction - 0.395).abs() < 1e-12);
        assert!(!c.passed);
        let v = c.verdict();
        assert!(
            v.starts_with("FAILED") && v.contains("three low: 3 of 40"),
            "{v}"
        );
        assert!(
            c.table()
                .contains("| floor | 40 | 1 (2.5 %) | 7.90 | 40 % |"),
            "{}",
            c.table()
        );
    }

    #[test]
    fn low_runs_are_told_apart_by_the_faces_they_rolled_over() {
        let run = |cell, distance_m, faces| RunRecord {
            cell,
            robot: 0,
            base: 0,
            run: 0,
            distance_m,
            faces,
            lateral_m: 0.0,
        };
        // The nominal robot: 20 m over 50 faces a run; the bars are 14 m and 35 faces.
        let runs = [
            run(None, 20.0, 50),
            run(None, 20.0, 50),
            run(Some(0), 19.0, 48),
            run(Some(0), 10.0, 35), // low, rolled on: turned
            run(Some(0), 13.9, 34), // low, few faces: short
            run(Some(0), 3.0, 6),   // low, stalled: short
        ];
        let of = |c| -> Vec<f64> {
            runs.iter()
                .filter(|r| r.cell == c)
                .map(|r| r.distance_m)
                .collect()
        };
        let mut c = Certificate::judge(&of(None), 5.0, &[("c", of(Some(0)))], "test".into());
        assert_eq!(c.cells[0].turned, None);
        assert!(!c.table().contains("turned if"), "no faces, no explanation");
        c.explain_low_runs(&runs);
        assert_eq!((c.cells[0].runs_below, c.cells[0].turned), (3, Some(1)));
        assert!(c.table().contains("| 1 / 2 |"), "{}", c.table());
        assert!(
            c.verdict()
                .contains("3 of 4 runs below 70 % (1 rolled on and turned)")
        );
    }

    #[test]
    fn the_hand_gait_ratio_is_part_of_the_verdict() {
        let cells = [("c", vec![20.0; 10])];
        assert!(Certificate::judge(&[20.0], 5.0, &cells, String::new()).passed);
        let slow = Certificate::judge(&[20.0], 9.0, &cells, String::new());
        assert!(!slow.passed && slow.verdict().contains("2.22× the hand gait"));
        // A nominal robot that does not roll forward passes nothing.
        let still = Certificate::judge(&[-1.0], 5.0, &cells, String::new());
        assert!(!still.passed && !still.cells[0].passed);
    }
}
