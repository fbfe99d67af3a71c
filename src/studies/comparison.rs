//! `study obs` and `study terrain`: the paper's comparisons (Figs. 5–7 and 9). Every (variant,
//! seed) trains MDGPS (or PIGPS) in process, then its global policy rolls for a short evaluation
//! from each of the six belt bases; the table and plots give mean ± std over seeds.

use crate::plots::{self, Curve};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tt4_learner::inprocess;
use tt4_shared::config::{Algorithm, TrainConfig};
use tt4_shared::params::TerrainKind;
use tt4_shared::run::write_atomic;

/// The observation spaces the paper compares.
pub const PAPER_SPACES: [&str; 8] = [
    "acc12",
    "acc3",
    "acc6",
    "acc12-nograv",
    "gravity",
    "rods",
    "motors",
    "rods+motors",
];

/// Which comparison.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Comparison {
    /// MDGPS with each observation space (Figs. 5–7).
    Obs,
    /// PIGPS vs MDGPS on rough terrain (Fig. 9), or on the configuration's discontinuous kind.
    Terrain,
}

impl Comparison {
    fn name(self) -> &'static str {
        match self {
            Self::Obs => "obs",
            Self::Terrain => "terrain",
        }
    }
}

/// How a comparison runs and where it writes.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Seeds per variant (0..K).
    pub seeds: u64,
    /// Only these variants: observation spaces, or mdgps and pigps; empty: all.
    pub only: Vec<String>,
    /// Seconds of the evaluation rollout from each base.
    pub eval_seconds: f64,
    /// Seconds of a second, long evaluation from each base; 0 skips it.
    pub long_eval_seconds: f64,
    /// Output directory.
    pub out: PathBuf,
    /// Keep the variants already done with the same configuration, seeds and evaluations.
    pub resume: bool,
}

#[derive(Clone, Serialize, Deserialize)]
pub struct VariantResult {
    pub variant: String,
    /// The variant's whole training configuration (TOML, seed of the first run); `--resume`
    /// reuses a result only if this matches.
    #[serde(default)]
    pub config_toml: String,
    /// Per seed: mean cost per iteration.
    pub costs: Vec<Vec<f64>>,
    /// Per seed: mean distance (m) over the six bases in `eval_seconds`.
    pub distance_m: Vec<f64>,
    pub mean_distance_m: f64,
    pub std_distance_m: f64,
    /// Per seed: mean distance (m) over the six bases in `long_eval_seconds` (empty if skipped).
    #[serde(default)]
    pub long_distance_m: Vec<f64>,
    #[serde(default)]
    pub mean_long_distance_m: f64,
    #[serde(default)]
    pub std_long_distance_m: f64,
    pub final_cost_mean: f64,
    pub wall_s: f64,
}

#[derive(Serialize, Deserialize)]
pub struct StudyReport {
    pub study: String,
    pub seeds: u64,
    pub iterations: usize,
    pub eval_seconds: f64,
    #[serde(default)]
    pub long_eval_seconds: f64,
    pub variants: Vec<VariantResult>,
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
    )
}

/// Mean distance (m) of `policy` over the distinct bases of the conditions in `seconds`.
fn distance(c: &TrainConfig, policy: &tt4_shared::mlp::MlpPolicy, seconds: f64) -> Result<f64> {
    let mut bases = c.conditions.clone();
    bases.sort_unstable();
    bases.dedup();
    let rolls = tt4_shared::evaluation::policy_from_bases(&c.sim, policy, &bases, seconds, c.seed)?;
    Ok(rolls.iter().map(|r| r.distance_m).sum::<f64>() / rolls.len().max(1) as f64)
}

