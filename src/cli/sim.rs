//! `sim`, `eval` and `hand-table`.

use crate::eval::{self, ControllerSpec};
use anyhow::{Result, bail};
use clap::Args;
use std::path::PathBuf;

/// What `sim` and `eval` share: the controller, the rollout and the world.
#[derive(Args)]
pub struct RunArgs {
    /// Controller: hand or lqr.
    #[arg(long, default_value = "hand")]
    pub controller: String,
    /// A saved policy (safetensors) instead of --controller.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Simulated seconds.
    #[arg(long, default_value_t = 60.0, allow_negative_numbers = true)]
    pub seconds: f64,
    /// flat, rough, steps, rubble or slope (`[sim.sim.terrain] kind`).
    #[arg(long)]
    pub terrain: Option<String>,
    /// Seed of the random terrain (rough, rubble) and of the rollout.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Parameter overrides (`[sim.robot]`, `[sim.sim]`, `[sim.sim.terrain]`, as for `up`); with
    /// --policy, over the policy's robot profile, and refused where they contradict it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub policy_file: super::policy_file::PolicyFileArgs,
    #[arg(long)]
    pub json: bool,
}

impl RunArgs {
    /// Checks the flags and resolves the controller and the simulator configuration.
    pub fn resolve(&self) -> Result<(ControllerSpec, tt4_shared::params::SimConfig)> {
        if !(self.seconds.is_finite() && self.seconds > 0.0) {
            bail!("--seconds = {}: must be a number > 0", self.seconds);
        }
        let (terrain, seed) = (self.terrain.as_deref(), Some(self.seed));
        if let Some(path) = &self.policy {
            let policy = self.policy_file.load(path)?;
            let sim = super::policy_file::sim_for_policy(&policy, path, self.config.as_deref())?;
            let spec = ControllerSpec::Policy(path.clone(), std::sync::Arc::new(policy));
            return Ok((spec, super::with_terrain(sim, terrain, seed)?));
        }
        let spec = ControllerSpec::parse(&self.controller)
            .map_err(|e| anyhow::anyhow!("--controller = {}: {e}", self.controller))?;
        let config = super::sim_config(self.config.as_deref(), terrain, seed)?;
        Ok((spec, config))
    }
}

#[derive(Args)]
pub struct SimArgs {
    /// Closed base face to start on (0, 2, 5, 7, 8, 10, 13, 15).
    #[arg(long, default_value_t = 0)]
    base: usize,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Args)]
pub struct HandTableArgs {
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

pub fn sim(a: SimArgs) -> Result<()> {
    let (spec, config) = a.run.resolve()?;
    let r = eval::run_from_base(&spec, &config, a.base, a.run.seconds, a.run.seed)?;
    if a.run.json {
        super::print_json(&serde_json::json!({
            "controller": spec.label(),
            "base": a.base,
            "seconds": a.run.seconds,
            "distance_m": r.distance_m,
            "transitions": r.transitions(),
            "faces": r.faces,
            "final_com": r.final_com,
            "invalid": r.invalid.map(|i| i.describe()),
        }))
    } else {
        println!(
            "{} from base {} for {} s: {:.3} m along the heading, {} face transitions",
            spec.label(),
            a.base,
            a.run.seconds,
            r.distance_m,
            r.transitions()
        );
        println!("faces visited: {:?}", r.faces);
        println!(
            "final CoM: ({:.3}, {:.3}, {:.3}) m",
            r.final_com[0], r.final_com[1], r.final_com[2]
        );
        if let Some(i) = r.invalid {
            println!("rollout invalid after {} steps: {}", r.steps, i.describe());
        }
        Ok(())
    }
}

pub fn eval(a: EvalArgs) -> Result<()> {
    let (spec, config) = a.run.resolve()?;
    let report = eval::evaluate(&spec, &config, a.run.seconds, a.run.seed)?;
    if a.run.json {
        super::print_json(&report)
    } else {
        print!("{}", report.table());
        Ok(())
    }
}

pub fn hand_table(a: HandTableArgs) -> Result<()> {
    let config = super::sim_config(a.config.as_deref(), None, None)?;
    let found = tt4_shared::controller::hand::search_table(&config)?;
    if a.json {
        return super::print_json(&found);
    }
    println!("from | cable | lands on | in research table");
    for s in &found {
        let known = tt4_shared::controller::hand::LOOKUP.contains(&(s.from, s.landed, s.cable));
        println!(
            "{:>4} | {:>5} | {:>8} | {}",
            s.from,
            s.cable,
            s.landed,
            if known { "yes" } else { "NO" }
        );
    }
    Ok(())
}
