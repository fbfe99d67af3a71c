//! The "Where the time went" section of `results.md`: the iterations' time budgets
//! (`metrics.jsonl`, [`IterationBudget`]) averaged over the run.

use anyhow::Result;
use tt4_learner::metrics::{self, IterationBudget, MetricsLine};
use tt4_shared::run::RunDir;

/// The mean of `f` over `lines`.
fn mean(
    lines: &[(&MetricsLine, &IterationBudget)],
    f: impl Fn(&MetricsLine, &IterationBudget) -> f64,
) -> f64 {
    lines.iter().map(|(l, b)| f(l, b)).sum::<f64>() / lines.len() as f64
}

/// The section, or a line saying the log has no budgets (a run written before they existed).
pub fn section(run_dir: &RunDir) -> Result<String> {
    let all = metrics::read(&run_dir.metrics())?;
    let lines: Vec<(&MetricsLine, &IterationBudget)> = all
        .iter()
        .filter_map(|l| l.budget.as_ref().map(|b| (l, b)))
        .collect();
    let mut md = String::from("\n## Where the time went\n\n");
    if lines.is_empty() {
        md += "`metrics.jsonl` holds no time budgets.\n";
        return Ok(md);
    }
    let interval = mean(&lines, |_, b| b.interval_s);
    let workers = mean(&lines, |_, b| b.workers as f64);
    let share = |s: f64, of: f64| if of > 0.0 { 100.0 * s / of } else { 0.0 };
    md += &format!(
        "Per iteration, the mean over {} iterations (`metrics.jsonl`: `budget`, \
         `report.seconds`; wall times): {interval:.2} s.\n\n\
         | learner | s | share |\n|---|---|---|\n",
        lines.len()
    );
    let learner_steps = |l: &MetricsLine| {
        let s = &l.report.seconds;
        s.cost + s.dynamics + s.policy_fit + s.c_step + s.s_step
    };
    let rows: [(&str, f64); 9] = [
        ("checkpoint", mean(&lines, |_, b| b.checkpoint_s)),
        (
            "sampling (waiting for the rollouts)",
            mean(&lines, |l, _| l.sampling_s),
        ),
        ("cost expansion", mean(&lines, |l, _| l.report.seconds.cost)),
        (
            "dynamics fit",
            mean(&lines, |l, _| l.report.seconds.dynamics),
        ),
        (
            "policy linearisation",
            mean(&lines, |l, _| l.report.seconds.policy_fit),
        ),
        ("C-step", mean(&lines, |l, _| l.report.seconds.c_step)),
        ("S-step", mean(&lines, |l, _| l.report.seconds.s_step)),
        (
            "waiting for validation runs, other",
            mean(&lines, |l, _| (l.learner_s - learner_steps(l)).max(0.0)),
        ),
        ("the iteration", interval),
    ];
    for (name, s) in rows {
        md += &format!("| {name} | {s:.2} | {:.0} % |\n", share(s, interval));
    }
    let capacity = workers * interval;
    md += &format!(
        "\n| workers (summed over {workers:.0}) | s | share of {workers:.0} × the iteration |\n\
         |---|---|---|\n"
    );
    let rows: [(&str, f64); 5] = [
        (
            "start states (settle on a base, warm-ups)",
            mean(&lines, |_, b| b.warmup_s),
        ),
        (
            "re-settling the drawn robots",
            mean(&lines, |_, b| b.settle_s),
        ),
        ("rollouts", mean(&lines, |_, b| b.rollout_s)),
        ("validation runs", mean(&lines, |_, b| b.validation_s)),
        ("idle", mean(&lines, |_, b| b.idle_s)),
    ];
    for (name, s) in rows {
        md += &format!("| {name} | {s:.2} | {:.0} % |\n", share(s, capacity));
    }
    Ok(md)
}
