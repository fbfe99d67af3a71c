//! The end of `up`: the learned policy against the hand-engineered gait and LQR, 60 s from each of
//! the six bases (the paper's Fig. 4), written to `results.json`, `results.md` and PNG plots, and a
//! GIF of the policy's rollout from base 0 with its film strip; [`budget`]: where the training's
//! time went.

mod budget;

use crate::eval::{self, ControllerSpec, EvalReport};
use crate::plots;
use crate::render::{self, RenderOptions, camera::CameraMode};
use anyhow::{Context, Result};
use serde::Serialize;
use tt4_shared::certificate::{self, Certificate, Selection};
use tt4_shared::config::TrainConfig;
use tt4_shared::params::SimConfig;
use tt4_shared::run::{RunDir, write_atomic};

#[derive(Serialize)]
pub struct Controllers {
    pub policy: EvalReport,
    pub hand: EvalReport,
    pub lqr: EvalReport,
}

#[derive(Serialize)]
pub struct Results {
    /// Wall time of training (s).
    pub wall_s: f64,
    pub iterations: usize,
    pub eval_seconds: f64,
    pub controllers: Controllers,
    /// policy / hand mean distance; null when the baseline did not move forward.
    pub ratio_vs_hand: Option<f64>,
    pub ratio_vs_lqr: Option<f64>,
    /// Whether the policy is safe to deploy (`[certificate]`; null when switched off).
    pub certificate: Option<Certificate>,
    /// Which iterate the policy is and the validation figures it was chosen on (`selection.json`;
    /// null when `[validation]` is off and the policy is the last iterate).
    pub selection: Option<Selection>,
}

fn ratio(a: f64, b: f64) -> Option<f64> {
    (b > 1e-9).then(|| a / b)
}

/// Per-iteration training costs from `metrics.jsonl`: (iteration, mean cost).
pub fn training_costs(run_dir: &RunDir) -> Result<Vec<(usize, f64)>> {
    Ok(tt4_learner::metrics::read(&run_dir.metrics())?
        .iter()
        .map(|l| (l.iteration, l.report.mean_cost))
        .collect())
}

