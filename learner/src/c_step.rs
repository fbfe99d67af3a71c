//! The KL-constrained C-step of MDGPS (Algorithm 1, line 5; docs/algorithm.md, "C-step") and the
//! ε step-multiplier rule (line 7; "ε adjustment").
//!
//! The C-step minimises E\[ℓ\] subject to KL(p ‖ π̄) ≤ ε, where π̄ is the **linearised global
//! policy** (MDGPS) — not the previous local controller. It searches the dual
//! variable η: each trial runs the LQG backward pass on the augmented cost (C + ηM)/(η + ω), the
//! forward pass, and the trajectory KL; η moves by ×10 until the constraint is bracketed, then by
//! geometric bisection, until |KL − ε| < 0.1 ε.
//!
//! Decisions on the reference's quirks (cbfinn/gps `TrajOptLQRPython.update`):
//! - Kept: the bracket [1e-8, 1e16] from the traj-opt config (ALG's `min_eta` = 1e-5 is unused
//!   there too); the Cholesky-failure rule η ← η₀ + δ, δ doubling from 1e-4, restarting the whole
//!   pass and giving up at η ≥ 1e16; bracket updates use the η actually used after that increase.
//! - Changed: when the search does not converge the reference returns the *next* trial η with the
//!   *last* controller; [`CStepResult::eta`] is always the η that produced the returned controller.
//! - Changed: once the bracket has shrunk below a 1 % ratio ([`ETA_BRACKET_STALL`]), e.g. when the
//!   KL is below ε even at η ≈ 1e-8 (inactive constraint), the search stops instead of repeating
//!   the same trial until the iteration limit.
//! - Changed: the step-multiplier clip [0.1, 5.0] is hard-coded in the reference while ALG's
//!   `min_mult`/`max_mult` are ignored; here they are [`CStepConfig`] fields with those defaults.

