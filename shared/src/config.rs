//! The training configuration of `tt4-cluster up` and of in-process training: problem size (T,
//! samples, conditions, iterations), the global policy (observation space, hidden layers), the
//! local-controller initialisation, the cost, the simulator, and every learner hyper-parameter as a
//! nested TOML table. [`TrainConfig::default`] is the embedded default; a TOML file overrides any
//! subset of fields, nested ones included, and every field it leaves out keeps its embedded
//! default (unknown fields are errors: `#[serde(deny_unknown_fields)]` everywhere), and
//! [`TrainConfig::validate`] rejects impossible values naming the field and the value.
//!
//! The learner's settings types are defined here ([`CStepParams`], [`SStepParams`],
//! [`PriorParams`], [`Pi2Params`]); `tt4-learner`, which depends on this crate, re-exports them
//! under its kernels' names (`CStepConfig`, …). Their `Default`s are the kernels' (cbfinn/gps's,
//! unless a doc says otherwise; docs/algorithm.md, "Settings and defaults", lists both);
//! [`TrainConfig::default`] follows them and the paper (T = 50 steps of 0.1 s, the six belt
//! bases, 3 × 128 ReLU) except where it or a field's doc says why it differs (20 samples per
//! condition rather than 15, domain randomization, the hardware's sensors and window).

use crate::certificate::{CertificateConfig, ValidationConfig};
use crate::cost::CostParams;
use crate::geometry::{self, BELT};
use crate::mlp::DeploymentConfig;
use crate::obs::ObservationSpace;
use crate::params::{ParamError, SimConfig, non_negative, positive};
use crate::randomization::RandomizationConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub mod bounds;
mod sections;

pub use sections::*;

/// Everything one training run needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub algorithm: Algorithm,
    /// Run seed: every rollout's noise, the network initialisation, the GMM seeds and the S-step
    /// shuffles derive from it.
    pub seed: u64,
    /// GPS iterations.
    pub iterations: usize,
    /// Horizon T of every training rollout (control steps of `sim.sim.control_period_s`).
    pub horizon: usize,
    /// Rollouts per condition and iteration.
    pub samples_per_condition: usize,
    /// The conditions: one closed base face each (the robot settled on it, belt heading +x).
    pub conditions: Vec<usize>,
    /// Per condition, control steps run from the settled base before the samples start: the hand
    /// gait before the first S-step, then the current global policy's mean action (Zhang et al.'s
    /// "continue from the previous state" conditions). Empty, or shorter than `conditions`, means 0.
    pub warmup_steps: Vec<usize>,
    /// Observation space of the global policy (see `obs`; the observation study in
    /// docs/RESULTS.md compares them). The robot itself measures only `acc6` and `motors`:
    /// policies for the hardware gateway use `acc6` or `acc6+motors`.
    #[serde(deserialize_with = "crate::obs::obs_space_named")]
    pub obs_space: ObservationSpace,
    /// Hidden layer widths of the MLP (Luo et al.: 3 × 128 ReLU).
    pub hidden: Vec<usize>,
    /// Sample from the noisy global policy after iteration 0 (otherwise from the local controllers).
    pub sample_on_policy: bool,
    /// Scale of the global policy's std when sampling on-policy.
    pub policy_noise_scale: f64,
    /// AR(1) coefficient of the exploration noise per control step: 0 is white noise, a gives a
    /// correlation time of ≈ 1/(1 − a) steps at the same per-step variance.
    pub noise_smoothing: f64,
    /// Std of additive Gaussian sensor noise during training rollouts (observation units).
    pub obs_noise_std: f64,
    pub init: InitParams,
    pub cost: CostParams,
    /// Weight of the squared lateral CoM velocity (across the heading) added to the training cost
    /// (cost per (m/s)²); 0 is the paper's cost.
    pub lateral_velocity_weight: f64,
    /// Weight of the squared turn of the belt axis since the rollout's first state added to the
    /// training cost: (a(x_t) · h₀)², a the belt axis, h₀ the belt's heading at the first state
    /// (cost per unit; sin² of the turn for an upright axis); 0 by default.
    pub yaw_weight: f64,
    /// Weight of the squared spin about the vertical added to the training cost: (L_z / I_zz)²,
    /// the robot's angular momentum about the vertical through its CoM over its moment of inertia
    /// there (rad/s; the angular velocity of a rigid turn, zero for tipping over a ground edge);
    /// 0 by default.
    pub spin_weight: f64,
    /// A speed limit along the heading (m/s) added to the training cost:
    /// `speed_limit_weight`·max(0, v_com · h − `speed_limit_m_s`)²; 0 (off) by default.
    pub speed_limit_m_s: f64,
    /// Weight of the squared excess over `speed_limit_m_s` (cost per (m/s)²).
    pub speed_limit_weight: f64,
    pub sim: SimConfig,
    /// Domain randomization of the training rollouts (`shared::randomization`): each rollout's
    /// robot is drawn from these ranges with the rollout's own seed. `RandomizationConfig`'s
    /// own default is the nominal robot; the embedded default randomizes (below).
    pub randomization: RandomizationConfig,
    pub dynamics: DynamicsParams,
    /// The policy-linearisation prior, one GMM over every condition's current samples; its
    /// `max_samples` (default 100) counts trajectories over all conditions.
    pub policy_prior: PriorParams,
    pub c_step: CStepParams,
    pub s_step: SStepParams,
    pub pi2: Pi2Params,
    /// How `up` certifies the policy it hands over ([`crate::certificate`]).
    pub certificate: CertificateConfig,
    /// Which iterate `up` hands over: each from `from_iteration` on run on a validation set by
    /// the workers while the learner computes ([`crate::certificate::validation`]).
    pub validation: ValidationConfig,
    /// How the policy is to run on the robot: the limits the gateway puts on its commands. The
    /// policy file carries them; validation and the certificate run under them; training does
    /// not (its rollouts command the motors unlimited).
    pub deployment: DeploymentConfig,
    /// `[robot] file = "robots/NAME.toml"`: the robot from its description file
    /// (docs/robots.md), a path relative to the configuration file. Read where the file is
    /// read: its parameters become `[sim.robot]` (which the same file may still override) and
    /// only they are kept, so a run's manifest never points at another file.
    #[serde(default, skip_serializing)]
    pub robot: Option<RobotFile>,
}

