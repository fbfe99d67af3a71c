//! Upper bounds of the training configuration's sizes, weights and noise levels, checked by
//! [`TrainConfig::validate`] before any process starts. Unbounded, a typo fails late and far from
//! its cause: `horizon = 9223372036854775807` passes every lower bound and then overflows an
//! allocation in each restarted worker; `velocity_weight = 1e308` overflows the cost to infinity
//! and surfaces as a GMM "not positive definite". Each bound is generous against the paper's
//! values (shown beside it) and keeps one iteration within the memory of one machine.
//! docs/algorithm.md, "Bounds", lists them; the simulator's are in [`crate::params::bounds`].

use super::{PriorParams, TrainConfig};
use crate::params::ParamError;
use crate::params::bounds::{at_most, at_most_each};

/// `iterations` (GPS iterations; 15 by default).
pub const MAX_ITERATIONS: usize = 10_000;
/// `horizon` (control steps; the paper's T = 50). Each controller message holds about 23 KB per
/// step and is preallocated per worker and condition.
pub const MAX_HORIZON_STEPS: usize = 500;
/// `samples_per_condition` (rollouts; 20 by default).
pub const MAX_SAMPLES_PER_CONDITION: usize = 1_000;
/// Entries of `conditions` (12 by default): one bit each in the workers' condition masks.
pub const MAX_CONDITIONS: usize = crate::ipc::names::MAX_CONDITIONS;
/// Every entry of `warmup_steps` (control steps; 50 by default).
pub const MAX_WARMUP_STEPS: usize = 10_000;
/// Control steps sampled per iteration, conditions × `samples_per_condition` × `horizon` (12 000
/// by default): each is about 1 KB of trajectory in shared memory and a row of every GMM fit.
pub const MAX_STEPS_PER_ITERATION: usize = 500_000;
/// Entries of `hidden` (layers; 3 by default).
pub const MAX_HIDDEN_LAYERS: usize = 8;
/// Every entry of `hidden` (units; 128 by default).
pub const MAX_HIDDEN_WIDTH: usize = 1024;
/// |`cost.velocity_weight`| (cost per m/s), `cost.action_weight` (cost per m²) and
/// `lateral_velocity_weight` (cost per (m/s)²), `yaw_weight`, `spin_weight` (cost per (rad/s)²),
/// `speed_limit_weight`; 1, 0, 2, 0, 0, 10 by default.
pub const MAX_COST_WEIGHT: f64 = 1e3;
/// `speed_limit_m_s` (m/s; off by default): the TT-4's policies roll about 0.4 m/s.
pub const MAX_SPEED_LIMIT_M_S: f64 = 10.0;
/// `policy_noise_scale` (times the policy's std; 1 by default).
pub const MAX_POLICY_NOISE_SCALE: f64 = 100.0;
/// `obs_noise_std` (observation units: m/s² for accelerometers, 1 for rod directions; 0).
pub const MAX_OBS_NOISE_STD: f64 = 100.0;
/// `init.variance_m2` and `pi2.variance_floor` (m² of motor target; 0.01 and 1e-6 by default):
/// a 1 m std is wider than the whole rest-length window.
pub const MAX_ACTION_VARIANCE_M2: f64 = 1.0;
/// `dynamics.regularisation` (ridge; 1e-6 by default).
pub const MAX_REGULARISATION: f64 = 1e3;
/// `max_samples` of either prior (trajectories; 5 and 100 by default).
pub const MAX_PRIOR_SAMPLES: usize = 10_000;
/// `max_clusters` of either prior (GMM clusters; 20 and 50 by default).
pub const MAX_PRIOR_CLUSTERS: usize = 1_000;
/// `min_samples_per_cluster` of either prior (rows; 40 and 20 by default).
pub const MAX_PRIOR_ROWS_PER_CLUSTER: usize = 1_000_000;
/// `strength` of either prior (pseudo-observations; 1 by default).
pub const MAX_PRIOR_STRENGTH: f64 = 1e6;
/// `c_step.max_iterations` (dual iterations; 50 by default).
pub const MAX_DUAL_ITERATIONS: usize = 1_000;
/// `c_step.max_eta`, `eta_failure_limit`, `eta_failure_delta` (η; 1e16, 1e16, 1e-4 by default).
pub const MAX_ETA: f64 = 1e30;
/// `c_step.kl_step` (nats per step; 1.0 by default) and `pi2.kl_threshold` (nats; 1.0).
pub const MAX_KL_STEP: f64 = 100.0;
/// `c_step.kl_tolerance` (relative; 0.1 by default).
pub const MAX_KL_TOLERANCE: f64 = 1.0;
/// `c_step.max_step_mult` and `max_mult` (multipliers; 1 and 5 by default).
pub const MAX_STEP_MULT: f64 = 1e3;
/// `c_step.max_ent` and `s_step.ent_reg` (entropy weights; 0 by default).
pub const MAX_ENTROPY_WEIGHT: f64 = 1e3;
/// `s_step.iterations` (Adam steps; 5000 by default).
pub const MAX_SSTEP_ITERATIONS: usize = 1_000_000;
/// `s_step.batch_size` (tuples; 25 by default).
pub const MAX_BATCH_SIZE: usize = 100_000;
/// `s_step.learning_rate`, `epsilon`, `weight_decay` (1e-3, 1e-8, 0.005 by default).
pub const MAX_ADAM_PARAMETER: f64 = 1.0;
/// `pi2.temperature.fixed`, `pi2.min_temperature` (cost units; 0.001 by default).
pub const MAX_TEMPERATURE: f64 = 1e6;
/// `pi2.covariance_damping` (exponent; 2 by default).
pub const MAX_COVARIANCE_DAMPING: f64 = 100.0;