use crate::cost_expansion::QuadraticCost;
use crate::dynamics::LinearDynamics;
use crate::kl::{KlPenalty, trajectory_kl};
use crate::lqg::{
    Augmentation, LqgError, LqgWorkspace, TrajectoryMarginals, backward_into, forward, forward_into,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tt4_shared::linear_gaussian::LinearGaussian;

// C-step and step-size settings; defined with the configuration (its `[c_step]` table), where
// each field's meaning and the reference defaults are documented.
pub use tt4_shared::config::CStepParams as CStepConfig;
pub use tt4_shared::config::StepRule;

/// Why a C-step failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CStepError {
    #[error("Q_uu stayed indefinite until η = {eta:e}{}", if *.nan_dynamics { " (dynamics contain NaN/inf)" } else { "" })]
    /// `nan_dynamics`: the fitted dynamics contain NaN or inf (the likely cause).
    EtaDiverged { eta: f64, nan_dynamics: bool },
    #[error(transparent)]
    Lqg(#[from] LqgError),
    #[error("invalid C-step input: {0}")]
    Input(String),
}

/// Result of one C-step for one condition.
#[derive(Clone, Debug)]
pub struct CStepResult {
    pub controller: LinearGaussian,
    /// The η that produced `controller` (carry it to the next iteration's `eta_init`).
    pub eta: f64,
    /// KL(controller ‖ target) under the controller's marginals.
    pub kl: f64,
    /// Dual iterations run.
    pub iterations: usize,
    /// Backward passes run, including restarts after Cholesky failures.
    pub backward_passes: usize,
    /// |KL − ε| < tolerance · ε was reached.
    pub converged: bool,
    /// Laplace estimate of the controller's total cost (the step rule's "predicted" cost).
    pub expected_cost: f64,
}

/// A backward pass that raises η on a Cholesky failure: η ← η₀ + δ, δ ← 2δ, whole pass
/// restarted. Returns the η used and the number of passes run.
pub fn backward_with_recovery(
    dynamics: &LinearDynamics,
    cost: &QuadraticCost,
    penalty: &KlPenalty,
    eta0: f64,
    config: &CStepConfig,
    out: &mut LinearGaussian,
    ws: &mut LqgWorkspace,
) -> Result<(f64, usize), CStepError> {
    let (mut eta, mut delta, mut passes) = (eta0, config.eta_failure_delta, 0);
    loop {
        passes += 1;
        let aug = Augmentation::new(penalty, eta, config.max_ent);
        match backward_into(dynamics, cost, Some(&aug), out, ws) {
            Ok(()) => return Ok((eta, passes)),
            Err(LqgError::NotPositiveDefinite { .. }) => {
                eta = eta0 + delta;
                delta *= 2.0;
                if eta >= config.eta_failure_limit {
                    let nan_dynamics = dynamics.fm.iter().any(|f| !f.is_all_finite())
                        || dynamics.fv.iter().any(|f| !f.is_all_finite());
                    return Err(CStepError::EtaDiverged { eta, nan_dynamics });
                }
            }
            Err(e) => return Err(e.into()),
        }
    }
}

/// The search stops once max_eta / min_eta falls below this: further trials would repeat
/// (numerically) the same η. In practice this is the inactive constraint (KL < ε at η ≈ min_eta).
pub const ETA_BRACKET_STALL: f64 = 1.01;

/// The η bracket of the dual search.
#[derive(Clone, Copy, Debug)]
pub struct EtaBracket {
    pub min_eta: f64,
    pub max_eta: f64,
}

impl EtaBracket {
    /// Updates the bracket with the η just used and KL − ε, and returns the next trial η:
    /// KL too small (η too big) → ×0.1 until bracketed; KL too big → ×10; then √(min·max).
    pub fn next(&mut self, eta_used: f64, kl_minus_eps: f64) -> f64 {
        if kl_minus_eps < 0.0 {
            self.max_eta = eta_used;
            (self.min_eta * self.max_eta).sqrt().max(0.1 * self.max_eta)
        } else {
            self.min_eta = eta_used;
            let mid = (self.min_eta * self.max_eta).sqrt();
            mid.min(10.0 * self.min_eta)
        }
    }
}

/// One KL-constrained C-step: the controller minimising the expected quadratic cost under
/// `dynamics` subject to KL(· ‖ `target`) ≈ `epsilon`, starting the η search at `eta_init`.
pub fn c_step(
    target: &LinearGaussian,
    dynamics: &LinearDynamics,
    cost: &QuadraticCost,
    epsilon: f64,
    eta_init: f64,
    config: &CStepConfig,
) -> Result<CStepResult, CStepError> {
    if !(epsilon > 0.0 && eta_init > 0.0 && eta_init.is_finite()) {
        return Err(CStepError::Input(format!("ε = {epsilon}, η₀ = {eta_init}")));
    }
    let (nx, nu) = (cost.dim_x, cost.dim_u);
    let penalty = KlPenalty::new(target);
    let mut ws = LqgWorkspace::new(nx, nu);
    let mut controller = target.clone();
    let mut marginals = TrajectoryMarginals::zeros(cost.horizon, nx + nu);
    let (min_eta, max_eta) = (config.min_eta, config.max_eta);
    let mut bracket = EtaBracket { min_eta, max_eta };
    let mut eta = eta_init.clamp(config.min_eta, config.max_eta);
    let (mut eta_used, mut kl, mut passes, mut iterations, mut converged) = (eta, 0.0, 0, 0, false);
    while iterations < config.max_iterations {
        iterations += 1;
        let (used, p) = backward_with_recovery(
            dynamics,
            cost,
            &penalty,
            eta,
            config,
            &mut controller,
            &mut ws,
        )?;
        eta_used = used;
        passes += p;
        forward_into(&controller, dynamics, &mut marginals);
        kl = trajectory_kl(&marginals, &controller, target);
        let con = kl - epsilon;
        if con.abs() < config.kl_tolerance * epsilon {
            converged = true;
            break;
        }
        eta = bracket.next(eta_used, con);
        if bracket.max_eta < ETA_BRACKET_STALL * bracket.min_eta {
            break;
        }
    }
    let expected_cost = cost.expected_per_step(&marginals).iter().sum();
    Ok(CStepResult {
        controller,
        eta: eta_used,
        kl,
        iterations,
        backward_passes: passes,
        converged,
        expected_cost,
    })
}

/// The inputs of one condition's C-step.
#[derive(Clone, Copy, Debug)]
pub struct CStepProblem<'a> {
    pub target: &'a LinearGaussian,
    pub dynamics: &'a LinearDynamics,
    pub cost: &'a QuadraticCost,
    pub epsilon: f64,
    pub eta_init: f64,
}

