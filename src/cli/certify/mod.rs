//! `certify`: whether a saved policy is safe to deploy (`tt4_shared::certificate`), measured on
//! robots drawn for the purpose and written into the policy file beside its weights, where
//! `gateway --policy` reads it. `up` does the same for the policy it trains.

mod real_path;

use super::policy_file::{self, PolicyFileArgs};
use crate::eval::{self, ControllerSpec};
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use tt4_shared::certificate::{self, CertificateConfig};
use tt4_shared::mlp::DeploymentConfig;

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
    /// Length of one run (s; `[certificate] seconds`): the robot's 60 by default; shorter for a
    /// quick look, which is not the bar's measurement.
    #[arg(long, default_value_t = CertificateConfig::default().seconds)]
    seconds: f64,
    /// The action noise the robots are driven with, in units of the policy's σ (`[certificate]
    /// action_noise`): certify at the noise the gateway will run the policy with
    /// (`gateway --action-noise`; both default to the gateway's default).
    #[arg(long, default_value_t = CertificateConfig::default().action_noise)]
    action_noise: f64,
    /// Seed the robots are drawn from (a run's seed: `up` certifies with its own).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Measure and print only; leave the file as it is.
    #[arg(long)]
    dry_run: bool,
    /// Run the policy with its targets limited to this share of the motor speed (0: no limit)
    /// instead of its own `deployment.target_speed_share`; with --dry-run only, since the
    /// certificate a policy file carries is measured under its own.
    #[arg(long, requires = "dry_run")]
    target_speed_share: Option<f64>,
    /// Measure on other simulator parameters (`[sim.robot]`, `[sim.sim]`, as for `eval`) over
    /// the policy's robot profile, refused where they contradict it; with --dry-run only, since
    /// the certificate a policy file carries is measured on its own profile.
    #[arg(long, requires = "dry_run")]
    config: Option<PathBuf>,
    /// Also drive robots through the real `gateway` and `emulate-robot` processes (HMAC link,
    /// real time) and set their runs beside the in-process runs of the same robots.
    #[arg(long)]
    real_path: bool,
    /// Also write every run the certificate judged (cell, robot, base, run, distance, faces,
    /// lateral offset; JSON) to this file, atomically.
    #[arg(long)]
    runs_out: Option<PathBuf>,
    /// --real-path: robots per cell (the first of the certificate's).
    #[arg(long, default_value_t = 10, requires = "real_path")]
    real_robots: usize,
    /// --real-path: the bases every robot starts from.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0,10",
        requires = "real_path"
    )]
    real_bases: Vec<usize>,
    /// --real-path: robots driven at once (each a gateway and an emulator).
    #[arg(long, default_value_t = 8, requires = "real_path")]
    pairs: usize,
    /// --real-path: where the robots' files and the comparison go.
    #[arg(long, default_value = "certify-real-path", requires = "real_path")]
    out: PathBuf,
}