impl PriorParams {
    fn validate_bounds(&self, table: &str) -> Result<(), ParamError> {
        let f = |name: &str| format!("{table}.{name}");
        #[rustfmt::skip]
        let counts = [
            (f("max_samples"),             self.max_samples,             MAX_PRIOR_SAMPLES,          "trajectories"),
            (f("max_clusters"),            self.max_clusters,            MAX_PRIOR_CLUSTERS,         "clusters"),
            (f("min_samples_per_cluster"), self.min_samples_per_cluster, MAX_PRIOR_ROWS_PER_CLUSTER, "rows"),
        ];
        at_most_each(&counts)?;
        at_most(&f("strength"), self.strength, MAX_PRIOR_STRENGTH, "")
    }
}

impl TrainConfig {
    /// The upper bounds above; the lower ones are [`TrainConfig::validate`]'s own checks.
    pub(super) fn validate_bounds(&self) -> Result<(), ParamError> {
        let (m, n) = (self.conditions.len(), self.samples_per_condition);
        #[rustfmt::skip]
        let counts = [
            ("iterations",            self.iterations, MAX_ITERATIONS,            "iterations"),
            ("horizon",               self.horizon,    MAX_HORIZON_STEPS,         "control steps"),
            ("samples_per_condition", n,               MAX_SAMPLES_PER_CONDITION, "rollouts"),
            ("conditions",            m,               MAX_CONDITIONS,            "entries"),
        ];
        at_most_each(&counts)?;
        // Each factor is bounded, so the product cannot overflow.
        let steps = m * n * self.horizon;
        if steps > MAX_STEPS_PER_ITERATION {
            let why = format!(
                "{m} conditions × {n} samples × {} steps = {steps} control steps per iteration, \
                 at most {MAX_STEPS_PER_ITERATION}",
                self.horizon
            );
            return Err(ParamError::new("samples_per_condition", n, &why));
        }
        if let Some(&w) = self.warmup_steps.iter().find(|&&w| w > MAX_WARMUP_STEPS) {
            at_most("warmup_steps", w, MAX_WARMUP_STEPS, "control steps")?;
        }
        let hidden = format!("{:?}", self.hidden);
        if self.hidden.len() > MAX_HIDDEN_LAYERS {
            let why = format!("at most {MAX_HIDDEN_LAYERS} layers");
            return Err(ParamError::new("hidden", hidden, &why));
        }
        if self.hidden.iter().any(|&w| w > MAX_HIDDEN_WIDTH) {
            let why = format!("every width must be at most {MAX_HIDDEN_WIDTH} units");
            return Err(ParamError::new("hidden", hidden, &why));
        }
        let v = self.cost.velocity_weight;
        if v.abs() > MAX_COST_WEIGHT {
            let why = format!("its magnitude must be at most {MAX_COST_WEIGHT:?} (cost per m/s)");
            return Err(ParamError::new(
                "cost.velocity_weight",
                format!("{v:?}"),
                &why,
            ));
        }
        let (w, var) = (MAX_COST_WEIGHT, MAX_ACTION_VARIANCE_M2);
        #[rustfmt::skip]
        let bounds = [
            ("cost.action_weight",      self.cost.action_weight,      w,                      "(cost per m²)"),
            ("lateral_velocity_weight", self.lateral_velocity_weight, w,                      "(cost per (m/s)²)"),
            ("yaw_weight",              self.yaw_weight,              w,                      ""),
            ("spin_weight",             self.spin_weight,             w,                      "(cost per (rad/s)²)"),
            ("speed_limit_m_s",         self.speed_limit_m_s,         MAX_SPEED_LIMIT_M_S,    "m/s"),
            ("speed_limit_weight",      self.speed_limit_weight,      w,                      "(cost per (m/s)²)"),
            ("policy_noise_scale",      self.policy_noise_scale,      MAX_POLICY_NOISE_SCALE, ""),
            ("obs_noise_std",           self.obs_noise_std,           MAX_OBS_NOISE_STD,      ""),
            ("init.variance_m2",        self.init.variance_m2,        var,                    "m²"),
            ("pi2.variance_floor",      self.pi2.variance_floor,      var,                    "m²"),
            ("dynamics.regularisation", self.dynamics.regularisation, MAX_REGULARISATION,     ""),
        ];
        at_most_each(&bounds)?;
        self.dynamics.prior.validate_bounds("dynamics.prior")?;
        self.policy_prior.validate_bounds("policy_prior")?;
        self.validate_learner_bounds()
    }