/// The `[robot]` table of a configuration file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotFile {
    pub file: PathBuf,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            algorithm: Algorithm::Mdgps,
            // The headline run (docs/RESULTS.md reports seeds 0–4).
            seed: 1,
            iterations: 15,
            horizon: 50,
            // 20 rollouts rather than the paper's 15: each condition sees more robots of the
            // randomization below (docs/results/sim-to-real.md, "Straight rolling": 15 did not
            // train it).
            samples_per_condition: 20,
            // The six belt bases twice: reset to the base, and "continue from the previous state"
            // (Zhang et al.): 5 s of the current policy first, so the policy also learns to keep
            // rolling, not only to start.
            conditions: BELT.iter().chain(BELT.iter()).copied().collect(),
            warmup_steps: [0; 6].into_iter().chain([50; 6]).collect(),
            // The deployable default: what the robot measures (its six rod-axis IMUs) …
            obs_space: ObservationSpace::acc6(),
            hidden: crate::mlp::DEFAULT_HIDDEN.to_vec(),
            sample_on_policy: true,
            policy_noise_scale: 1.0,
            noise_smoothing: 0.7,
            obs_noise_std: 0.0,
            init: InitParams::default(),
            cost: CostParams::default(),
            // Straight rolling: the policy cannot see its heading, and a gait that turns loses
            // its 60-s distance along +x (docs/results/sim-to-real.md, "Straight rolling"). 0 is
            // the paper's.
            lateral_velocity_weight: 2.0,
            yaw_weight: 0.0,
            spin_weight: 0.0,
            speed_limit_m_s: 0.0,
            speed_limit_weight: 10.0,
            // … inside what its motors reach (the "TT-4 hardware" rest-length window).
            sim: SimConfig::tt4_hardware(),
            // Trained on robots that are not the model: cables off their encoders by ±5 %,
            // motors ±20 % apart, commands applied 0–150 ms late, each drawn per rollout. Over
            // seeds 0–4 its policies roll farther on the nominal robot and more evenly from seed
            // to seed than the nominal training's, and as far on perturbed robots
            // (docs/results/sim-to-real.md, "Randomization on by default").
            randomization: RandomizationConfig {
                asymmetry: 0.05,
                motor_spread: 0.2,
                latency_ms: [0.0, 150.0],
                ..RandomizationConfig::default()
            },
            // Both priors deviate from the reference's 20 trajectories, ≤ 50 clusters of ≥ 20 rows:
            // the dynamics prior keeps 5 per condition, ≤ 20 clusters of ≥ 40 rows (the headline
            // recipe), the policy prior pools every condition's current samples (100 trajectories).
            dynamics: DynamicsParams {
                prior: PriorParams {
                    max_samples: 5,
                    max_clusters: 20,
                    min_samples_per_cluster: 40,
                    ..PriorParams::default()
                },
                ..DynamicsParams::default()
            },
            policy_prior: PriorParams {
                max_samples: 100,
                ..PriorParams::default()
            },
            // The reference's MDGPS examples: kl_step 1.0 (Zhang et al. too), step_mult ≥ 0.5;
            // step_mult ≤ 1 instead of their 3.
            c_step: CStepParams {
                kl_step: 1.0,
                min_step_mult: 0.5,
                max_step_mult: 1.0,
                ..CStepParams::default()
            },
            s_step: SStepParams::default(),
            pi2: Pi2Params::default(),
            certificate: CertificateConfig::default(),
            validation: ValidationConfig::default(),
            deployment: DeploymentConfig::default(),
            robot: None,
        }
    }
}

