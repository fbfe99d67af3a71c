//! The training conditions: where each condition's samples start (its base face settled, then its
//! warm-up), the initial local controller it is improved from, and the per-step cost it is scored
//! by. Every process rebuilds them from the configuration (and, for warm-ups, the policy) alone.

use super::SamplingError;
use crate::config::{InitGait, TrainConfig};
use crate::controller::Controller;
use crate::controller::hand::HandEngineered;
use crate::controller::policy::PolicyController;
use crate::cost::StepCost;
use crate::linear_gaussian::LinearGaussian;
use crate::mlp::MlpPolicy;
use crate::rollout::{Rollout, RolloutOptions, RolloutSummary};
use crate::sim::Simulator;
use crate::sim::start::HEADING;
use crate::state::{ACTION_DIM as DU, STATE_DIM as DX};
use crate::trajectory::Trajectory;

/// Control steps that condition `m` runs before its samples start (`warmup_steps`, 0 if absent).
pub fn warmup_steps(config: &TrainConfig, m: usize) -> usize {
    config.warmup_steps.get(m).copied().unwrap_or(0)
}

/// The per-step cost of every condition (the heading is world +x from every base).
pub fn step_cost(config: &TrainConfig) -> StepCost {
    StepCost {
        params: config.cost.clone(),
        heading: HEADING,
        u_nominal: config.sim.robot.nominal_rest_length_m(),
    }
}

/// The settled start of condition `m`: its base face, belt heading +x.
fn settled(config: &TrainConfig, m: usize) -> Result<Simulator, SamplingError> {
    let base = *config
        .conditions
        .get(m)
        .ok_or(SamplingError::NoCondition(m))?;
    Simulator::settled_on(&config.sim, base).map_err(|source| SamplingError::Start {
        condition: m,
        base,
        source,
    })
}

/// Runs `controller` on `sim` for `steps` control steps without noise; returns the summary and
/// the applied actions (steps × dU, row-major).
fn run_open(
    config: &TrainConfig,
    sim: &mut Simulator,
    controller: &mut dyn Controller,
    steps: usize,
) -> Result<(RolloutSummary, Vec<f64>), SamplingError> {
    let obs = config.observation_space();
    let mut traj = Trajectory::zeros(steps, obs.dim());
    let opts = RolloutOptions {
        steps,
        obs_noise_std: 0.0,
    };
    // Noise-free: the stream is drawn from but never used, so any fixed seed would do.
    let mut rng = crate::seed::rollout_rng(config.seed, u64::MAX, 0, 0);
    let cost = step_cost(config);
    let summary = Rollout::new(obs, &cost, opts)
        .recording(traj.buffers())
        .run(sim, controller, &mut rng);
    Ok((summary, traj.u))
}

/// The start state of condition `m`: its base face settled (belt heading +x), then
/// [`warmup_steps`] control steps of the hand gait (`policy` None: before the first S-step) or of
/// the policy's mean action — Zhang et al.'s "continue from the previous state" conditions, made
/// deterministic so that any process can rebuild them from the policy alone. A warm-up that blows
/// up falls back to the settled base.
pub fn start_state(
    config: &TrainConfig,
    m: usize,
    policy: Option<&MlpPolicy>,
) -> Result<Simulator, SamplingError> {
    let settled = settled(config, m)?;
    let steps = warmup_steps(config, m);
    if steps == 0 {
        return Ok(settled);
    }
    let mut sim = settled.clone();
    let mut controller: Box<dyn Controller> = match policy {
        None => Box::new(HandEngineered::new(&config.sim)),
        Some(p) => Box::new(PolicyController::new(p.clone())),
    };
    let (summary, _) = run_open(config, &mut sim, controller.as_mut(), steps)?;
    Ok(if summary.invalid.is_some() {
        settled
    } else {
        sim
    })
}

/// The initial local controller of condition `m`: K = 0, k_t = the open-loop gait's actions
/// (for the hand gait: its actions after the condition's warm-up, in the same run), Σ =
/// `init.variance_m2`·I.
pub fn initial_controller(config: &TrainConfig, m: usize) -> Result<LinearGaussian, SamplingError> {
    let t_ = config.horizon;
    let nominal = config.sim.robot.nominal_rest_length_m();
    let mut k = vec![nominal; t_ * DU];
    if config.init.gait == InitGait::Hand {
        let mut sim = settled(config, m)?;
        let warmup = warmup_steps(config, m);
        let mut hand = HandEngineered::new(&config.sim);
        let (summary, u) = run_open(config, &mut sim, &mut hand, warmup + t_)?;
        if let Some(why) = summary.invalid {
            return Err(SamplingError::InitialGait {
                condition: m,
                why: why.describe(),
            });
        }
        k.copy_from_slice(&u[warmup * DU..]);
    }
    let mut lg = LinearGaussian::constant(t_, DX, DU, &k[..DU], config.init.variance_m2);
    for (t, bias) in lg.bias.iter_mut().enumerate() {
        for i in 0..DU {
            bias[i] = k[t * DU + i];
        }
    }
    Ok(lg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    /// 2 conditions × T = 10.
    fn tiny_config() -> TrainConfig {
        TrainConfig {
            horizon: 10,
            samples_per_condition: 3,
            conditions: vec![0, 5],
            warmup_steps: vec![],
            hidden: vec![16, 16],
            ..TrainConfig::default()
        }
    }

    #[test]
    fn initial_controllers_replay_the_hand_gait_after_the_warm_up() {
        let mut config = tiny_config();
        config.warmup_steps = vec![0, 30];
        let nominal = config.sim.robot.nominal_rest_length_m();
        let lg = initial_controller(&config, 0).unwrap();
        assert!(lg.gain.iter().all(|k| k.norm_max() == 0.0));
        assert!((&lg.cov()[3] - 0.01 * Mat::<f64>::identity(DU, DU)).norm_max() < 1e-15);
        // From base 0 the gait contracts cable 16 (0 → 5 in the lookup table of shared::controller::hand) at once.
        assert_eq!(lg.bias[0][16], config.sim.robot.rest_length_min_m);
        assert!(
            (0..DU)
                .filter(|&i| i != 16)
                .all(|i| lg.bias[0][i] == nominal)
        );
        // The warmed-up condition continues the same run of the gait.
        let mut sim = Simulator::settled_on(&config.sim, 5).unwrap();
        let (_, u) =
            run_open(&config, &mut sim, &mut HandEngineered::new(&config.sim), 40).unwrap();
        let lg = initial_controller(&config, 1).unwrap();
        for t in 0..10 {
            assert!(
                (0..DU).all(|i| lg.bias[t][i] == u[(30 + t) * DU + i]),
                "t = {t}"
            );
        }
    }

    #[test]
    fn warm_up_conditions_start_where_the_warm_up_ends() {
        let mut config = tiny_config();
        config.warmup_steps = vec![0, 30];
        let settled = Simulator::settled_on(&config.sim, 5).unwrap();
        assert_eq!(
            start_state(&config, 0, None).unwrap().com(),
            Simulator::settled_on(&config.sim, 0).unwrap().com()
        );
        let warm = start_state(&config, 1, None).unwrap();
        let moved = geometry_distance(warm.com(), settled.com());
        assert!(
            moved > 0.01,
            "the hand gait moved the robot {moved} m in 3 s"
        );
        let mut sim = settled.clone();
        run_open(&config, &mut sim, &mut HandEngineered::new(&config.sim), 30).unwrap();
        assert_eq!(warm.com(), sim.com());
    }

    fn geometry_distance(a: [f64; 3], b: [f64; 3]) -> f64 {
        (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
    }
}