/// C-steps of all conditions, in parallel with rayon (faer stays sequential inside each).
pub fn c_step_conditions(
    problems: &[CStepProblem],
    config: &CStepConfig,
) -> Vec<Result<CStepResult, CStepError>> {
    problems
        .par_iter()
        .map(|p| c_step(p.target, p.dynamics, p.cost, p.epsilon, p.eta_init, config))
        .collect()
}

/// Laplace estimate of the total expected cost of `controller` under `dynamics` and `cost`.
pub fn laplace_cost(
    controller: &LinearGaussian,
    dynamics: &LinearDynamics,
    cost: &QuadraticCost,
) -> f64 {
    let marginals = forward(controller, dynamics);
    cost.expected_per_step(&marginals).iter().sum()
}

/// The five cost totals of the step rule, each averaged over conditions (docs/algorithm.md,
/// "ε adjustment").
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepAdjustCosts {
    /// Laplace cost of last iteration's policy linearisation, under last iteration's model.
    pub prev_laplace: f64,
    /// Mean sample cost of last iteration.
    pub prev_mc: f64,
    /// Laplace cost of last iteration's C-step controller, under last iteration's model.
    pub prev_predicted: f64,
    /// Laplace cost of this iteration's policy linearisation, under this iteration's model.
    pub cur_laplace: f64,
    /// Mean sample cost of this iteration.
    pub cur_mc: f64,
}