/// A training configuration could not be read or is invalid.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    // The cause is part of the message, not a `source`: an error chain printed whole
    // (`{:#}`) would say it twice.
    #[error("{}: cannot read: {error}", path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    #[error("{}: {error}", path.display())]
    Invalid { path: PathBuf, error: ParamError },
}

fn at_least(field: &str, v: usize, min: usize) -> Result<(), ParamError> {
    if v >= min {
        Ok(())
    } else {
        Err(ParamError::new(field, v, &format!("must be ≥ {min}")))
    }
}

fn ordered(field: &str, lo: f64, hi: f64) -> Result<(), ParamError> {
    if lo <= hi {
        Ok(())
    } else {
        Err(ParamError::new(field, lo, &format!("must not exceed {hi}")))
    }
}

fn unit_interval(field: &str, v: f64) -> Result<(), ParamError> {
    if (0.0..1.0).contains(&v) {
        Ok(())
    } else {
        Err(ParamError::new(field, v, "must be in [0, 1)"))
    }
}

/// A share in (0, 1].
fn share(field: &str, v: f64) -> Result<(), ParamError> {
    if v > 0.0 && v <= 1.0 {
        Ok(())
    } else {
        Err(ParamError::new(field, v, "must be in (0, 1]"))
    }
}

impl PriorParams {
    fn validate(&self, table: &str) -> Result<(), ParamError> {
        at_least(&format!("{table}.max_samples"), self.max_samples, 1)?;
        at_least(&format!("{table}.max_clusters"), self.max_clusters, 2)?;
        let min = format!("{table}.min_samples_per_cluster");
        at_least(&min, self.min_samples_per_cluster, 1)?;
        non_negative(&format!("{table}.strength"), self.strength)
    }
}