    fn validate_learner_bounds(&self) -> Result<(), ParamError> {
        let (c, s, p) = (&self.c_step, &self.s_step, &self.pi2);
        #[rustfmt::skip]
        let counts = [
            ("c_step.max_iterations", c.max_iterations, MAX_DUAL_ITERATIONS,  "iterations"),
            ("s_step.iterations",     s.iterations,     MAX_SSTEP_ITERATIONS, "steps"),
            ("s_step.batch_size",     s.batch_size,     MAX_BATCH_SIZE,       "tuples"),
        ];
        at_most_each(&counts)?;
        let (adam, entropy) = (MAX_ADAM_PARAMETER, MAX_ENTROPY_WEIGHT);
        #[rustfmt::skip]
        let bounds = [
            ("c_step.max_eta",           c.max_eta,            MAX_ETA,                ""),
            ("c_step.eta_failure_limit", c.eta_failure_limit,  MAX_ETA,                ""),
            ("c_step.eta_failure_delta", c.eta_failure_delta,  MAX_ETA,                ""),
            ("c_step.kl_step",           c.kl_step,            MAX_KL_STEP,            "nats per step"),
            ("c_step.kl_tolerance",      c.kl_tolerance,       MAX_KL_TOLERANCE,       ""),
            ("c_step.max_step_mult",     c.max_step_mult,      MAX_STEP_MULT,          ""),
            ("c_step.max_mult",          c.max_mult,           MAX_STEP_MULT,          ""),
            ("c_step.max_ent",           c.max_ent,            entropy,                ""),
            ("s_step.learning_rate",     s.learning_rate,      adam,                   ""),
            ("s_step.epsilon",           s.epsilon,            adam,                   ""),
            ("s_step.weight_decay",      s.weight_decay,       adam,                   ""),
            ("s_step.ent_reg",           s.ent_reg,            entropy,                ""),
            ("pi2.kl_threshold",         p.kl_threshold,       MAX_KL_STEP,            "nats"),
            ("pi2.min_temperature",      p.min_temperature,    MAX_TEMPERATURE,        ""),
            ("pi2.covariance_damping",   p.covariance_damping, MAX_COVARIANCE_DAMPING, ""),
        ];
        at_most_each(&bounds)?;
        if let super::Pi2Temperature::Fixed(eta) = p.temperature {
            at_most("pi2.temperature.fixed", eta, MAX_TEMPERATURE, "")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// Every bounded field with a value past its bound (TOML), and the field the error must name.
    const PAST_THE_BOUND: &[(&str, &str)] = &[
        ("horizon = 9223372036854775807", "horizon"),
        ("horizon = 501", "horizon"),
        ("iterations = 10001", "iterations"),
        ("samples_per_condition = 1001", "samples_per_condition"),
        // Each factor within its bound, the product not: 12 × 1000 × 50.
        ("samples_per_condition = 1000", "samples_per_condition"),
        ("conditions = [0; 65]", "conditions"),
        ("warmup_steps = [0, 10001]", "warmup_steps"),
        ("hidden = [128, 1025]", "hidden"),
        ("hidden = [8, 8, 8, 8, 8, 8, 8, 8, 8]", "hidden"),
        ("policy_noise_scale = 1e9", "policy_noise_scale"),
        ("obs_noise_std = 1e9", "obs_noise_std"),
        ("lateral_velocity_weight = 1e308", "lateral_velocity_weight"),
        ("yaw_weight = 1e308", "yaw_weight"),
        ("spin_weight = 1e308", "spin_weight"),
        ("speed_limit_m_s = 11.0", "speed_limit_m_s"),
        ("speed_limit_weight = 1e308", "speed_limit_weight"),
        ("[init]\nvariance_m2 = 2.0", "init.variance_m2"),
        ("[cost]\nvelocity_weight = 1e308", "cost.velocity_weight"),
        ("[cost]\nvelocity_weight = -1e308", "cost.velocity_weight"),
        ("[cost]\naction_weight = 1e308", "cost.action_weight"),
        (
            "[sim.robot]\nrod_length_m = 100.0",
            "sim.robot.rod_length_m",
        ),
        ("[sim.robot]\nrod_mass_kg = 1e308", "sim.robot.rod_mass_kg"),
        (
            "[sim.robot]\ncable_stiffness_n_per_m = 1e7",
            "sim.robot.cable_stiffness_n_per_m",
        ),
        (
            "[sim.robot]\ncable_damping_ns_per_m = 1e9",
            "sim.robot.cable_damping_ns_per_m",
        ),
        ("[sim.robot]\npretension_n = 1e9", "sim.robot.pretension_n"),
        (
            "[sim.robot]\nmax_tension_n = 1e9",
            "sim.robot.max_tension_n",
        ),
        (
            "[sim.robot]\nmotor_speed_m_per_s = 1e30",
            "sim.robot.motor_speed_m_per_s",
        ),
        (
            "[sim.robot]\nrest_length_max_m = 100.0",
            "sim.robot.rest_length_max_m",
        ),
        (
            "[sim.sim]\ncontrol_period_s = 10.0",
            "sim.sim.control_period_s",
        ),
        ("[sim.sim]\ndt_s = 1e-6", "sim.sim.dt_s"),
        (
            "[sim.sim]\ngravity_m_per_s2 = 1e9",
            "sim.sim.gravity_m_per_s2",
        ),
        ("[sim.sim]\nfriction = 1e9", "sim.sim.friction"),
        (
            "[sim.sim]\nsolver_iterations = 17",
            "sim.sim.solver_iterations",
        ),
        ("[sim.sim]\nsettle_s = 1e9", "sim.sim.settle_s"),
        (
            "[sim.sim]\nmax_node_speed_m_per_s = 1e9",
            "sim.sim.max_node_speed_m_per_s",
        ),
        (
            "[sim.sim]\nmax_cable_strain = 1e9",
            "sim.sim.max_cable_strain",
        ),
        (
            "[sim.sim.terrain]\nextent_m = 1e9",
            "sim.sim.terrain.extent_m",
        ),
        (
            "[sim.sim.terrain]\nblock_height_m = 10.0",
            "sim.sim.terrain.block_height_m",
        ),
        (
            "[sim.sim.terrain]\nblock_size_m = 1e9",
            "sim.sim.terrain.block_size_m",
        ),
        (
            "[sim.sim.terrain]\nstep_height_m = 10.0",
            "sim.sim.terrain.step_height_m",
        ),
        (
            "[sim.sim.terrain]\nstep_run_m = 1e9",
            "sim.sim.terrain.step_run_m",
        ),
        (
            "[sim.sim.terrain]\nrubble_max_height_m = 10.0",
            "sim.sim.terrain.rubble_max_height_m",
        ),
        (
            "[sim.sim.terrain]\nrubble_max_size_m = 1e9",
            "sim.sim.terrain.rubble_max_size_m",
        ),
        (
            "[dynamics]\nregularisation = 1e9",
            "dynamics.regularisation",
        ),
        (
            "[dynamics.prior]\nmax_samples = 1000000",
            "dynamics.prior.max_samples",
        ),
        (
            "[dynamics.prior]\nmax_clusters = 1000000",
            "dynamics.prior.max_clusters",
        ),
        (
            "[dynamics.prior]\nmin_samples_per_cluster = 1000000000",
            "dynamics.prior.min_samples_per_cluster",
        ),
        (
            "[dynamics.prior]\nstrength = 1e9",
            "dynamics.prior.strength",
        ),
        (
            "[policy_prior]\nmax_samples = 1000000",
            "policy_prior.max_samples",
        ),
        (
            "[policy_prior]\nmax_clusters = 1000000",
            "policy_prior.max_clusters",
        ),
        ("[policy_prior]\nstrength = 1e9", "policy_prior.strength"),
        (
            "[c_step]\nmax_iterations = 1000000",
            "c_step.max_iterations",
        ),
        ("[c_step]\nmax_eta = 1e300", "c_step.max_eta"),
        (
            "[c_step]\neta_failure_limit = 1e300",
            "c_step.eta_failure_limit",
        ),
        (
            "[c_step]\neta_failure_delta = 1e300",
            "c_step.eta_failure_delta",
        ),
        ("[c_step]\nkl_step = 1e9", "c_step.kl_step"),
        ("[c_step]\nkl_tolerance = 10.0", "c_step.kl_tolerance"),
        ("[c_step]\nmax_step_mult = 1e9", "c_step.max_step_mult"),
        ("[c_step]\nmax_mult = 1e9", "c_step.max_mult"),
        ("[c_step]\nmax_ent = 1e9", "c_step.max_ent"),
        ("[s_step]\niterations = 1000000000", "s_step.iterations"),
        ("[s_step]\nbatch_size = 1000000000", "s_step.batch_size"),
        ("[s_step]\nlearning_rate = 10.0", "s_step.learning_rate"),
        ("[s_step]\nepsilon = 10.0", "s_step.epsilon"),
        ("[s_step]\nweight_decay = 10.0", "s_step.weight_decay"),
        ("[s_step]\nent_reg = 1e9", "s_step.ent_reg"),
        (
            "[pi2]\ntemperature = { fixed = 1e9 }",
            "pi2.temperature.fixed",
        ),
        ("[pi2]\nkl_threshold = 1e9", "pi2.kl_threshold"),
        ("[pi2]\nmin_temperature = 1e9", "pi2.min_temperature"),
        ("[pi2]\ncovariance_damping = 1e9", "pi2.covariance_damping"),
        ("[pi2]\nvariance_floor = 10.0", "pi2.variance_floor"),
    ];

    #[test]
    fn every_value_past_its_bound_is_rejected_naming_the_field() {
        for &(text, field) in PAST_THE_BOUND {
            let text = text.replace("[0; 65]", &format!("{:?}", [0; 65]));
            let e = TrainConfig::from_toml_str(&text, Path::new("train.toml"))
                .expect_err(&text)
                .to_string();
            assert!(
                e.starts_with(&format!("train.toml: {field} = ")) && e.contains("at most"),
                "{text:?}: {e}"
            );
        }
    }

    #[test]
    fn values_at_their_bounds_are_accepted() {
        let text = format!(
            "iterations = {MAX_ITERATIONS}\nhorizon = {MAX_HORIZON_STEPS}\n\
             samples_per_condition = 83\nconditions = [0, 2, 5, 7, 8, 10, 13, 15, 0, 2, 5, 7]\n\
             hidden = [{MAX_HIDDEN_WIDTH}, 1, 1, 1, 1, 1, 1, 1]\n\
             lateral_velocity_weight = {MAX_COST_WEIGHT:?}\n\
             [cost]\nvelocity_weight = -{MAX_COST_WEIGHT:?}\naction_weight = {MAX_COST_WEIGHT:?}\n\
             [sim.robot]\nrod_mass_kg = 100.0\nmotor_speed_m_per_s = 10.0\n\
             cable_stiffness_n_per_m = 1e5\n[sim.sim]\ndt_s = 1e-5\n"
        );
        TrainConfig::from_toml_str(&text, Path::new("train.toml")).unwrap();
    }
}