/// Evaluates the run's policy and the baselines and writes every result file. Returns a summary.
pub fn evaluate_and_write(
    run_dir: &RunDir,
    config: &TrainConfig,
    seconds: f64,
    wall_s: f64,
) -> Result<String> {
    let sim = &config.sim;
    let spec = ControllerSpec::policy(run_dir.policy())?;
    let policy = eval::evaluate(&spec, sim, seconds, config.seed)?;
    let baselines = sim.for_baselines();
    let hand = eval::evaluate(&ControllerSpec::Hand, &baselines, seconds, config.seed)?;
    let lqr = eval::evaluate(&ControllerSpec::Lqr, &baselines, seconds, config.seed)?;
    let results = Results {
        wall_s,
        iterations: config.iterations,
        eval_seconds: seconds,
        ratio_vs_hand: ratio(policy.mean_distance_m, hand.mean_distance_m),
        ratio_vs_lqr: ratio(policy.mean_distance_m, lqr.mean_distance_m),
        certificate: certify(run_dir, config, &spec, hand.mean_distance_m)?,
        selection: read_selection(run_dir)?,
        controllers: Controllers { policy, hand, lqr },
    };
    let json = serde_json::to_string_pretty(&results)?;
    let path = run_dir.path().join("results.json");
    write_atomic(&path, json.as_bytes())
        .with_context(|| format!("{}: cannot write", path.display()))?;
    let costs = training_costs(run_dir)?;
    let curve = (
        "training cost".to_string(),
        costs.iter().map(|&(i, c)| (i, c, 0.0)).collect(),
    );
    plots::cost_curves(
        &run_dir.path().join("training_cost.png"),
        "Training cost per iteration",
        &[curve],
    )?;
    let c = &results.controllers;
    let bars = [
        (
            "MDGPS policy".to_string(),
            c.policy.mean_distance_m,
            c.policy.std_distance_m,
        ),
        (
            "hand-engineered".to_string(),
            c.hand.mean_distance_m,
            c.hand.std_distance_m,
        ),
        (
            "LQR".to_string(),
            c.lqr.mean_distance_m,
            c.lqr.std_distance_m,
        ),
    ];
    plots::distance_bars(&run_dir.path().join("distance.png"), &bars, seconds)?;
    let fmt_ratio = |r: Option<f64>| {
        r.map_or("n/a (baseline did not move forward)".to_string(), |r| {
            format!("{r:.2}×")
        })
    };
    let mut md = format!(
        "# Results of {}\n\nTraining: {} iterations in {:.1} s wall time.\n\n\
         Mean distance along the heading in {seconds} s from each of the six belt bases:\n\n\
         | controller | mean (m) | std over bases (m) | per base (m) |\n|---|---|---|---|\n",
        run_dir.path().display(),
        config.iterations,
        wall_s
    );
    for (name, r) in [
        ("MDGPS policy", &c.policy),
        ("hand-engineered", &c.hand),
        ("LQR", &c.lqr),
    ] {
        let per: Vec<String> = r
            .bases
            .iter()
            .map(|b| format!("{}: {:.2}", b.base, b.distance_m))
            .collect();
        md += &format!(
            "| {name} | {:.3} | {:.3} | {} |\n",
            r.mean_distance_m,
            r.std_distance_m,
            per.join(", ")
        );
    }
    let window = |s: &SimConfig| {
        format!(
            "{:.2}–{:.2} m",
            s.robot.rest_length_min_m, s.robot.rest_length_max_m
        )
    };
    md += &format!(
        "\nRest-length window: the policy {}, the baselines {} (the hand gait contracts a cable \
         to the window's lower end and cannot roll in a narrower one).\n",
        window(sim),
        window(&baselines)
    );
    md += &format!(
        "\nPolicy vs hand-engineered: {} (paper: > 2.5×). Policy vs LQR: {} (paper: > 17×).\n\n\
         ![training cost](training_cost.png)\n![distance](distance.png)\n",
        fmt_ratio(results.ratio_vs_hand),
        fmt_ratio(results.ratio_vs_lqr)
    );
    md += &rollout_pictures(run_dir, config, seconds);
    md += &deployable(results.certificate.as_ref());
    md += &selection_section(run_dir, results.selection.as_ref())?;
    md += &budget::section(run_dir)?;
    let path = run_dir.path().join("results.md");
    write_atomic(&path, md.as_bytes())
        .with_context(|| format!("{}: cannot write", path.display()))?;
    let verdict = results.certificate.as_ref().map_or(
        "not certified ([certificate] robots_per_cell = 0)".into(),
        Certificate::verdict,
    );
    let handed_over =
        results
            .selection
            .as_ref()
            .map_or("the last iterate ([validation] off)".into(), |s| {
                format!(
                    "iterate {} (the last is {}), chosen on the validation set",
                    s.chosen, s.last
                )
            });
    Ok(format!(
        "policy {:.2} m · hand {:.2} m · LQR {:.2} m in {seconds} s → {} the hand gait, {} LQR\nhanded over: {handed_over}\ndeployable: {verdict}\nwrote {}/results.{{md,json}}, training_cost.png, distance.png, rollout.{{gif,png}}",
        c.policy.mean_distance_m,
        c.hand.mean_distance_m,
        c.lqr.mean_distance_m,
        fmt_ratio(results.ratio_vs_hand),
        fmt_ratio(results.ratio_vs_lqr),
        run_dir.path().display()
    ))
}

/// Draws the policy's evaluation rollout from base 0 (`seconds` s) to `rollout.gif` and
/// `rollout.png` and returns the lines of `results.md` that show them. A picture that cannot be
/// drawn is reported there and in the log, not fatal: the numbers above stand without it.
fn rollout_pictures(run_dir: &RunDir, config: &TrainConfig, seconds: f64) -> String {
    let opts = RenderOptions {
        camera: CameraMode::Follow,
        fps: 1.0 / config.sim.sim.control_period_s,
        width: 480,
        height: 360,
    };
    let gif = run_dir.path().join("rollout.gif");
    let spec = match ControllerSpec::policy(run_dir.policy()) {
        Ok(spec) => spec,
        Err(e) => return format!("The rollout could not be drawn: {e:#}.\n"),
    };
    match render::render(&spec, &config.sim, 0, seconds, config.seed, &opts, &gif) {
        Ok(_) => format!(
            "\nThe policy from base 0 for {seconds} s (film strip: [rollout.png](rollout.png)):\n\n\
             ![rollout](rollout.gif)\n"
        ),
        Err(e) => {
            tracing::warn!("{}: not drawn: {e:#}", gif.display());
            format!("\nThe rollout GIF could not be drawn: {e:#}\n")
        }
    }
}

