//! One module per subcommand; each parses its arguments and prints its report.
pub mod bench;
pub mod cluster;
pub mod gateway;
pub mod render;
pub mod sim;
pub mod study;
pub mod up;

use anyhow::Result;
use std::path::Path;
use tt4_shared::params::{SimConfig, TerrainKind};

/// The simulator configuration: embedded defaults, overridden by a TOML file, then by flags.
pub fn sim_config(
    file: Option<&Path>,
    terrain: Option<&str>,
    seed: Option<u64>,
) -> Result<SimConfig> {
    let mut config = match file {
        Some(p) => SimConfig::from_toml_file(p).map_err(anyhow::Error::msg)?,
        None => SimConfig::default(),
    };
    if let Some(t) = terrain {
        config.sim.terrain.kind = t.parse::<TerrainKind>()?;
    }
    if let Some(s) = seed {
        config.sim.terrain.seed = s;
    }
    config.validate()?;
    Ok(config)
}

/// Prints `value` as one JSON object on stdout.
pub fn print_json(value: &impl serde::Serialize) -> Result<()> {
    println!("{}", serde_json::to_string_pretty(value)?);
    Ok(())
}