impl TrainConfig {
    /// Checks every field; the first impossible one is reported with its name and value.
    pub fn validate(&self) -> Result<(), ParamError> {
        at_least("iterations", self.iterations, 1)?;
        at_least("horizon", self.horizon, 2)?;
        // The dynamics fit conditions on N samples per time step and needs N ≥ 2.
        at_least("samples_per_condition", self.samples_per_condition, 2)?;
        if self.conditions.is_empty() {
            return Err(ParamError::new(
                "conditions",
                "[]",
                "needs at least one base",
            ));
        }
        if let Some(&bad) = self.conditions.iter().find(|&&c| !geometry::is_closed(c)) {
            return Err(ParamError::new(
                "conditions",
                bad,
                "every base must be a closed face: one of 0, 2, 5, 7, 8, 10, 13, 15",
            ));
        }
        if self.warmup_steps.len() > self.conditions.len() {
            return Err(ParamError::new(
                "warmup_steps",
                format!("{:?}", self.warmup_steps),
                &format!(
                    "has more entries than the {} conditions",
                    self.conditions.len()
                ),
            ));
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err(ParamError::new(
                "hidden",
                format!("{:?}", self.hidden),
                "needs at least one layer, every width ≥ 1",
            ));
        }
        non_negative("policy_noise_scale", self.policy_noise_scale)?;
        non_negative("obs_noise_std", self.obs_noise_std)?;
        unit_interval("noise_smoothing", self.noise_smoothing)?;
        positive("init.variance_m2", self.init.variance_m2)?;
        if !self.cost.velocity_weight.is_finite() {
            let v = self.cost.velocity_weight;
            return Err(ParamError::new("cost.velocity_weight", v, "must be finite"));
        }
        non_negative("cost.action_weight", self.cost.action_weight)?;
        non_negative("lateral_velocity_weight", self.lateral_velocity_weight)?;
        non_negative("yaw_weight", self.yaw_weight)?;
        non_negative("spin_weight", self.spin_weight)?;
        non_negative("speed_limit_m_s", self.speed_limit_m_s)?;
        non_negative("speed_limit_weight", self.speed_limit_weight)?;
        // SimConfig names its fields from its own root (`sim.dt_s`); here it sits under `sim`.
        self.sim.validate().map_err(|e| ParamError {
            field: format!("sim.{}", e.field),
            ..e
        })?;
        let horizon_s = self.horizon as f64 * self.sim.sim.control_period_s;
        self.randomization.validate_for_horizon(horizon_s)?;
        non_negative("dynamics.regularisation", self.dynamics.regularisation)?;
        if self.dynamics.previous_command
            && (self.algorithm != Algorithm::Mdgps || !self.sample_on_policy)
        {
            // The workers run local controllers on the 96-d state, and PI² samples them.
            return Err(ParamError::new(
                "dynamics.previous_command",
                true,
                "needs algorithm = \"mdgps\" and sample_on_policy = true",
            ));
        }
        self.dynamics.prior.validate("dynamics.prior")?;
        self.policy_prior.validate("policy_prior")?;
        self.validate_c_step()?;
        self.validate_bounds()?;
        let s = &self.s_step;
        at_least("s_step.iterations", s.iterations, 1)?;
        at_least("s_step.batch_size", s.batch_size, 1)?;
        positive("s_step.learning_rate", s.learning_rate)?;
        unit_interval("s_step.beta1", s.beta1)?;
        unit_interval("s_step.beta2", s.beta2)?;
        positive("s_step.epsilon", s.epsilon)?;
        non_negative("s_step.weight_decay", s.weight_decay)?;
        non_negative("s_step.ent_reg", s.ent_reg)?;
        let p = &self.pi2;
        if let Pi2Temperature::Fixed(eta) = p.temperature {
            positive("pi2.temperature.fixed", eta)?;
        }
        positive("pi2.kl_threshold", p.kl_threshold)?;
        positive("pi2.min_temperature", p.min_temperature)?;
        non_negative("pi2.covariance_damping", p.covariance_damping)?;
        non_negative("pi2.variance_floor", p.variance_floor)?;
        self.certificate.validate()?;
        self.validation.validate()?;
        self.deployment.validate()
    }