/// The MDGPS ε rule: model the improvement as quadratic in the KL step and move to its maximum,
/// new_mult = predicted / (2·max(1e-4, predicted − actual)), clipped to [min_mult, max_mult], then
/// step_mult · new_mult clipped to [min_step_mult, max_step_mult]. Returns the new step_mult.
pub fn adjust_step_multiplier(
    step_mult: f64,
    costs: &StepAdjustCosts,
    config: &CStepConfig,
) -> f64 {
    let (prev, cur) = match config.step_rule {
        StepRule::Laplace => (costs.prev_laplace, costs.cur_laplace),
        StepRule::MonteCarlo => (costs.prev_mc, costs.cur_mc),
    };
    let (predicted, actual) = (prev - costs.prev_predicted, prev - cur);
    let new_mult = (predicted / (2.0 * (predicted - actual).max(1e-4)))
        .clamp(config.min_mult, config.max_mult);
    (new_mult * step_mult).clamp(config.min_step_mult, config.max_step_mult)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kl::tests::{rand_col, random_controller, random_dynamics, random_spd};
    use crate::lqg::backward;
    use faer::Mat;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// A condition whose cost optimum is far from the KL target, so the constraint is active.
    fn problem(seed: u64) -> (LinearGaussian, LinearDynamics, QuadraticCost) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (nx, nu, horizon) = (6, 3, 10);
        let dynamics = random_dynamics(&mut rng, horizon, nx, nu);
        let target = random_controller(&mut rng, horizon, nx, nu);
        let mut cost = QuadraticCost::zeros(horizon, nx, nu);
        for t in 0..horizon {
            cost.lxx[t] = random_spd(&mut rng, nx, 0.5);
            cost.luu[t] = random_spd(&mut rng, nu, 0.1);
            cost.lx[t] = rand_col(&mut rng, nx, 2.0);
            cost.lu[t] = rand_col(&mut rng, nu, 2.0);
        }
        (target, dynamics, cost)
    }

    #[test]
    fn dual_search_meets_the_kl_budget() {
        let (target, dynamics, cost) = problem(20);
        let unconstrained = backward(&dynamics, &cost, None).unwrap();
        let kl_free = trajectory_kl(&forward(&unconstrained, &dynamics), &unconstrained, &target);
        let epsilon = 2.0;
        assert!(
            kl_free > 10.0 * epsilon,
            "constraint must be active (free KL {kl_free})"
        );
        let config = CStepConfig::default();
        let r = c_step(&target, &dynamics, &cost, epsilon, 1.0, &config).unwrap();
        assert!(r.converged, "{r:?}");
        assert!((r.kl - epsilon).abs() < 0.1 * epsilon, "KL {}", r.kl);
        assert!(r.iterations > 1 && r.backward_passes >= r.iterations);
        // The returned KL and expected cost belong to the returned controller.
        let marg = forward(&r.controller, &dynamics);
        assert!((trajectory_kl(&marg, &r.controller, &target) - r.kl).abs() < 1e-9);
        assert!((laplace_cost(&r.controller, &dynamics, &cost) - r.expected_cost).abs() < 1e-9);
        // Trading KL for cost: the constrained controller beats the target on expected cost.
        assert!(r.expected_cost < laplace_cost(&target, &dynamics, &cost));
    }

    #[test]
    fn bracket_reproduces_the_reference_trace() {
        // The reference's trace for KL − ε of signs −, −, −, +, + (docs/algorithm.md, "C-step"):
        // η = 1 → 0.1 → 0.01 → 0.001 → 0.00316 → 0.005623.
        let mut b = EtaBracket {
            min_eta: 1e-8,
            max_eta: 1e16,
        };
        let mut eta = 1.0;
        let mut trace = vec![eta];
        for con in [-1.0, -1.0, -1.0, 1.0, 1.0] {
            eta = b.next(eta, con);
            trace.push(eta);
        }
        let want = [1.0, 0.1, 0.01, 0.001, 0.0031623, 0.0056234];
        for (g, w) in trace.iter().zip(want) {
            assert!((g - w).abs() < 1e-5 * w, "{trace:?}");
        }
    }

    /// luu = −I against a target with P̄ = I: Q_uu at T−1 is (η − 1)/η · I, PD only for η > 1.
    fn indefinite_problem() -> (LinearGaussian, LinearDynamics, QuadraticCost) {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let (nx, nu, horizon) = (3, 2, 4);
        let dynamics = random_dynamics(&mut rng, horizon, nx, nu);
        let target = LinearGaussian::constant(horizon, nx, nu, &[0.1, -0.2], 1.0);
        let mut cost = QuadraticCost::zeros(horizon, nx, nu);
        cost.lxx = vec![Mat::identity(nx, nx); horizon];
        cost.luu = vec![-Mat::<f64>::identity(nu, nu); horizon];
        (target, dynamics, cost)
    }

    #[test]
    fn indefinite_quu_raises_eta_and_the_pass_recovers_or_fails_cleanly() {
        let (target, dynamics, cost) = indefinite_problem();
        let config = CStepConfig::default();
        let penalty = KlPenalty::new(&target);
        let (mut out, mut ws) = (target.clone(), LqgWorkspace::new(3, 2));
        let mut fails = |eta: f64| {
            let aug = Augmentation::new(&penalty, eta, 0.0);
            backward_into(&dynamics, &cost, Some(&aug), &mut target.clone(), &mut ws).is_err()
        };
        assert!(fails(1e-3));
        let mut ws = LqgWorkspace::new(3, 2);
        let (eta, passes) =
            backward_with_recovery(&dynamics, &cost, &penalty, 1e-3, &config, &mut out, &mut ws)
                .unwrap();
        assert!(eta > 1.0 && passes > 1, "η = {eta}, passes = {passes}");
        // η follows η₀ + δ·2^k: the first success is the first such value that is large enough.
        let k = passes as i32 - 2;
        assert!((eta - (1e-3 + 1e-4 * 2f64.powi(k))).abs() < 1e-12);
        assert!(fails(1e-3 + 1e-4 * 2f64.powi(k - 1)));
        assert!(out.cov().iter().all(|c| c.is_all_finite()) && out.chol_cov()[0][(0, 0)] > 0.0);
        // And the whole C-step recovers and meets its budget.
        let r = c_step(&target, &dynamics, &cost, 1.0, 1e-3, &config).unwrap();
        assert!(r.converged && r.eta > 1.0, "{r:?}");
        // A curvature no η below the failure limit can fix is an error, not a hang.
        let mut hopeless = cost.clone();
        hopeless.luu = vec![Mat::from_fn(2, 2, |i, j| if i == j { -1e20 } else { 0.0 }); 4];
        let err = c_step(&target, &dynamics, &hopeless, 1.0, 1.0, &config).unwrap_err();
        let CStepError::EtaDiverged { nan_dynamics, .. } = err else {
            panic!("{err}")
        };
        assert!(!nan_dynamics);
    }

    #[test]
    fn inactive_constraint_stops_at_the_lower_eta_bound() {
        let (target, dynamics, cost) = problem(22);
        let r = c_step(&target, &dynamics, &cost, 1e9, 1.0, &CStepConfig::default()).unwrap();
        assert!(!r.converged && r.kl < 1e9 && r.eta < 1.01e-8, "{r:?}");
        assert!(r.iterations < 50);
    }

    #[test]
    fn conditions_in_parallel_match_sequential_runs() {
        let probs: Vec<_> = (30..34).map(problem).collect();
        let config = CStepConfig::default();
        fn as_problem(p: &(LinearGaussian, LinearDynamics, QuadraticCost)) -> CStepProblem<'_> {
            let (target, dynamics, cost) = (&p.0, &p.1, &p.2);
            let (epsilon, eta_init) = (3.0, 1.0);
            CStepProblem {
                target,
                dynamics,
                cost,
                epsilon,
                eta_init,
            }
        }
        let problems: Vec<CStepProblem> = probs.iter().map(as_problem).collect();
        let par = c_step_conditions(&problems, &config);
        for (p, r) in problems.iter().zip(par) {
            let r = r.unwrap();
            let s = c_step(p.target, p.dynamics, p.cost, 3.0, 1.0, &config).unwrap();
            assert_eq!(r.eta, s.eta);
            assert_eq!(r.controller.gain, s.controller.gain);
        }
    }

    #[test]
    fn step_multiplier_follows_the_quadratic_improvement_model() {
        let config = CStepConfig::default();
        let costs = |prev_predicted: f64, cur_laplace: f64| StepAdjustCosts {
            prev_laplace: 10.0,
            prev_mc: 20.0,
            prev_predicted,
            cur_laplace,
            cur_mc: 19.0,
        };
        // Predicted 1, actual 0.5: new_mult = 1 / (2·0.5) = 1.
        assert!((adjust_step_multiplier(2.0, &costs(9.0, 9.5), &config) - 2.0).abs() < 1e-12);
        // Predicted 1, actual −1 (worse): 1 / (2·2) = 0.25.
        assert!((adjust_step_multiplier(2.0, &costs(9.0, 11.0), &config) - 0.5).abs() < 1e-12);
        // Actual = predicted: 1 / (2·1e-4) clipped to 5, then step_mult clipped to 10.
        assert!((adjust_step_multiplier(1.0, &costs(9.0, 9.0), &config) - 5.0).abs() < 1e-12);
        assert!((adjust_step_multiplier(3.0, &costs(9.0, 9.0), &config) - 10.0).abs() < 1e-12);
        // Monte-Carlo rule: predicted 20 − 9 = 11, actual 1: 11 / 20 = 0.55.
        let mc = CStepConfig {
            step_rule: StepRule::MonteCarlo,
            ..config.clone()
        };
        assert!((adjust_step_multiplier(1.0, &costs(9.0, 9.5), &mc) - 0.55).abs() < 1e-12);
        // Lower clip of the step multiplier.
        assert!((adjust_step_multiplier(0.011, &costs(9.0, 11.0), &config) - 0.01).abs() < 1e-15);
    }

    #[test]
    fn config_defaults_round_trip_and_reject_unknown_keys() {
        let c = CStepConfig::default();
        let json = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<CStepConfig>(&json).unwrap(), c);
        let partial: CStepConfig =
            serde_json::from_str(r#"{"kl_step": 1.0, "step_rule": "monte_carlo"}"#).unwrap();
        assert_eq!(partial.kl_step, 1.0);
        assert_eq!(partial.step_rule, StepRule::MonteCarlo);
        assert_eq!(partial.max_eta, 1e16);
        assert!(serde_json::from_str::<CStepConfig>(r#"{"kl_stepp": 1.0}"#).is_err());
        assert!((c.epsilon(1.0, 50) - 10.0).abs() < 1e-12);
    }
}
