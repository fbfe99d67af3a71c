//! `study seeds`: one training configuration over seeds 0..K, each seed's policy through the
//! robustness study (by default the sim-to-real bar's cells), and one table of the spread. The
//! policies of one configuration differ more from seed to seed than most recipes differ from each
//! other (docs/results/sim-to-real.md), so a recipe is judged here, not on one seed.
//!
//! Per seed, `<out>/seed-<s>/` holds `config.toml` (the resolved configuration it trained),
//! `policy.safetensors` and the robustness study's files; `<out>/study-seeds.{json,md}` are
//! rewritten after every seed. `--resume` keeps a seed's policy when its `config.toml` is the
//! configuration asked for, and the robustness study's cells already done for that policy.

use super::robustness::{self, RobustnessReport};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tt4_learner::inprocess;
use tt4_shared::config::TrainConfig;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::run::write_atomic;

/// How the seeds study runs: seeds 0..`seeds`, each policy through the robustness study with
/// `robustness` (its `out` the study's directory, its seed ignored: every policy meets the same
/// robots, those of draw seed 0).
#[derive(Clone, Debug)]
pub struct Settings {
    pub seeds: u64,
    pub robustness: robustness::Settings,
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

/// Trains `base` with every seed (or keeps a policy trained before, with `resume`) and runs its
/// policy through the robustness study, writing `<out>/study-seeds.{json,md}` after each seed.
pub fn study(base: &TrainConfig, a: &Settings) -> Result<()> {
    if a.seeds == 0 {
        bail!("--seeds = 0: must be at least 1");
    }
    let out = &a.robustness.out;
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let mut rows = Vec::new();
    for seed in 0..a.seeds {
        let mut c = base.clone();
        c.seed = seed;
        c.validate().with_context(|| format!("seed {seed}"))?;
        let dir = out.join(format!("seed-{seed}"));
        let (path, train_s) = trained_policy(&c, &dir, a.robustness.resume)?;
        let settings = robustness::Settings {
            seed: 0,
            out: dir,
            ..a.robustness.clone()
        };
        let policy = MlpPolicy::load_saved(&path)?;
        let report = robustness::study_on(&settings, &path, &policy, &c.sim)?;
        rows.push(row(seed, &report, train_s));
        write_outputs(a, &rows)?;
    }
    println!("{}", table(a, &rows));
    Ok(())
}

/// The seed's policy file: trained now, or kept from an earlier run of the same configuration.
fn trained_policy(c: &TrainConfig, dir: &Path, resume: bool) -> Result<(PathBuf, f64)> {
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

fn table(a: &Settings, rows: &[SeedRow]) -> String {
    let r = &a.robustness;
    let names: Vec<&str> = rows
        .first()
        .map(|r| r.cells.iter().map(|c| c.0.as_str()).collect())
        .unwrap_or_default();
    let mut md = format!(
        "# Seeds 0–{} of one configuration\n\n{} robots per cell, {} s per rollout; per cell the \
         worst draw's share of the seed's nominal distance and the draws below 70 %. {}\n\n\
         | seed | nominal (m) | × hand gait |",
        a.seeds - 1,
        r.draws,
        r.seconds,
        robustness::acting(
            r.action_noise,
            r.calibration.map(|c| c.noise_m_per_s2),
            r.calibration.is_some_and(|c| c.imu_bias)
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

fn write_outputs(a: &Settings, rows: &[SeedRow]) -> Result<()> {
    let json = serde_json::to_string_pretty(rows)?;
    let out = &a.robustness.out;
    write_atomic(&out.join("study-seeds.json"), json.as_bytes())?;
    write_atomic(&out.join("study-seeds.md"), table(a, rows).as_bytes())?;
    Ok(())
}
