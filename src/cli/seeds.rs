//! `study seeds`: one training configuration over seeds 0..K, each seed's policy through the
//! robustness study (by default the sim-to-real bar's cells), and one table of the spread. The
//! policies of one configuration differ more from seed to seed than most recipes differ from each
//! other (docs/RESULTS.md, "Sim-to-real"), so a recipe is judged here, not on one seed.
//!
//! Per seed, `<out>/seed-<s>/` holds `config.toml` (the resolved configuration it trained),
//! `policy.safetensors` and the robustness study's files; `<out>/study-seeds.{json,md}` are
//! rewritten after every seed. `--resume` keeps a seed's policy when its `config.toml` is the
//! configuration asked for, and the robustness study's cells already done for that policy.

use super::robustness::{self, RobustnessArgs, RobustnessReport};
use anyhow::{Context, Result, bail};
use clap::Args;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use tt4_learner::inprocess;
use tt4_shared::config::TrainConfig;
use tt4_shared::run::write_atomic;

#[derive(Args)]
pub struct SeedsArgs {
    /// Seeds 0..K.
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Training configuration (TOML; default: the embedded defaults).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Training iterations (default: the configuration's).
    #[arg(long)]
    iterations: Option<usize>,
    /// Robots drawn per robustness cell.
    #[arg(long, default_value_t = 5)]
    draws: usize,
    /// Seconds of each robustness rollout.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// The policies' run-time noise, as `study robustness --action-noise` (0: their mean).
    #[arg(long, default_value_t = 0.0)]
    action_noise: f64,
    /// Calibrate every drawn robot first, as `study robustness --calibrate`.
    #[arg(long)]
    calibrate: bool,
    /// --calibrate: the readings' accelerometer noise (m/s² per control step).
    #[arg(long, default_value_t = 0.05, requires = "calibrate")]
    calibration_noise: f64,
    /// --calibrate: fit the IMUs' biases too, as `study robustness --calibrate-imu-bias`.
    #[arg(long, requires = "calibrate")]
    calibrate_imu_bias: bool,
    /// Robustness cells by key, as `study robustness --cells` (default: the bar's).
    #[arg(long, value_delimiter = ',', default_value = "bar")]
    cells: Vec<String>,
    /// Output directory.
    #[arg(long, default_value = "study-seeds")]
    out: PathBuf,
    /// Keep the seeds (and cells) already done for this configuration.
    #[arg(long)]
    resume: bool,
}

/// One seed's line of the table.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SeedRow {
    pub seed: u64,
    /// The policy's distance on the nominal robot (m, mean over the six bases).
    pub nominal_m: f64,
    /// `nominal_m` over the hand-engineered gait's distance.
    pub hand_ratio: f64,
    /// Per perturbed cell: name, worst draw's share of nominal, draws below 70 % and draws.
    pub cells: Vec<(String, f64, usize, usize)>,
    /// The bar's verdict, when the study ran the bar's cells.
    pub bar_met: Option<bool>,
    pub train_s: f64,
}

pub fn study(a: SeedsArgs) -> Result<()> {
    if a.seeds == 0 {
        bail!("--seeds = 0: must be at least 1");
    }
    let base = super::study::base_config(a.config.as_deref(), a.iterations)?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create", a.out.display()))?;
    let mut rows = Vec::new();
    for seed in 0..a.seeds {
        let mut c = base.clone();
        c.seed = seed;
        c.validate().with_context(|| format!("seed {seed}"))?;
        let dir = a.out.join(format!("seed-{seed}"));
        let (policy, train_s) = trained_policy(&c, &dir, a.resume)?;
        let args = RobustnessArgs {
            policy: Some(policy.clone()),
            run: None,
            draws: a.draws,
            seconds: a.seconds,
            seed: 0,
            action_noise: a.action_noise,
            calibrate: a.calibrate,
            calibration_noise: a.calibration_noise,
            calibrate_imu_bias: a.calibrate_imu_bias,
            out: dir,
            resume: a.resume,
            cells: a.cells.clone(),
            policy_file: Default::default(),
        };
        let report = robustness::study_on(&args, &policy, &c.sim)?;
        rows.push(row(seed, &report, train_s));
        write_outputs(&a, &rows)?;
    }
    println!("{}", table(&a, &rows));
    Ok(())
}