pub fn certify(a: CertifyArgs) -> Result<()> {
    let mut policy = a.policy_file.load(&a.policy)?;
    let sim = policy_file::sim_for_policy(&policy, &a.policy, a.config.as_deref())?;
    let deployment = policy_file::deployment_for_policy(&policy, a.target_speed_share)?;
    let settings = CertificateConfig {
        robots_per_cell: a.robots,
        runs_per_robot: a.runs,
        action_noise: a.action_noise,
        seconds: a.seconds,
        ..CertificateConfig::default()
    };
    // The flags are the user's words for the settings.
    settings.validate().map_err(|e| {
        let flag = match e.field.as_str() {
            "certificate.action_noise" => "--action-noise",
            "certificate.seconds" => "--seconds",
            "certificate.robots_per_cell" => "--robots",
            "certificate.runs_per_robot" => "--runs",
            _ => return e,
        };
        tt4_shared::params::ParamError {
            field: flag.into(),
            ..e
        }
    })?;
    let default_seconds = CertificateConfig::default().seconds;
    if settings.seconds != default_seconds && !a.dry_run {
        anyhow::bail!(
            "--seconds {}: the certificate a policy file carries is measured on {default_seconds}-s \
             runs, as on the robot; measure shorter runs with --dry-run",
            settings.seconds
        );
    }
    if settings.robots_per_cell == 0 {
        anyhow::bail!("--robots = 0: a certificate needs at least one robot per cell");
    }
    // Refused before minutes of runs, not after.
    if let Some(path) = &a.runs_out {
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
        if dir.is_some_and(|d| !d.is_dir()) {
            anyhow::bail!(
                "--runs-out {}: its directory does not exist",
                path.display()
            );
        }
    }
    let hand = eval::evaluate(
        &ControllerSpec::Hand,
        &sim.for_baselines(),
        settings.seconds,
        a.seed,
    )?;
    let (c, runs) = certificate::certify_runs(
        &sim,
        &policy,
        &settings,
        &deployment,
        a.seed,
        hand.mean_distance_m,
    )?;
    println!("{}", c.table());
    if let Some(path) = &a.runs_out {
        let cells: Vec<&str> = certificate::bar_cells().iter().map(|c| c.1).collect();
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "policy": a.policy,
            "seed": a.seed,
            "how": c.how,
            "nominal_m": c.nominal_m,
            "cells": cells,
            "runs": runs,
        }))?;
        tt4_shared::run::write_atomic(path, text.as_bytes())
            .with_context(|| format!("{}: cannot write the runs", path.display()))?;
        println!("wrote {} runs to {}", runs.len(), path.display());
    }
    if a.real_path {
        real_path(&a, &sim, &policy, &settings, &deployment, c.nominal_m)?;
    }
    if !a.dry_run {
        policy.certificate = Some(c);
        policy.save(&a.policy)?;
        println!("wrote the certificate into {}", a.policy.display());
    }
    Ok(())
}

/// `--real-path`: the first robots of each cell through the real processes, beside the same
/// robots in process; `<out>/real-path.{json,md}`.
fn real_path(
    a: &CertifyArgs,
    sim: &tt4_shared::params::SimConfig,
    policy: &tt4_shared::mlp::MlpPolicy,
    settings: &CertificateConfig,
    deployment: &DeploymentConfig,
    nominal_m: f64,
) -> Result<()> {
    for &b in &a.real_bases {
        if !tt4_shared::geometry::BELT.contains(&b) {
            anyhow::bail!(
                "--real-bases: {b} is not a belt base ({:?})",
                tt4_shared::geometry::BELT
            );
        }
    }
    std::fs::create_dir_all(&a.out)?;
    let t0 = std::time::Instant::now();
    let robots = CertificateConfig {
        robots_per_cell: a.real_robots,
        runs_per_robot: 1,
        ..settings.clone()
    };
    let in_process: Vec<_> =
        certificate::measure_runs(sim, policy, &robots, deployment, a.seed, &a.real_bases)?
            .into_iter()
            .filter(|r| r.cell.is_some())
            .collect();
    let real = real_path::RealPath {
        exe: std::env::current_exe()?,
        policy: &a.policy,
        sim,
        run_seed: a.seed,
        robots_per_cell: a.real_robots,
        bases: &a.real_bases,
        seconds: settings.seconds,
        action_noise: settings.action_noise,
        target_speed_share: a.target_speed_share,
        pairs: a.pairs,
        work: &a.out,
    }
    .run()?;
    let table = real_path::compare(&real, &in_process, nominal_m);
    let md = format!(
        "# {} through the real processes\n\n{} robots per cell from bases {:?}, {} s each, \
         calibrated, at the gateway's default noise; shares of the in-process nominal mean run \
         ({nominal_m:.2} m). {:.0} s wall.\n\n{table}",
        a.policy.display(),
        a.real_robots,
        a.real_bases,
        settings.seconds,
        t0.elapsed().as_secs_f64()
    );
    println!("{md}");
    let json = serde_json::json!({
        "policy": a.policy.display().to_string(),
        "nominal_m": nominal_m,
        "in_process": in_process,
        "real": real,
    });
    tt4_shared::run::write_atomic(
        &a.out.join("real-path.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    tt4_shared::run::write_atomic(&a.out.join("real-path.md"), md.as_bytes())?;
    Ok(())
}
