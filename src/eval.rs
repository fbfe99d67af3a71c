//! Evaluation of controllers: fixed-length rollouts from each of the six belt bases (the paper's
//! Fig. 4), in parallel over bases, and the JSON/table report shared by `eval`, `sim` and `up`.

use anyhow::{Result, bail};
use rayon::prelude::*;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;
use tt4_shared::controller::Controller;
use tt4_shared::controller::hand::HandEngineered;
use tt4_shared::controller::policy::PolicyController;
use tt4_shared::evaluation;
use tt4_shared::geometry::BELT;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::rollout::RolloutSummary;
use tt4_shared::sim::Simulator;

/// Which controller to run.
#[derive(Clone, Debug)]
pub enum ControllerSpec {
    Hand,
    Lqr,
    /// A saved policy, loaded (and its digest verified) once, and the file it came from.
    Policy(PathBuf, Arc<MlpPolicy>),
}

impl ControllerSpec {
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "hand" => Ok(Self::Hand),
            "lqr" => Ok(Self::Lqr),
            other => bail!("unknown controller {other:?}; known: hand, lqr (or --policy FILE)"),
        }
    }

    /// The saved policy at `path` (its digest verified).
    pub fn policy(path: PathBuf) -> Result<Self> {
        let policy = MlpPolicy::load_saved(&path)?;
        Ok(Self::Policy(path, Arc::new(policy)))
    }

    pub fn label(&self) -> String {
        match self {
            Self::Hand => "hand".into(),
            Self::Lqr => "lqr".into(),
            Self::Policy(p, _) => format!("policy:{}", p.display()),
        }
    }

    /// A controller for `base` and the observation space it reads.
    pub fn build(
        &self,
        config: &SimConfig,
        base: usize,
    ) -> Result<(Box<dyn Controller + Send>, ObservationSpace)> {
        match self {
            Self::Hand => Ok((
                Box::new(HandEngineered::new(config)),
                ObservationSpace::acc6(),
            )),
            Self::Lqr => Ok((
                Box::new(tt4_learner::lqr::LqrController::for_base(config, base)?),
                ObservationSpace::acc6(),
            )),
            Self::Policy(_, policy) => Ok((
                Box::new(PolicyController::new((**policy).clone())),
                policy.obs_space().clone(),
            )),
        }
    }
}

/// One rollout of `seconds` from `base`.
pub fn run_from_base(
    spec: &ControllerSpec,
    config: &SimConfig,
    base: usize,
    seconds: f64,
    seed: u64,
) -> Result<RolloutSummary> {
    run_from_base_observed(spec, config, base, seconds, seed, &mut |_, _| {})
}

/// [`run_from_base`], showing `observe` the simulator at every control step
/// ([`evaluation::from_base`]); `render` draws its frames from there.
pub fn run_from_base_observed(
    spec: &ControllerSpec,
    config: &SimConfig,
    base: usize,
    seconds: f64,
    seed: u64,
    observe: &mut dyn FnMut(usize, &Simulator),
) -> Result<RolloutSummary> {
    let (mut controller, obs) = spec.build(config, base)?;
    Ok(evaluation::from_base(
        config,
        base,
        seconds,
        seed,
        controller.as_mut(),
        &obs,
        observe,
    )?)
}

#[derive(Clone, Debug, Serialize)]
pub struct BaseResult {
    pub base: usize,
    pub distance_m: f64,
    pub transitions: usize,
    pub faces: Vec<usize>,
    pub invalid: Option<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub controller: String,
    pub seconds: f64,
    pub terrain: String,
    pub bases: Vec<BaseResult>,
    pub mean_distance_m: f64,
    pub std_distance_m: f64,
}

/// Runs `spec` from each belt base for `seconds`.
pub fn evaluate(
    spec: &ControllerSpec,
    config: &SimConfig,
    seconds: f64,
    seed: u64,
) -> Result<EvalReport> {
    let bases: Vec<BaseResult> = BELT
        .par_iter()
        .map(|&base| {
            let r = run_from_base(spec, config, base, seconds, seed)?;
            Ok(BaseResult {
                base,
                distance_m: r.distance_m,
                transitions: r.transitions(),
                faces: r.faces,
                invalid: r.invalid.map(|i| i.describe().to_string()),
            })
        })
        .collect::<Result<_>>()?;
    let n = bases.len() as f64;
    let mean = bases.iter().map(|b| b.distance_m).sum::<f64>() / n;
    let var = bases
        .iter()
        .map(|b| (b.distance_m - mean).powi(2))
        .sum::<f64>()
        / n;
    Ok(EvalReport {
        controller: spec.label(),
        seconds,
        terrain: format!("{:?}", config.sim.terrain.kind).to_lowercase(),
        bases,
        mean_distance_m: mean,
        std_distance_m: var.sqrt(),
    })
}

impl EvalReport {
    /// A human-readable table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "controller {} · {} s · {} ground\n base | distance (m) | transitions | note\n",
            self.controller, self.seconds, self.terrain
        );
        for b in &self.bases {
            s += &format!(
                " {:>4} | {:>12.3} | {:>11} | {}\n",
                b.base,
                b.distance_m,
                b.transitions,
                b.invalid.as_deref().unwrap_or("")
            );
        }
        s += &format!(
            " mean | {:>12.3} ± {:.3} (std over bases)\n",
            self.mean_distance_m, self.std_distance_m
        );
        s
    }
}