/// The seed's policy file: trained now, or kept from an earlier run of the same configuration.
fn trained_policy(c: &TrainConfig, dir: &std::path::Path, resume: bool) -> Result<(PathBuf, f64)> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let (policy, config) = (dir.join("policy.safetensors"), dir.join("config.toml"));
    let wanted = c.to_toml();
    let same = std::fs::read_to_string(&config).is_ok_and(|t| t == wanted);
    if resume && same && policy.exists() {
        eprintln!("seed {}: kept {}", c.seed, policy.display());
        return Ok((policy, 0.0));
    }
    let t0 = std::time::Instant::now();
    let result = inprocess::train_in_process(c, |s, _| {
        eprintln!(
            "seed {} iteration {}: cost {:.3}",
            c.seed, s.report.iteration, s.report.mean_cost
        );
        Ok(())
    })?;
    result.learner.policy().save(&policy)?;
    write_atomic(&config, wanted.as_bytes())?;
    Ok((policy, t0.elapsed().as_secs_f64()))
}

fn row(seed: u64, r: &RobustnessReport, train_s: f64) -> SeedRow {
    let nominal_m = r.nominal_m();
    let cells = r.cells[1..]
        .iter()
        .map(|c| {
            let below = c.draws_below_bar(nominal_m);
            (c.name.clone(), c.worst_share, below, c.per_draw_m.len())
        })
        .collect();
    SeedRow {
        seed,
        nominal_m,
        hand_ratio: r.hand_ratio(),
        cells,
        bar_met: r.bar_met(),
        train_s,
    }
}

fn table(a: &SeedsArgs, rows: &[SeedRow]) -> String {
    let names: Vec<&str> = rows
        .first()
        .map(|r| r.cells.iter().map(|c| c.0.as_str()).collect())
        .unwrap_or_default();
    let mut md = format!(
        "# Seeds 0–{} of one configuration\n\n{} robots per cell, {} s per rollout; per cell the \
         worst draw's share of the seed's nominal distance and the draws below 70 %. {}\n\n\
         | seed | nominal (m) | × hand gait |",
        a.seeds - 1,
        a.draws,
        a.seconds,
        robustness::acting(
            a.action_noise,
            a.calibrate.then_some(a.calibration_noise),
            a.calibrate_imu_bias
        )
    );
    for n in &names {
        md.push_str(&format!(" {n} |"));
    }
    md.push_str(" bar |\n|---|---|---|");
    md.push_str(&"---|".repeat(names.len() + 1));
    md.push('\n');
    for r in rows {
        md.push_str(&format!(
            "| {} | {:.2} | {:.2}× |",
            r.seed, r.nominal_m, r.hand_ratio
        ));
        for (_, worst, below, draws) in &r.cells {
            md.push_str(&format!(" {:.0} % ({below} of {draws}) |", 100.0 * worst));
        }
        let bar = match r.bar_met {
            Some(true) => "met",
            Some(false) => "not met",
            None => "—",
        };
        md.push_str(&format!(" {bar} |\n"));
    }
    let mean = rows.iter().map(|r| r.nominal_m).sum::<f64>() / rows.len().max(1) as f64;
    md.push_str(&format!(
        "\nMean nominal distance over the seeds: {mean:.2} m.\n"
    ));
    md
}

fn write_outputs(a: &SeedsArgs, rows: &[SeedRow]) -> Result<()> {
    let json = serde_json::to_string_pretty(rows)?;
    write_atomic(&a.out.join("study-seeds.json"), json.as_bytes())?;
    write_atomic(&a.out.join("study-seeds.md"), table(a, rows).as_bytes())?;
    Ok(())
}
