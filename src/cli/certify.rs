//! `certify`: whether a saved policy is safe to deploy (`tt4_shared::certificate`), measured on
//! robots drawn for the purpose and written into the policy file beside its weights, where
//! `gateway --policy` reads it. `up` does the same for the policy it trains.

use super::policy_file::{self, PolicyFileArgs};
use crate::eval::{self, ControllerSpec};
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use tt4_shared::certificate::{self, CertificateConfig};

#[derive(Args)]
pub struct CertifyArgs {
    /// The policy (a `policy.safetensors`); its certificate is written into it (atomically).
    #[arg(long)]
    policy: PathBuf,
    #[command(flatten)]
    policy_file: PolicyFileArgs,
    /// Robots drawn per cell (`[certificate] robots_per_cell`).
    #[arg(long, default_value_t = CertificateConfig::default().robots_per_cell)]
    robots: usize,
    /// Runs of each robot from each base (`[certificate] runs_per_robot`).
    #[arg(long, default_value_t = CertificateConfig::default().runs_per_robot)]
    runs: usize,
    /// Seed the robots are drawn from (a run's seed: `up` certifies with its own).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Measure and print only; leave the file as it is.
    #[arg(long)]
    dry_run: bool,
}

pub fn certify(a: CertifyArgs) -> Result<()> {
    let mut policy = a.policy_file.load(&a.policy)?;
    let sim = policy_file::sim_for_policy(&policy, &a.policy, None)?;
    let settings = CertificateConfig {
        robots_per_cell: a.robots,
        runs_per_robot: a.runs,
        ..CertificateConfig::default()
    };
    settings.validate()?;
    if settings.robots_per_cell == 0 {
        anyhow::bail!("--robots = 0: a certificate needs at least one robot per cell");
    }
    let hand = eval::evaluate(
        &ControllerSpec::Hand,
        &sim.for_baselines(),
        settings.seconds,
        a.seed,
    )?;
    let c = certificate::certify(&sim, &policy, &settings, a.seed, hand.mean_distance_m)?;
    println!("{}", c.table());
    if !a.dry_run {
        policy.certificate = Some(c);
        policy.save(&a.policy)?;
        println!("wrote the certificate into {}", a.policy.display());
    }
    Ok(())
}
