//! Domain randomization: the `[randomization]` ranges of a training run or an emulated robot, and
//! the concrete robot one rollout runs ([`Perturbation`], drawn from a seed alone).
//!
//! One definition serves both sides: the trainer draws a [`Perturbation`] per rollout from the
//! sample's seed ([`crate::rollout::SampleId::perturbation_seed`]), the emulator draws one for its
//! robot from its `--seed`, and both apply it with [`Perturbation::build`] /
//! [`Perturbation::apply`] and read their sensors through [`SensorModel`]. Every range defaults to
//! off, and with every range off the perturbed path is bit-identical to the nominal one (the
//! draw is the nominal robot and applying it changes nothing).
//!
//! | field | draw, per rollout | model |
//! |---|---|---|
//! | `asymmetry` A | a_i ~ U[−A, A] per cable | physical rest length = encoder reading + a_i · l0_nominal |
//! | `motor_spread` S | f_i ~ U[1 − S, 1 + S] per motor | motor i's speed = f_i · `motor_speed_m_per_s` |
//! | `rod_mass` M | m_r ~ U[1 − M, 1 + M] · `rod_mass_kg` per rod | rapier mass (inertia scales with it) |
//! | `friction` [lo, hi] | μ ~ U[lo, hi] | every collider's friction (rod–ground μ) |
//! | `stiffness` K | U[1 − K, 1 + K] · k, all cables | cable law |
//! | `damping` C | U[1 − C, 1 + C] · c, all cables | cable law |
//! | `sensor_bias` B | b_j ~ U[−B, B] per sensed channel but the encoders | added to the reading |
//! | `sensor_noise_std` σ | (fixed) | N(0, σ²) added per such channel and step, own stream |
//! | `encoder_bias_m` B_e | b_j ~ U[−B_e, B_e] per encoder (`motors` channel) | added to the reading |
//! | `encoder_noise_std_m` σ_e | (fixed) | N(0, σ_e²) per encoder and step, own stream |
//! | `latency_ms` [lo, hi] | d ~ U[lo, hi] | command from o_t applied d + j_t later, in physics steps |
//! | `latency_jitter_ms` J, `latency_spike` p, `latency_spike_ms` [lo, hi] | (fixed) | j_t ~ Exp(mean J) + (with prob. p) U[lo, hi], per command, own stream; an overtaken command is dropped |
//!
//! Submodule `draw`: [`Perturbation`], its draw and application, and [`SensorModel`].

mod draw;

pub use draw::{Perturbation, SensorModel};

use crate::params::ParamError;
use crate::sim::link::JitterModel;
use serde::{Deserialize, Serialize};

/// Largest `asymmetry`: a fifth of the rest length already moves the robot's statics by
/// several cm; more is a different robot, not a calibration error.
pub const MAX_ASYMMETRY: f64 = 0.2;
/// Largest `motor_spread`, `rod_mass` and `stiffness`: a factor 1 − 0.9 = 0.1 keeps the quantity
/// positive (a motor that never moves, a massless rod or a slack-only cable is not a robot).
pub const MAX_FACTOR_SPREAD: f64 = 0.9;
/// Largest `latency_ms` bound (10 s) when no horizon is known.
pub const MAX_LATENCY_MS: f64 = 10_000.0;
/// Largest mean per-command jitter (ms): a tenth of a second is already a broken link.
pub const MAX_JITTER_MS: f64 = 100.0;

