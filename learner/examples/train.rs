//! Tuning driver: trains in-process and evaluates the global policy for 60 s from each belt base.
//!
//! `cargo run --release -p tt4-learner --example train -- [CONFIG.toml] [--eval-every K]
//! [--save DIR] [--set key=value ...]` where each `--set` overrides one field of the file (dotted
//! key, JSON value), e.g. `--set c_step.kl_step=0.5 --set obs_space=acc12`.

use anyhow::{Context, Result};
use std::time::Instant;
use tt4_learner::inprocess::train_in_process;
use tt4_shared::config::TrainConfig;
use tt4_shared::evaluation::policy_from_bases;
use tt4_shared::geometry::BELT;

/// Applies `key=value` overrides (dotted keys, JSON values; bare words are strings).
fn with_overrides(base: TrainConfig, sets: &[String]) -> Result<TrainConfig> {
    let mut doc = serde_json::to_value(&base)?;
    for set in sets {
        let (key, value) = set.split_once('=').context("--set needs key=value")?;
        let value = serde_json::from_str(value)
            .unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
        let mut node = &mut doc;
        for part in key.trim().split('.') {
            node = node
                .get_mut(part)
                .with_context(|| format!("--set {key}: no field {part}"))?;
        }
        *node = value;
    }
    let config: TrainConfig = serde_json::from_value(doc)?;
    config.validate()?;
    Ok(config)
}

/// `--trace DIR`: the saved learner's policy for 60 s from each belt base, CoM every 5 s.
fn trace(dir: &std::path::Path, config: &TrainConfig) -> Result<()> {
    use tt4_shared::controller::policy::PolicyController;
    use tt4_shared::rollout::{Rollout, RolloutOptions};
    let learner = tt4_learner::mdgps::Mdgps::load(dir, config)?;
    let obs = config.observation_space();
    let cost = tt4_shared::sampling::step_cost(config);
    for base in BELT {
        let mut sim = tt4_shared::sim::Simulator::settled_on(&config.sim, base)?;
        let mut c = PolicyController::new(learner.policy().clone());
        let mut rng = tt4_shared::seed::rollout_rng(0, 0, 0, 0);
        let mut line = format!("base {base:2}:");
        for _ in 0..12 {
            let opts = RolloutOptions {
                steps: 50,
                obs_noise_std: 0.0,
            };
            let r = Rollout::new(obs, &cost, opts).run(&mut sim, &mut c, &mut rng);
            line += &format!(
                " ({:.1},{:.1})f{}",
                r.final_com[0],
                r.final_com[1],
                r.faces.last().unwrap()
            );
        }
        println!("{line}");
        let rest: Vec<String> = sim
            .rest_lengths()
            .iter()
            .map(|l| format!("{l:.2}"))
            .collect();
        let v = sim.com_velocity();
        println!(
            "      end: |v| {:.3} rest {}",
            (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt(),
            rest.join(" ")
        );
    }
    Ok(())
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--trace") {
        let dir = std::path::PathBuf::from(&args[1]);
        let sets: Vec<String> = args[2..].chunks(2).map(|c| c[1].clone()).collect();
        return trace(&dir, &with_overrides(TrainConfig::default(), &sets)?);
    }
    let (mut file, mut sets, mut eval_every, mut save) = (None, Vec::new(), 0usize, None);
    let mut i = 0;
    while i < args.len() {
        match args[i].as_str() {
            "--set" => {
                sets.push(args[i + 1].clone());
                i += 1;
            }
            "--eval-every" => {
                eval_every = args[i + 1].parse()?;
                i += 1;
            }
            "--save" => {
                save = Some(std::path::PathBuf::from(&args[i + 1]));
                i += 1;
            }
            f => file = Some(f.to_string()),
        }
        i += 1;
    }
    let base = match &file {
        Some(f) => TrainConfig::from_toml_file(f)?,
        None => TrainConfig::default(),
    };
    let config = with_overrides(base, &sets)?;
    eprintln!("{}", config.to_toml());
    let started = Instant::now();
    let eval = |policy: &tt4_shared::mlp::MlpPolicy| -> Result<String> {
        let runs = policy_from_bases(&config.sim, policy, &BELT, 60.0, config.seed)?;
        let d: Vec<f64> = runs.iter().map(|r| r.distance_m).collect();
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let steps: Vec<usize> = runs.iter().map(|r| r.transitions()).collect();
        let mut out = format!("eval60 mean {mean:.2} m  per base {d:.2?}  transitions {steps:?}");
        if std::env::var("FACES").is_ok() {
            for r in &runs {
                out += &format!("\n      faces {:?}", &r.faces[..r.faces.len().min(40)]);
            }
        }
        Ok(out)
    };
    let result = train_in_process(&config, |s, learner| {
        let r = &s.report;
        let d = s.distance_m.iter().sum::<f64>() / s.distance_m.len() as f64;
        println!(
            "it {:2} t {:6.1}s cost {:8.2} dist5s {:.3} m {:.2?} | kl {:.1?} eta {:?} mult {:.2} | \
             loss {:.3}->{:.3} rej {} | s: dyn {:.1} fit {:.1} c {:.1} s {:.1}",
            r.iteration,
            started.elapsed().as_secs_f64(),
            r.mean_cost,
            d,
            s.distance_m,
            r.kl.iter()
                .map(|k| k.unwrap_or(f64::NAN))
                .collect::<Vec<_>>(),
            r.eta.iter().map(|e| format!("{e:.1e}")).collect::<Vec<_>>(),
            r.step_mult[0],
            r.s_step_loss_start,
            r.s_step_loss,
            r.samples_rejected,
            r.seconds.dynamics,
            r.seconds.policy_fit,
            r.seconds.c_step,
            r.seconds.s_step,
        );
        let var = learner.policy().variance();
        let pstd = (var.iter().map(|&v| v as f64).sum::<f64>() / var.len() as f64).sqrt();
        println!("   policy std {pstd:.4} m");
        if eval_every > 0 && (r.iteration + 1) % eval_every == 0 {
            println!("   {}", eval(learner.policy())?);
        }
        if let Some(dir) = &save {
            learner.save(dir)?;
        }
        Ok(())
    })?;
    println!("train {:.1}s", started.elapsed().as_secs_f64());
    println!("final {}", eval(result.learner.policy())?);
    Ok(())
}
