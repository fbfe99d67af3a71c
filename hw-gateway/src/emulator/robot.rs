//! The emulated robot itself: the file that describes it (`emulate-robot --config`), how its
//! simulator is built from a draw of its randomization, and its sensors' bias and noise.
//!
//! The draw and its application are the trainer's ([`Perturbation::draw`] from
//! `perturbation_seed(faults.seed)`, [`Perturbation::build`]), so a test can run a policy on a
//! robot that is not its training model with exactly the perturbations training randomizes over.

use super::EmulatorConfig;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;
use tt4_shared::obs::{ObservationSpace, Observe};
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
    ObservationSpace::acc6_motors()
}

/// The emulated robot's file, laid out as the training config's tables: `[sim.robot]`,
/// `[sim.sim]`, `[sim.sim.terrain]` and `[randomization]` (alias `[perturbation]`).
#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotFile {
    pub sim: SimConfig,
    #[serde(alias = "perturbation")]
    pub randomization: RandomizationConfig,
}

impl RobotFile {
    /// Parses and validates TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, String> {
        Self::from_toml_str_over(text, &SimConfig::default())
    }

    /// [`RobotFile::from_toml_str`] with `sim` in place of the default robot: what the text does
    /// not set keeps `sim`'s value (the robot a policy was trained for, `emulate-robot --robot-of`).
    pub fn from_toml_str_over(text: &str, sim: &SimConfig) -> Result<Self, String> {
        let abridged = |e: toml::de::Error| tt4_shared::quote::abridge_message(&e.to_string());
        toml::from_str::<RobotFile>(text).map_err(abridged)?;
        let written: toml::Table = toml::from_str(text).map_err(abridged)?;
        let base = RobotFile {
            sim: sim.clone(),
            randomization: RandomizationConfig::default(),
        };
        let mut merged = toml::Table::try_from(base).map_err(|e| e.to_string())?;
        tt4_shared::config::overlay(&mut merged, written);
        // `[perturbation]` is the alias of `[randomization]`: the written table stands.
        if let Some(p) = merged.remove("perturbation") {
            merged.insert("randomization".into(), p);
        }
        let f: RobotFile = merged.try_into().map_err(abridged)?;
        f.sim.validate().map_err(|e| format!("sim.{e}"))?;
        f.randomization.validate().map_err(|e| e.to_string())?;
        Ok(f)
    }

    /// Loads and validates a file; errors name it.
    pub fn from_toml_file(path: &Path) -> Result<Self> {
        Self::from_toml_file_over(path, &SimConfig::default())
    }

    /// [`RobotFile::from_toml_str_over`] of a file; errors name it.
    pub fn from_toml_file_over(path: &Path, sim: &SimConfig) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        Self::from_toml_str_over(&text, sim).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }
}

/// The robot of `config`: settled on its base, then made the drawn robot (and settled again if
/// its statics changed), with the draw's own control delay and jitter (delay inside the robot;
/// the link's latency is the link's, applied as commands arrive).
pub fn build(config: &EmulatorConfig) -> Result<(Simulator, Perturbation)> {
    let r = config.faults.randomization(&config.randomization);
    r.validate()?;
    let perturbation = Perturbation::draw(&r, perturbation_seed(config.faults.seed));
    let start = Simulator::settled_on(&config.sim, config.base)?;
    Ok((perturbation.build(&start), perturbation))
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

/// The IMU readings (`acc6` of `acc6_space`, m/s²) and encoder positions (m) of `sim`, before
/// any sensor bias or noise (the simulator reports encoder positions: a perturbed robot's
/// physical rest lengths differ from them by its offsets).
pub fn read_sensors(
    sim: &Simulator,
    acc6_space: &ObservationSpace,
) -> ([f32; RODS], [f32; ACTION_DIM]) {
    assert_eq!(
        acc6_space.name(),
        "acc6",
        "the robot's IMUs are the acc6 space"
    );
    let mut acc = [0.0; RODS];
    acc6_space.observe(sim, &mut acc);
    let rest = sim.rest_lengths();
    let encoders = std::array::from_fn(|i| rest[i] as f32);
    (acc.map(|a| a as f32), encoders)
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