    fn validate_c_step(&self) -> Result<(), ParamError> {
        let c = &self.c_step;
        positive("c_step.min_eta", c.min_eta)?;
        positive("c_step.max_eta", c.max_eta)?;
        ordered("c_step.min_eta", c.min_eta, c.max_eta)?;
        at_least("c_step.max_iterations", c.max_iterations, 1)?;
        positive("c_step.kl_tolerance", c.kl_tolerance)?;
        positive("c_step.eta_failure_delta", c.eta_failure_delta)?;
        positive("c_step.eta_failure_limit", c.eta_failure_limit)?;
        non_negative("c_step.max_ent", c.max_ent)?;
        positive("c_step.kl_step", c.kl_step)?;
        positive("c_step.min_step_mult", c.min_step_mult)?;
        positive("c_step.max_step_mult", c.max_step_mult)?;
        ordered("c_step.min_step_mult", c.min_step_mult, c.max_step_mult)?;
        positive("c_step.min_mult", c.min_mult)?;
        positive("c_step.max_mult", c.max_mult)?;
        ordered("c_step.min_mult", c.min_mult, c.max_mult)?;
        share("c_step.worst_fraction", c.worst_fraction)?;
        // PI²'s shift of the policy is per sample of the C-step, which the S-step then trains on.
        if self.algorithm == Algorithm::Pigps && c.worst_fraction < 1.0 {
            return Err(ParamError::new(
                "c_step.worst_fraction",
                c.worst_fraction,
                "needs algorithm = \"mdgps\" below 1 (it selects the samples of the LQG C-step)",
            ));
        }
        Ok(())
    }

    /// The observation space of the global policy (parsed once, when the configuration is read).
    pub fn observation_space(&self) -> &ObservationSpace {
        &self.obs_space
    }

    /// Parses and validates TOML text; `origin` names it in errors. Every field the text leaves
    /// out keeps its embedded default ([`TrainConfig::default`]), in nested tables too: a file
    /// with `[sim.robot] rod_mass_kg = 0.5` keeps the hardware window of the default robot.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Self, ConfigError> {
        Self::from_toml_str_over(text, origin, &TrainConfig::default())
    }

    /// [`TrainConfig::from_toml_str`] with `base` in place of the embedded defaults: what the
    /// text does not set keeps `base`'s value (a policy's robot profile, for the commands that
    /// run one).
    pub fn from_toml_str_over(
        text: &str,
        origin: &Path,
        base: &TrainConfig,
    ) -> Result<Self, ConfigError> {
        let path = origin.to_path_buf();
        // The parser quotes the line it failed on and the value again: abridged.
        let parse_error = |e: toml::de::Error| ConfigError::Parse {
            path: path.clone(),
            message: crate::quote::abridge_message(&e.to_string()),
        };
        // Read on its own first: unknown fields and wrong types are reported with their line.
        let alone = toml::from_str::<TrainConfig>(text).map_err(parse_error)?;
        let mut written: toml::Table = toml::from_str(text).map_err(parse_error)?;
        let mut merged =
            toml::Table::try_from(base).expect("a TrainConfig always serialises to TOML");
        if let Some(robot) = alone.robot {
            written.remove("robot");
            let file = origin.parent().unwrap_or(Path::new("")).join(&robot.file);
            let params =
                crate::robot::RobotDescription::tt4_params_from_file(&file).map_err(|why| {
                    ConfigError::Invalid {
                        path: path.clone(),
                        error: ParamError::new("robot.file", robot.file.display(), &why),
                    }
                })?;
            let params = toml::Table::try_from(params).expect("parameters serialise to TOML");
            let sim = merged.get_mut("sim").and_then(|s| s.as_table_mut());
            sim.expect("a TrainConfig has [sim]")
                .insert("robot".into(), toml::Value::Table(params));
        }
        overlay(&mut merged, written);
        let cfg: TrainConfig = merged.try_into().map_err(parse_error)?;
        cfg.validate()
            .map_err(|error| ConfigError::Invalid { path, error })?;
        Ok(cfg)
    }

    /// Loads and validates a TOML file; every error names the file.
    pub fn from_toml_file(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// The configuration as TOML (e.g. to print the embedded defaults).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a TrainConfig always serialises to TOML")
    }
}

/// Writes `written` over `base`, table by table: a key present in both tables is merged if both
/// values are tables and replaced otherwise (arrays and enum values are replaced whole). Every
/// table of the embedded defaults is a struct (its enums serialize as strings); an enum whose
/// default serialized as a table would need replacing here, not merging.
pub fn overlay(base: &mut toml::Table, written: toml::Table) {
    for (key, value) in written {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(inner)), toml::Value::Table(over)) => overlay(inner, over),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

#[cfg(test)]
mod tests;