/// The randomization ranges (`[randomization]` of a training config or of an emulated robot).
/// Every field defaults to off; see the module doc for the model of each.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomizationConfig {
    /// ± fraction of the nominal rest length by which each cable's physical rest length differs
    /// from its encoder reading (cut length, spool calibration), in [0, 0.2].
    pub asymmetry: f64,
    /// ± fraction by which each motor's speed differs from `robot.motor_speed_m_per_s`, in [0, 0.9].
    pub motor_spread: f64,
    /// ± fraction by which each rod's mass differs from `robot.rod_mass_kg`, in [0, 0.9].
    pub rod_mass: f64,
    /// Range [min, max] of the ground friction coefficient μ; absent: `sim.friction`.
    pub friction: Option<[f64; 2]>,
    /// ± fraction of the cable stiffness k (one factor for all cables), in [0, 0.9].
    pub stiffness: f64,
    /// ± fraction of the cable damping c (one factor for all cables), in [0, 1].
    pub damping: f64,
    /// Std of Gaussian noise added at every step to every sensed channel but the encoders
    /// (observation units: m/s² for the IMUs).
    pub sensor_noise_std: f64,
    /// Each of those channels is offset by a constant bias drawn in ± this (observation units).
    pub sensor_bias: f64,
    /// Std of Gaussian noise added to every encoder reading (`motors` channel) at every step (m).
    pub encoder_noise_std_m: f64,
    /// Each encoder reading is offset by a constant bias drawn in ± this (m).
    pub encoder_bias_m: f64,
    /// Range [min, max] of the control delay (ms): the command computed from the observation at
    /// control step t is applied this much later, at physics-step resolution.
    pub latency_ms: [f64; 2],
    /// Mean of each command's extra delay on top of `latency_ms`, drawn again for every command
    /// from an exponential distribution (ms; [`crate::sim::link`]).
    pub latency_jitter_ms: f64,
    /// Probability that a command is held up by a spike, in [0, 1] ...
    pub latency_spike: f64,
    /// ... of an extra delay uniform in this range (ms).
    pub latency_spike_ms: [f64; 2],
    /// Time a robot whose statics changed (offsets, masses, stiffness) settles, motors held,
    /// before its rollout starts (s); 0 starts from the nominal settled state as it is.
    pub settle_s: f64,
}

impl Default for RandomizationConfig {
    fn default() -> Self {
        Self {
            asymmetry: 0.0,
            motor_spread: 0.0,
            rod_mass: 0.0,
            friction: None,
            stiffness: 0.0,
            damping: 0.0,
            sensor_noise_std: 0.0,
            sensor_bias: 0.0,
            encoder_noise_std_m: 0.0,
            encoder_bias_m: 0.0,
            latency_ms: [0.0, 0.0],
            latency_jitter_ms: 0.0,
            latency_spike: 0.0,
            latency_spike_ms: [0.0, 0.0],
            // A 5 % asymmetry moves rest lengths by up to 3 cm. After 1 s the largest node speed
            // is ≤ 0.1 m/s at 2 % (≤ 0.17 at 5 %), after 2 s ≤ 0.04 (≤ 0.07), against 0.02–0.04
            // m/s of the nominal start itself (docs/model.md, "Randomization"): 1 s costs a fifth
            // of a 5-s rollout and leaves motion of the order the start state already has.
            settle_s: 1.0,
        }
    }
}

fn within(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ParamError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(ParamError::new(
            field,
            v,
            &format!("must be a number in [{lo}, {hi}]"),
        ))
    }
}

fn range(field: &str, r: [f64; 2], lo: f64, hi: f64) -> Result<(), ParamError> {
    let shown = format!("[{}, {}]", r[0], r[1]);
    if !(r[0].is_finite() && r[1].is_finite()) {
        return Err(ParamError::new(field, shown, "bounds must be finite"));
    }
    if r[0] > r[1] {
        return Err(ParamError::new(field, shown, "min must not exceed max"));
    }
    if r[0] < lo || r[1] > hi {
        return Err(ParamError::new(
            field,
            shown,
            &format!("must lie inside [{lo}, {hi}]"),
        ));
    }
    Ok(())
}

impl RandomizationConfig {
    /// True when nothing is randomized: every draw is the nominal robot.
    pub fn is_off(&self) -> bool {
        self.spreads_nothing() && self.friction.is_none() && self.latency_ms == [0.0, 0.0]
    }

