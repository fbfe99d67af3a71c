//! Evaluation rollouts: a controller run noise-free for a fixed time from a settled base face
//! (belt heading +x), scored by the paper's cost — the paper's Fig. 4 protocol. The one evaluator
//! behind `up`'s results, `eval`, `sim`, `render` and the studies.

use crate::calibration::{Calibrated, Calibration};
use crate::controller::Controller;
use crate::controller::policy::PolicyController;
use crate::controller::rate::{RateLimited, TargetRate};
use crate::cost::{CostParams, StepCost};
use crate::mlp::MlpPolicy;
use crate::obs::ObservationSpace;
use crate::params::{ParamError, SimConfig};
use crate::randomization::Perturbation;
use crate::rollout::{Rollout, RolloutOptions, RolloutSummary};
use crate::seed::rollout_rng;
use crate::sim::Simulator;
use crate::sim::start::HEADING;

/// The action noise a policy runs with on the robot unless told otherwise (units of the
/// policy's σ): the gateway's default and the certificate's. Measured in simulation (`study
/// robustness --calibrate --action-noise S`, 30 drawn robots per fault): at 0.25 σ the embedded
/// defaults' policy, calibrated, keeps ≥ 70 % of its nominal distance on every robot at 100 ms of
/// latency, ±20 % motor spread, 5 % asymmetry and the three together; at its mean 34 of 155
/// robots of seeds 0–4 fall below 70 % against 13 — the mean action stalls on some robots where
/// a little noise rolls on.
pub const DEFAULT_ACTION_NOISE: f64 = 0.25;

/// The cost of the paper: CoM velocity along the heading (the default [`CostParams`]).
pub fn heading_cost(config: &SimConfig) -> StepCost {
    StepCost {
        params: CostParams::default(),
        heading: HEADING,
        u_nominal: config.robot.nominal_rest_length_m(),
    }
}

/// `controller` (reading `obs`) for `seconds` from `base`, showing `observe` the simulator at
/// every control step. The stream (seed, iteration u64::MAX, base) is drawn from but unused: the
/// rollout is noise-free.
pub fn from_base(
    config: &SimConfig,
    base: usize,
    seconds: f64,
    seed: u64,
    controller: &mut dyn Controller,
    obs: &ObservationSpace,
    observe: &mut dyn FnMut(usize, &Simulator),
) -> Result<RolloutSummary, ParamError> {
    let (mut sim, opts, mut rng, cost) = from_base_setting(config, base, seconds, seed)?;
    Ok(Rollout::new(obs, &cost, opts)
        .observed(observe)
        .run(&mut sim, controller, &mut rng))
}

/// What every evaluation rollout from `base` starts with: the settled robot, `seconds` of
/// noise-free control steps, the stream (seed, iteration u64::MAX, base) and the paper's cost.
fn from_base_setting(
    config: &SimConfig,
    base: usize,
    seconds: f64,
    seed: u64,
) -> Result<(Simulator, RolloutOptions, impl rand::Rng, StepCost), ParamError> {
    let sim = Simulator::settled_on(config, base)?;
    let opts = RolloutOptions {
        steps: (seconds / config.sim.control_period_s).round() as usize,
        obs_noise_std: 0.0,
    };
    Ok((
        sim,
        opts,
        rollout_rng(seed, u64::MAX, base as u64, 0),
        heading_cost(config),
    ))
}

/// How a policy runs on a robot, as the gateway runs it: with `action_noise` 0 it acts with its
/// mean; with s > 0 it samples N(f_θ(o), (s·σ)²), the white noise drawn per step from the
/// rollout's stream; with a `calibration` its commands go through that cable correction, and
/// with a `target_rate` the corrected commands move no faster than it allows.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Deployment {
    pub action_noise: f64,
    pub calibration: Option<Calibration>,
    pub target_rate: Option<TargetRate>,
}

impl Deployment {
    /// `policy` as this deployment runs it: sampled at `action_noise`, its commands through the
    /// calibration's correction where there is one, then the target rate limit.
    pub fn controller(&self, policy: &MlpPolicy) -> Box<dyn Controller> {
        let acting = PolicyController::with_noise(policy.clone(), self.action_noise);
        let corrected: Box<dyn Controller> = match &self.calibration {
            Some(c) => Box::new(Calibrated::new(
                acting,
                c.clone(),
                policy.obs_space().clone(),
            )),
            None => Box::new(acting),
        };
        match &self.target_rate {
            Some(rate) => Box::new(RateLimited::new(corrected, rate.clone())),
            None => corrected,
        }
    }
}

/// `policy` for `seconds` from `base` on the robot `perturbation` describes, run as
/// `deployment` says ([`controller_on_robot`]).
pub fn policy_on_robot(
    config: &SimConfig,
    policy: &MlpPolicy,
    base: usize,
    seconds: f64,
    seed: u64,
    perturbation: &Perturbation,
    deployment: &Deployment,
) -> Result<RolloutSummary, ParamError> {
    let mut controller = deployment.controller(policy);
    controller_on_robot(
        config,
        controller.as_mut(),
        policy.obs_space(),
        base,
        seconds,
        seed,
        perturbation,
    )
}

/// `controller` (reading `obs`) for `seconds` from `base` on the robot `perturbation` describes
/// (its masses, cables, motors, control delay and sensors; [`Perturbation::build`] re-settles
/// it). The noise stream (seed, iteration u64::MAX, base) is the same for every robot (common
/// random numbers across the draws of a study).
pub fn controller_on_robot(
    config: &SimConfig,
    controller: &mut dyn Controller,
    obs: &ObservationSpace,
    base: usize,
    seconds: f64,
    seed: u64,
    perturbation: &Perturbation,
) -> Result<RolloutSummary, ParamError> {
    let (settled, opts, mut rng, cost) = from_base_setting(config, base, seconds, seed)?;
    let mut sim = perturbation.build(&settled);
    Ok(Rollout::new(obs, &cost, opts)
        .on_robot(perturbation)
        .run(&mut sim, controller, &mut rng))
}

/// The hand-engineered gait's mean distance (m) over `seconds` from each belt base, in the
/// rest-length window where it can roll ([`SimConfig::for_baselines`]), in parallel.
pub fn hand_gait_mean_m(config: &SimConfig, seconds: f64, seed: u64) -> Result<f64, ParamError> {
    use rayon::prelude::*;
    let baselines = config.for_baselines();
    let obs = ObservationSpace::acc6();
    let runs = crate::geometry::BELT
        .par_iter()
        .map(|&base| {
            let mut hand = crate::controller::hand::HandEngineered::new(&baselines);
            from_base(
                &baselines,
                base,
                seconds,
                seed,
                &mut hand,
                &obs,
                &mut |_, _| {},
            )
            .map(|s| s.distance_m)
        })
        .collect::<Result<Vec<f64>, ParamError>>()?;
    Ok(runs.iter().sum::<f64>() / runs.len() as f64)
}

/// `policy`'s mean action for `seconds` from each of `bases`, in parallel.
pub fn policy_from_bases(
    config: &SimConfig,
    policy: &MlpPolicy,
    bases: &[usize],
    seconds: f64,
    seed: u64,
) -> Result<Vec<RolloutSummary>, ParamError> {
    use rayon::prelude::*;
    let obs = policy.obs_space().clone();
    bases
        .par_iter()
        .map(|&base| {
            let mut controller = PolicyController::new(policy.clone());
            from_base(
                config,
                base,
                seconds,
                seed,
                &mut controller,
                &obs,
                &mut |_, _| {},
            )
        })
        .collect()
}
