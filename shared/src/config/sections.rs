//! The learner's settings tables of [`super::TrainConfig`]: algorithm, initial controllers,
//! C-step, S-step, GMM priors, dynamics and PI².

use serde::{Deserialize, Serialize};

/// The guided-policy-search variant.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// Mirror-descent GPS: fitted dynamics, KL-constrained LQG C-step against the linearised
    /// global policy, step-size adaptation.
    #[default]
    Mdgps,
    /// PI²-GPS: model-free PI² C-step on the sample costs, no dynamics fit.
    Pigps,
}

/// The open-loop gait the local controllers start from (K = 0, k_t = the gait's actions).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InitGait {
    /// The hand-engineered punctuated-rolling gait run once from each base for T steps.
    #[default]
    Hand,
    /// Every motor held at the nominal rest length.
    Nominal,
}

/// Initial local controllers u_t ~ N(k_t, variance·I).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitParams {
    pub gait: InitGait,
    /// Initial action variance (m² of motor target). 0.01 m² (a 0.1 m std, a third of the 0.33 m
    /// contraction that tips the robot) explores enough to move the robot without drowning the gait.
    pub variance_m2: f64,
}

impl Default for InitParams {
    fn default() -> Self {
        Self {
            gait: InitGait::Hand,
            variance_m2: 0.01,
        }
    }
}

/// Which cost estimates drive the ε step-multiplier rule (docs/algorithm.md, "ε adjustment").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepRule {
    /// Laplace estimates of the policy linearisations (the MDGPS default).
    #[default]
    Laplace,
    /// Monte-Carlo sample costs.
    MonteCarlo,
}

/// C-step and step-size settings (docs/algorithm.md, "C-step" and "ε adjustment"), the
/// learner's `tt4_learner::c_step::CStepConfig`; defaults are cbfinn/gps's (docs/algorithm.md,
/// "Settings and defaults").
/// [`TrainConfig::default`](crate::config::TrainConfig::default) deviates in `kl_step` and the step-multiplier range.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CStepParams {
    /// Lower end of the η bracket.
    pub min_eta: f64,
    /// Upper end of the η bracket.
    pub max_eta: f64,
    /// Dual iterations (backward + forward + KL) before giving up (DGD_MAX_ITER).
    pub max_iterations: usize,
    /// Convergence when |KL − ε| < kl_tolerance · ε.
    pub kl_tolerance: f64,
    /// First η increment after a Cholesky failure (del0); it doubles on each further failure.
    pub eta_failure_delta: f64,
    /// The C-step fails once a Cholesky failure pushes η to this value.
    pub eta_failure_limit: f64,
    /// Max-entropy weight ω (`max_ent_traj`).
    pub max_ent: f64,
    /// Base KL step per time step (nats): ε = kl_step · step_mult · T. 0.2 is the reference's
    /// base default; its MDGPS examples use 1.0 (Zhang et al. too), as does
    /// [`TrainConfig::default`](crate::config::TrainConfig::default).
    pub kl_step: f64,
    /// Range of the step multiplier step_mult.
    pub min_step_mult: f64,
    pub max_step_mult: f64,
    /// Clip of the per-iteration multiplier change.
    pub min_mult: f64,
    pub max_mult: f64,
    pub step_rule: StepRule,
    /// The share of each condition's samples the C-step plans for, the costliest first (a
    /// CVaR_α objective; 1: all, the paper's). The dynamics fit, the policy linearisation, the
    /// cost model and the ε rule see only those; the S-step trains on every sample.
    pub worst_fraction: f64,
}

impl Default for CStepParams {
    fn default() -> Self {
        Self {
            min_eta: 1e-8,
            max_eta: 1e16,
            max_iterations: 50,
            kl_tolerance: 0.1,
            eta_failure_delta: 1e-4,
            eta_failure_limit: 1e16,
            max_ent: 0.0,
            kl_step: 0.2,
            min_step_mult: 0.01,
            max_step_mult: 10.0,
            min_mult: 0.1,
            max_mult: 5.0,
            step_rule: StepRule::Laplace,
            worst_fraction: 1.0,
        }
    }
}

impl CStepParams {
    /// The KL budget ε = kl_step · step_mult · T of one condition.
    pub fn epsilon(&self, step_mult: f64, horizon: usize) -> f64 {
        self.kl_step * step_mult * horizon as f64
    }
}

/// S-step hyperparameters (docs/algorithm.md, "S-step"), the learner's
/// `tt4_learner::sstep::SStepConfig`; defaults are cbfinn/gps `policy_opt/config.py`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SStepParams {
    /// Adam minibatch steps per S-step.
    pub iterations: usize,
    /// Tuples per minibatch.
    pub batch_size: usize,
    /// Adam step size α.
    pub learning_rate: f64,
    /// Adam β1 (`momentum` in cbfinn/gps).
    pub beta1: f64,
    /// Adam β2.
    pub beta2: f64,
    /// Adam ε.
    pub epsilon: f64,
    /// L2 penalty on all weights and biases, added to the gradient (not decoupled).
    pub weight_decay: f64,
    /// Entropy regulariser of the variance update.
    pub ent_reg: f64,
}