    /// True when no field that draws per robot or per step has a width (the one list of them;
    /// friction and latency, which may also be set to a fixed value, are the callers').
    fn spreads_nothing(&self) -> bool {
        [
            self.asymmetry,
            self.motor_spread,
            self.rod_mass,
            self.stiffness,
            self.damping,
            self.sensor_noise_std,
            self.sensor_bias,
            self.encoder_noise_std_m,
            self.encoder_bias_m,
        ]
        .iter()
        .all(|&v| v == 0.0)
            && self.jitter().is_none()
    }

    /// The per-command jitter of the link ([`crate::sim::link`]).
    pub fn jitter(&self) -> JitterModel {
        JitterModel {
            mean_ms: self.latency_jitter_ms,
            spike: self.latency_spike,
            spike_ms: self.latency_spike_ms,
        }
    }

    /// True when every draw is the same robot (no range has width and no noise is drawn), such
    /// as a fixed latency or friction: one rollout per base says all there is to say.
    pub fn is_fixed(&self) -> bool {
        let fixed = |r: [f64; 2]| r[0] == r[1];
        self.spreads_nothing() && self.friction.is_none_or(fixed) && fixed(self.latency_ms)
    }

    /// Checks every range; the error names the field (`randomization.…`) and the value.
    pub fn validate(&self) -> Result<(), ParamError> {
        within(
            "randomization.asymmetry",
            self.asymmetry,
            0.0,
            MAX_ASYMMETRY,
        )?;
        let spread = MAX_FACTOR_SPREAD;
        within("randomization.motor_spread", self.motor_spread, 0.0, spread)?;
        within("randomization.rod_mass", self.rod_mass, 0.0, spread)?;
        if let Some(f) = self.friction {
            range("randomization.friction", f, 0.0, 10.0)?;
        }
        within("randomization.stiffness", self.stiffness, 0.0, spread)?;
        within("randomization.damping", self.damping, 0.0, 1.0)?;
        within(
            "randomization.sensor_noise_std",
            self.sensor_noise_std,
            0.0,
            f64::MAX,
        )?;
        within("randomization.sensor_bias", self.sensor_bias, 0.0, f64::MAX)?;
        within(
            "randomization.encoder_noise_std_m",
            self.encoder_noise_std_m,
            0.0,
            f64::MAX,
        )?;
        within(
            "randomization.encoder_bias_m",
            self.encoder_bias_m,
            0.0,
            f64::MAX,
        )?;
        range(
            "randomization.latency_ms",
            self.latency_ms,
            0.0,
            MAX_LATENCY_MS,
        )?;
        within(
            "randomization.latency_jitter_ms",
            self.latency_jitter_ms,
            0.0,
            MAX_JITTER_MS,
        )?;
        within("randomization.latency_spike", self.latency_spike, 0.0, 1.0)?;
        range(
            "randomization.latency_spike_ms",
            self.latency_spike_ms,
            0.0,
            MAX_LATENCY_MS,
        )?;
        within("randomization.settle_s", self.settle_s, 0.0, 60.0)
    }

    /// [`Self::validate`], and the latency must be shorter than a horizon of `horizon_s`: a
    /// command applied after the rollout ended never acts.
    pub fn validate_for_horizon(&self, horizon_s: f64) -> Result<(), ParamError> {
        self.validate()?;
        // Rounded for the message: 3 × 0.1 s is 300.00000000000006 ms in f64.
        let horizon_ms = (horizon_s * 1e9).round() / 1e6;
        if self.latency_ms[1] >= horizon_ms {
            return Err(ParamError::new(
                "randomization.latency_ms",
                format!("[{}, {}]", self.latency_ms[0], self.latency_ms[1]),
                &format!("must be shorter than the horizon ({horizon_ms} ms)"),
            ));
        }
        Ok(())
    }
}
