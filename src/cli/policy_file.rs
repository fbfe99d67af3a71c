//! How every command that runs a saved policy reads it: the digest verified (or an old file let
//! in by `--accept-undigested-policy`, with a warning), and the robot it runs on taken from the
//! policy's robot profile, with `--config` layered on top and refused where it contradicts the
//! profile (the rest-length window, the control period, the observation space).

use anyhow::{Result, bail};
use clap::Args;
use std::path::Path;
use tt4_shared::config::TrainConfig;
use tt4_shared::mlp::{DeploymentConfig, Integrity, MlpPolicy, RobotProfile, Undigested};
use tt4_shared::params::SimConfig;

/// The flag of the commands that load a policy file.
#[derive(Args, Clone, Debug, Default)]
pub struct PolicyFileArgs {
    /// Load a policy file that has no digest (written before policy files carried one): its
    /// weights cannot be verified.
    #[arg(long)]
    pub accept_undigested_policy: bool,
}

impl PolicyFileArgs {
    /// The policy at `path`, its digest verified.
    pub fn load(&self, path: &Path) -> Result<MlpPolicy> {
        let undigested = if self.accept_undigested_policy {
            Undigested::Accept
        } else {
            Undigested::Refuse
        };
        let (policy, integrity) = MlpPolicy::load_saved_with(path, undigested)?;
        if integrity == Integrity::Undigested {
            eprintln!(
                "WARNING: {}: no digest; loaded unverified (--accept-undigested-policy)",
                path.display()
            );
        }
        Ok(policy)
    }
}

/// The simulator `policy` (read from `path`) runs on: its robot profile, with `file`'s
/// `[sim.*]` tables on top. A file that sets the window, the control period or the observation
/// space to something else than the profile is refused, naming both. A policy without a profile
/// (an older file) runs on the embedded defaults with `file` on top, and a warning.
pub fn sim_for_policy(policy: &MlpPolicy, path: &Path, file: Option<&Path>) -> Result<SimConfig> {
    let Some(profile) = &policy.profile else {
        eprintln!(
            "WARNING: {}: carries no robot profile; running it on {}",
            path.display(),
            file.map_or("the embedded defaults".into(), |f| format!(
                "{} over the embedded defaults",
                f.display()
            ))
        );
        return match file {
            Some(f) => Ok(super::read_config(f)?.sim),
            None => Ok(TrainConfig::default().sim),
        };
    };
    let Some(file) = file else {
        return Ok(profile.sim.clone());
    };
    let base = TrainConfig {
        sim: profile.sim.clone(),
        obs_space: policy.obs_space().clone(),
        ..TrainConfig::default()
    };
    let text = std::fs::read_to_string(file)
        .map_err(|e| anyhow::anyhow!("{}: cannot read: {e}", file.display()))?;
    let config = TrainConfig::from_toml_str_over(&text, file, &base)
        .map_err(|e| super::with_spelling_hint(file, e.into()))?;
    let mut contradictions = profile.contradictions(&config.sim);
    if config.obs_space != *policy.obs_space() {
        contradictions.push(format!(
            "obs_space = {} (the policy's: {})",
            config.obs_space,
            policy.obs_space()
        ));
    }
    refuse_contradictions(&contradictions, file, path, profile)?;
    Ok(config.sim)
}

/// How `policy` runs on the robot: its profile's deployment (none for a file without a
/// profile), or `--target-speed-share` `share` instead where given.
pub fn deployment_for_policy(policy: &MlpPolicy, share: Option<f64>) -> Result<DeploymentConfig> {
    let own = policy
        .profile
        .as_ref()
        .map_or_else(DeploymentConfig::none, |p| p.deployment);
    let Some(share) = share else {
        return Ok(own);
    };
    let given = DeploymentConfig {
        target_speed_share: share,
    };
    given
        .validate()
        .map_err(|e| anyhow::anyhow!("--target-speed-share {share}: {}", e.why))?;
    if given != own {
        eprintln!(
            "WARNING: --target-speed-share {share}: the policy's own is {} ({}); its \
             certificate does not cover this",
            own.target_speed_share,
            own.describe()
        );
    }
    Ok(given)
}

/// `Err` naming `file`, what of it contradicts the profile of the policy at `path`, and that
/// profile, unless `contradictions` is empty.
pub fn refuse_contradictions(
    contradictions: &[String],
    file: &Path,
    path: &Path,
    profile: &RobotProfile,
) -> Result<()> {
    if contradictions.is_empty() {
        return Ok(());
    }
    bail!(
        "{}: {} contradicts the policy {}, trained for {}; drop the setting or run a policy \
         trained for that robot",
        file.display(),
        contradictions.join(", "),
        path.display(),
        profile.describe()
    )
}

/// What the gateway says of a policy before it drives a robot with it: the robot it was trained
/// for and its certificate's verdict, with a loud warning when it has none or failed it. Returns
/// the lines printed.
pub fn announce(policy: &MlpPolicy, path: &Path) -> Vec<String> {
    let mut lines = Vec::new();
    if let Some(profile) = &policy.profile {
        lines.push(format!(
            "policy {}: trained for {}",
            path.display(),
            profile.describe()
        ));
    }
    lines.push(match &policy.certificate {
        Some(c) if c.passed => format!(
            "policy {}: certified deployable: {} (nominal {:.2} m a run, {:.2}× the hand gait)",
            path.display(),
            c.verdict(),
            c.nominal_m,
            c.hand_ratio
        ),
        Some(c) => format!(
            "WARNING: policy {} FAILED its certificate: {}. It may stall or turn on a robot that \
             is not its model.",
            path.display(),
            c.verdict()
        ),
        None => format!(
            "WARNING: policy {} has NO certificate: nothing says it keeps rolling on a robot that \
             is not its model (`up` certifies the policy it writes; `[certificate]`).",
            path.display()
        ),
    });
    for l in &lines {
        eprintln!("{l}");
    }
    lines
}
