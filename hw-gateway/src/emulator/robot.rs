//! The emulated robot itself: the file that describes it (`emulate-robot --config`), how its
//! simulator is built from a draw of its randomization, and its sensors' bias and noise.
//!
//! The draw and its application are the trainer's ([`Perturbation::draw`] from
//! `perturbation_seed(faults.seed)`, [`Perturbation::build`]), so a test can run a policy on a
//! robot that is not its training model with exactly the perturbations training randomizes over.

use super::EmulatorConfig;
use anyhow::{Context, Result};
use serde::Deserialize;
use std::path::Path;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::{Perturbation, RandomizationConfig, SensorModel};
use tt4_shared::seed::perturbation_seed;
use tt4_shared::sim::Simulator;
use tt4_shared::state::{ACTION_DIM, RODS};

/// Sensor channels of a frame, in the order the bias is drawn: the six IMUs, then the 24
/// encoders, which is the observation of an `acc6` (first 6) or `acc6+motors` policy.
pub const SENSOR_CHANNELS: usize = RODS + ACTION_DIM;

/// A frame's readings as an observation space (`acc6+motors`): what its sensor model draws for,
/// the IMUs with `sensor_*`, the encoders with `encoder_*`.
pub fn frame_space() -> ObservationSpace {
    ObservationSpace::parse("acc6+motors").expect("acc6+motors is a known space")
}

/// The emulated robot's file, laid out as the training config's tables: `[sim.robot]`,
/// `[sim.sim]`, `[sim.sim.terrain]` and `[randomization]` (alias `[perturbation]`).
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotFile {
    pub sim: SimConfig,
    #[serde(alias = "perturbation")]
    pub randomization: RandomizationConfig,
}

impl RobotFile {
    /// Parses and validates TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, String> {
        let f: RobotFile =
            toml::from_str(text).map_err(|e| tt4_shared::quote::abridge_message(&e.to_string()))?;
        f.sim.validate().map_err(|e| format!("sim.{e}"))?;
        f.randomization.validate().map_err(|e| e.to_string())?;
        Ok(f)
    }

    /// Loads and validates a file; errors name it.
    pub fn from_toml_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        Self::from_toml_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }
}

/// The robot of `config`: settled on its base, then made the drawn robot (and settled again if
/// its statics changed), with the control delay of the draw plus the part of the link's loop
/// latency that whole cycles do not produce ([`crate::faults::FaultConfig::sim_delay_ms`]).
pub fn build(config: &EmulatorConfig) -> Result<(Simulator, Perturbation)> {
    let r = config.faults.randomization(&config.randomization);
    r.validate()?;
    let perturbation = Perturbation::draw(&r, perturbation_seed(config.faults.seed));
    let start = Simulator::settled_on(&config.sim, config.base)?;
    let mut sim = perturbation.build(&start);
    let link_ms = config
        .faults
        .sim_delay_ms(config.period, config.sim.sim.control_period_s);
    sim.set_control_delay_ms(perturbation.latency_ms + link_ms);
    Ok((sim, perturbation))
}

/// The frame's readings with the robot's sensor bias and noise.
pub fn corrupt(
    (acc, encoders): ([f32; RODS], [f32; ACTION_DIM]),
    sensors: &mut SensorModel,
) -> ([f32; RODS], [f32; ACTION_DIM]) {
    let mut v = [0.0f64; SENSOR_CHANNELS];
    for (o, &a) in v.iter_mut().zip(acc.iter().chain(&encoders)) {
        *o = a as f64;
    }
    sensors.corrupt(&mut v);
    (
        std::array::from_fn(|i| v[i] as f32),
        std::array::from_fn(|i| v[RODS + i] as f32),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_takes_the_training_configs_tables_and_names_bad_fields() {
        let f = RobotFile::from_toml_str(
            "[sim.robot]\nrod_mass_kg = 0.5\n[perturbation]\nfriction = [0.5, 0.7]\nasymmetry = 0.02\n",
        )
        .unwrap();
        assert_eq!(f.sim.robot.rod_mass_kg, 0.5);
        assert_eq!(f.randomization.friction, Some([0.5, 0.7]));
        let e = RobotFile::from_toml_str("[randomization]\nrod_mass = -0.1\n").unwrap_err();
        assert!(e.contains("randomization.rod_mass = -0.1"), "{e}");
        let e = RobotFile::from_toml_str("[sim.robot]\nrod_mass_kg = -1.0\n").unwrap_err();
        assert!(e.contains("sim.robot.rod_mass_kg"), "{e}");
        assert!(RobotFile::from_toml_str("[robot]\nrod_mass_kg = 0.5\n").is_err());
    }
}