fn run_variant(
    name: &str,
    config: &TrainConfig,
    seeds: u64,
    (eval_seconds, long_eval_seconds): (f64, f64),
) -> Result<VariantResult> {
    let t0 = std::time::Instant::now();
    let mut costs = Vec::new();
    let (mut distance_m, mut long_distance_m) = (Vec::new(), Vec::new());
    for seed in 0..seeds {
        let mut c = config.clone();
        c.seed = seed;
        c.validate().with_context(|| format!("variant {name}"))?;
        let mut curve = Vec::new();
        let result = inprocess::train_in_process(&c, |s, _| {
            curve.push(s.report.mean_cost);
            eprintln!(
                "  {name} seed {seed} iteration {}: cost {:.3}",
                s.report.iteration, s.report.mean_cost
            );
            Ok(())
        })?;
        let policy = result.learner.policy();
        let d = distance(&c, policy, eval_seconds)?;
        eprintln!("  {name} seed {seed}: {d:.3} m in {eval_seconds} s");
        if long_eval_seconds > 0.0 {
            let d = distance(&c, policy, long_eval_seconds)?;
            eprintln!("  {name} seed {seed}: {d:.3} m in {long_eval_seconds} s");
            long_distance_m.push(d);
        }
        costs.push(curve);
        distance_m.push(d);
    }
    let (m, s) = mean_std(&distance_m);
    let (long_m, long_s) = mean_std(&long_distance_m);
    let finals: Vec<f64> = costs.iter().filter_map(|c| c.last().copied()).collect();
    Ok(VariantResult {
        variant: name.to_string(),
        config_toml: config_fingerprint(config),
        costs,
        mean_distance_m: m,
        std_distance_m: s,
        distance_m,
        mean_long_distance_m: long_m,
        std_long_distance_m: long_s,
        long_distance_m,
        final_cost_mean: mean_std(&finals).0,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// A study's training configuration: the file's (or the embedded defaults), with `iterations`
/// when given.
pub fn base_config(file: Option<&Path>, iterations: Option<usize>) -> Result<TrainConfig> {
    let mut base = match file {
        Some(p) => TrainConfig::from_toml_file(p)?,
        None => TrainConfig::default(),
    };
    if let Some(i) = iterations {
        base.iterations = i;
    }
    Ok(base)
}

/// Trains and evaluates every variant of `comparison` over `base`, writing
/// `<out>/study-<obs|terrain>.{json,md,png}` after each.
pub fn study(comparison: Comparison, base: &TrainConfig, args: &Settings) -> Result<()> {
    let kind = comparison.name();
    if args.seeds == 0 {
        bail!("--seeds = 0: must be at least 1");
    }
    let mut variants: Vec<(String, TrainConfig)> = Vec::new();
    if comparison == Comparison::Obs {
        let names: Vec<String> = if args.only.is_empty() {
            PAPER_SPACES.iter().map(|s| s.to_string()).collect()
        } else {
            args.only.clone()
        };
        for n in names {
            let mut c = base.clone();
            c.obs_space = tt4_shared::obs::ObservationSpace::parse(&n)?;
            variants.push((n, c));
        }
    } else {
        let names: Vec<String> = if args.only.is_empty() {
            vec!["mdgps".into(), "pigps".into()]
        } else {
            args.only.clone()
        };
        for n in names {
            let mut c = base.clone();
            // Rough ground unless the configuration picks another discontinuous kind.
            if c.sim.sim.terrain.kind == TerrainKind::Flat {
                c.sim.sim.terrain.kind = TerrainKind::Rough;
            }
            c.algorithm = match n.as_str() {
                "mdgps" => Algorithm::Mdgps,
                "pigps" => Algorithm::Pigps,
                other => bail!("--only {other}: the terrain study compares mdgps and pigps"),
            };
            variants.push((n, c));
        }
    }
    for (n, c) in &variants {
        c.validate().with_context(|| format!("variant {n}"))?;
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    let previous = if args.resume {
        let evals = (args.eval_seconds, args.long_eval_seconds);
        previous_results(&args.out, kind, args.seeds, evals)?
    } else {
        Vec::new()
    };
    let mut report = StudyReport {
        study: kind.into(),
        seeds: args.seeds,
        iterations: base.iterations,
        eval_seconds: args.eval_seconds,
        long_eval_seconds: args.long_eval_seconds,
        variants: Vec::new(),
    };
    for (name, config) in &variants {
        let done = previous
            .iter()
            .find(|v| v.variant == *name && v.config_toml == config_fingerprint(config));
        let result = match done {
            Some(v) => {
                eprintln!("study {kind}: {name} kept from the previous run (--resume)");
                v.clone()
            }
            None => {
                eprintln!(
                    "study {kind}: {name} ({} seeds × {} iterations)",
                    args.seeds, config.iterations
                );
                let evals = (args.eval_seconds, args.long_eval_seconds);
                run_variant(name, config, args.seeds, evals)?
            }
        };
        report.variants.push(result);
        // After every variant, so that an interrupted study keeps what it finished.
        write_outputs(&args.out, &report, false)?;
    }
    write_outputs(&args.out, &report, true)
}

/// The configuration a result was trained with, independent of the seed loop.
fn config_fingerprint(config: &TrainConfig) -> String {
    let mut c = config.clone();
    c.seed = 0;
    c.to_toml()
}

/// The variants of an earlier run of the same study that `--resume` may keep.
fn previous_results(
    out: &std::path::Path,
    kind: &str,
    seeds: u64,
    (eval_seconds, long_eval_seconds): (f64, f64),
) -> Result<Vec<VariantResult>> {
    let path = out.join(format!("study-{kind}.json"));
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("{}: cannot read", path.display())),
    };
    let r: StudyReport = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a study report", path.display()))?;
    if (r.seeds, r.eval_seconds, r.long_eval_seconds) != (seeds, eval_seconds, long_eval_seconds) {
        eprintln!(
            "{}: seeds {} / evaluations {} s, {} s differ from this run's {seeds} / \
             {eval_seconds} s, {long_eval_seconds} s; retraining all",
            path.display(),
            r.seeds,
            r.eval_seconds,
            r.long_eval_seconds
        );
        return Ok(Vec::new());
    }
    Ok(r.variants)
}

/// The JSON report, the plots and the Markdown table; `print` echoes the table.
fn write_outputs(out: &std::path::Path, r: &StudyReport, print: bool) -> Result<()> {
    let stem = format!("study-{}", r.study);
    write_atomic(
        &out.join(format!("{stem}.json")),
        serde_json::to_string_pretty(r)?.as_bytes(),
    )?;
    let curves: Vec<Curve> = r
        .variants
        .iter()
        .map(|v| {
            let n = v.costs.iter().map(|c| c.len()).min().unwrap_or(0);
            let pts = (0..n)
                .map(|i| {
                    let (m, s) = mean_std(&v.costs.iter().map(|c| c[i]).collect::<Vec<_>>());
                    (i, m, s)
                })
                .collect();
            (v.variant.clone(), pts)
        })
        .collect();
    plots::cost_curves(
        &out.join(format!("{stem}-cost.png")),
        "Training cost per iteration (mean ± std over seeds)",
        &curves,
    )?;
    let bars: Vec<(String, f64, f64)> = r
        .variants
        .iter()
        .map(|v| (v.variant.clone(), v.mean_distance_m, v.std_distance_m))
        .collect();
    plots::distance_bars(
        &out.join(format!("{stem}-distance.png")),
        &bars,
        r.eval_seconds,
    )?;
    let long = r.long_eval_seconds > 0.0;
    if long {
        let bars: Vec<(String, f64, f64)> = r
            .variants
            .iter()
            .map(|v| {
                (
                    v.variant.clone(),
                    v.mean_long_distance_m,
                    v.std_long_distance_m,
                )
            })
            .collect();
        let path = out.join(format!("{stem}-distance-{}s.png", r.long_eval_seconds));
        plots::distance_bars(&path, &bars, r.long_eval_seconds)?;
    }
    let mut md = format!(
        "# Study: {}\n\n{} seeds × {} iterations; distance of the global policy from each of the \
         six belt bases (mean over bases; mean ± std over seeds).\n\n\
         | variant | distance in {} s (m) |{} final training cost | wall (s) |\n|---|---|{}---|---|\n",
        r.study,
        r.seeds,
        r.iterations,
        r.eval_seconds,
        if long {
            format!(" distance in {} s (m) |", r.long_eval_seconds)
        } else {
            String::new()
        },
        if long { "---|" } else { "" },
    );
    for v in &r.variants {
        let long_cell = if long {
            format!(
                " {:.2} ± {:.2} |",
                v.mean_long_distance_m, v.std_long_distance_m
            )
        } else {
            String::new()
        };
        md += &format!(
            "| {} | {:.3} ± {:.3} |{long_cell} {:.3} | {:.0} |\n",
            v.variant, v.mean_distance_m, v.std_distance_m, v.final_cost_mean, v.wall_s
        );
    }
    md += &format!("\n![cost]({stem}-cost.png)\n![distance]({stem}-distance.png)\n");
    if long {
        md += &format!(
            "![distance]({stem}-distance-{}s.png)\n",
            r.long_eval_seconds
        );
    }
    write_atomic(&out.join(format!("{stem}.md")), md.as_bytes())?;
    if print {
        print!("{md}");
    }
    Ok(())
}