/// The certificate of the run's policy (`[certificate]`), written into its file
/// (`policy.safetensors`) beside its weights and onto the last line of `metrics.jsonl`; `None`
/// when switched off.
fn certify(
    run_dir: &RunDir,
    config: &TrainConfig,
    spec: &ControllerSpec,
    hand_gait_m: f64,
) -> Result<Option<Certificate>> {
    let settings = &config.certificate;
    let ControllerSpec::Policy(path, policy) = spec else {
        unreachable!("up certifies its policy")
    };
    if settings.robots_per_cell == 0 {
        return Ok(None);
    }
    let t0 = std::time::Instant::now();
    let c = certificate::certify(
        &config.sim,
        policy,
        settings,
        &config.deployment,
        config.seed,
        hand_gait_m,
    )?;
    tracing::info!(
        seconds = t0.elapsed().as_secs_f64(),
        verdict = %c.verdict(),
        "certificate measured"
    );
    let mut certified = (**policy).clone();
    certified.certificate = Some(c.clone());
    certified.save(path)?;
    tt4_learner::metrics::certify_last(&run_dir.metrics(), &c)?;
    Ok(Some(c))
}

/// The "Deployable?" section of `results.md`.
fn deployable(c: Option<&Certificate>) -> String {
    match c {
        None => "\n## Deployable?\n\nNot certified (`[certificate] robots_per_cell = 0`).\n".into(),
        Some(c) => format!(
            "\n## Deployable?\n\nThe policy on robots that are not its model, each run judged \
             alone as on the robot ({}).\n\n{}",
            c.how,
            c.table()
        ),
    }
}

/// The run's `selection.json`, if validation chose its policy.
fn read_selection(run_dir: &RunDir) -> Result<Option<Selection>> {
    let path = run_dir.selection();
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .with_context(|| format!("{}: not a selection", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("{}: cannot read", path.display())),
    }
}

/// The "Which iterate?" section of `results.md`, with `validation.png`: each bar cell's share
/// of validation runs below 70 % per iterate.
fn selection_section(run_dir: &RunDir, selection: Option<&Selection>) -> Result<String> {
    let Some(s) = selection else {
        return Ok(
            "\n## Which iterate?\n\nThe last (`[validation] robots_per_cell = 0`).\n".into(),
        );
    };
    let mut md = format!(
        "\n## Which iterate?\n\n`policy.safetensors` is iterate {} (the policy after iteration {0}, \
         counted from 0: `policies/policy-{0:03}.safetensors`); `policy-last.safetensors` is the \
         last, iterate {}. Rule: {}. Hand gait {:.2} m a run{}.\n\n\
         | iterate | nominal (m) | shortfall |",
        s.chosen,
        s.last,
        s.rule,
        s.hand_gait_m,
        if s.eligible {
            ""
        } else {
            "; no iterate was eligible, so the last is handed over"
        }
    );
    let cells: Vec<&str> = s
        .candidates
        .first()
        .map(|c| c.cells.iter().map(|v| v.name.as_str()).collect())
        .unwrap_or_default();
    for name in &cells {
        md += &format!(" {name}: below 70 % |");
    }
    md += &format!("\n|---|---|---|{}\n", "---|".repeat(cells.len()));
    for c in &s.candidates {
        let mark = if c.policy_iteration == s.chosen {
            " **chosen**"
        } else {
            ""
        };
        md += &format!(
            "| {}{mark} | {:.2} | {:.3} |",
            c.policy_iteration, c.nominal_m, c.shortfall
        );
        for v in &c.cells {
            md += &format!(" {} of {} |", v.runs_below, v.runs);
        }
        md += "\n";
    }
    let curves: Vec<plots::Curve> = cells
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let points = s
                .candidates
                .iter()
                .map(|c| (c.policy_iteration, 100.0 * c.cells[i].share_below, 0.0))
                .collect();
            (name.to_string(), points)
        })
        .collect();
    plots::iteration_curves(
        &run_dir.path().join("validation.png"),
        "Validation runs below 70 % of the nominal mean run",
        "share of the cell's runs (%)",
        &curves,
    )?;
    md += "\n![validation](validation.png)\n";
    Ok(md)
}