impl Default for SStepParams {
    fn default() -> Self {
        Self {
            iterations: 5000,
            batch_size: 25,
            learning_rate: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
            weight_decay: 0.005,
            ent_reg: 0.0,
        }
    }
}

/// Settings of a GMM prior: the dynamics prior (`dynamics.prior`, the learner's
/// `tt4_learner::dynamics::DynamicsPriorConfig`; cbfinn/gps `DYN_PRIOR_GMM`) and the policy prior
/// (`policy_prior`, `tt4_learner::policy_fit::PolicyPriorConfig`; `POLICY_PRIOR_GMM`). Both
/// reference defaults are these; [`TrainConfig::default`](crate::config::TrainConfig::default) deviates for each.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PriorParams {
    /// Most recent trajectories kept: per condition for the dynamics prior, over all conditions
    /// for the policy prior (the trajectories its GMM is fitted to).
    pub max_samples: usize,
    pub max_clusters: usize,
    /// Clusters K = clamp(rows / this, 2, max_clusters).
    pub min_samples_per_cluster: usize,
    /// Pseudo-observations the prior is worth (scales m, n0 and Φ).
    pub strength: f64,
}

impl Default for PriorParams {
    fn default() -> Self {
        Self {
            max_samples: 20,
            max_clusters: 50,
            min_samples_per_cluster: 20,
            strength: 1.0,
        }
    }
}

/// Dynamics fit settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DynamicsParams {
    /// Ridge on the [x; u] block of every joint fit (the reference examples' `regularization`).
    pub regularisation: f64,
    /// Fit the dynamics, and plan the C-step, on x̃_t = [x_t; u_{t−1}] (96 + 24 = 120-d): with
    /// control latency the previous command still acts during step t, which a fit on x_t alone
    /// cannot attribute (docs/algorithm.md, "Latency in the C-step"). MDGPS, on-policy only.
    pub previous_command: bool,
    pub prior: PriorParams,
}

impl DynamicsParams {
    /// Dimension of the planning state: the 96-d state, plus the 24-d previous command with
    /// `previous_command`.
    pub fn plan_dim(&self) -> usize {
        use crate::state::{ACTION_DIM, STATE_DIM};
        STATE_DIM + if self.previous_command { ACTION_DIM } else { 0 }
    }
}

impl Default for DynamicsParams {
    fn default() -> Self {
        Self {
            regularisation: 1e-6,
            previous_command: false,
            prior: PriorParams::default(),
        }
    }
}

/// How PI² picks its softmax temperature η_t.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pi2Temperature {
    /// The same η for every step (in cost units).
    Fixed(f64),
    /// η_t from the REPS dual with KL bound `kl_threshold` (the reference default).
    #[default]
    KlDual,
}

/// Where the PIGPS local controllers' feedback gains K_t come from. PI² moves only the
/// feed-forward term and the covariance; the S-step then fits the policy to K_t x + k_t at every
/// sample's state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pi2Feedback {
    /// K_t = 0: open-loop local controllers (cbfinn/gps's PIGPS example, init_pd with no
    /// position gains). Every sample's state at t gets the same target action, which erases the
    /// feedback the policy had: on TT-4 the policy stops rolling (0.23 m in 60 s).
    Zero,
    /// PI² on the policy itself: the S-step targets are the policy's own mean at each sample's
    /// state plus PI²'s feed-forward update, π(o) + Σ_j p_jt (u_jt − π(o_jt)) (the softmax-weighted
    /// exploration noise), so the policy keeps its feedback law. The stored local controllers
    /// carry K_t of the policy linearised around the samples (the MDGPS policy fit) and that
    /// update. The paper's Algorithm 2 takes K_t from LQR; on our cost, linear in the state (CoM
    /// velocity) with a quadratic action cost, LQR's V_xx stays 0 and its K_t is exactly 0.
    #[default]
    Policy,
}

/// PI² settings (docs/algorithm.md, "PI² update"), the learner's `tt4_learner::pi2::Pi2Config`;
/// defaults are cbfinn/gps's TRAJ_OPT_PI2 plus the variance floor, and policy feedback
/// ([`Pi2Feedback`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Pi2Params {
    /// Where the gains come from; read by `tt4_learner::mdgps` (the PI² kernel keeps the previous
    /// controller's gains).
    pub feedback: Pi2Feedback,
    pub temperature: Pi2Temperature,
    /// KL bound ε of the dual, KL(p ‖ uniform) per time step (nats).
    pub kl_threshold: f64,
    /// Lower bound on the dual temperature (cost units).
    pub min_temperature: f64,
    /// Damping exponent; 0 uses the weighted covariance Σ_w directly.
    pub covariance_damping: f64,
    /// Minimum eigenvalue of each new Σ_t (m² for motor targets: 1e-6 is a 1 mm std).
    pub variance_floor: f64,
}

impl Default for Pi2Params {
    fn default() -> Self {
        Self {
            feedback: Pi2Feedback::Policy,
            temperature: Pi2Temperature::KlDual,
            kl_threshold: 1.0,
            min_temperature: 0.001,
            covariance_damping: 2.0,
            variance_floor: 1e-6,
        }
    }
}
