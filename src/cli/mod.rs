//! One module per subcommand; each parses its arguments and prints its report.
pub mod bench;
pub mod calibrate;
pub mod certify;
pub mod cluster;
pub mod gateway;
pub mod net;
pub mod policy_file;
pub mod render;
pub mod robustness;
pub mod seeds;
pub mod sim;
pub mod study;
pub mod up;

use anyhow::Result;
use std::path::Path;
use tt4_shared::config::TrainConfig;
use tt4_shared::params::{SimConfig, TerrainKind};

/// The simulator configuration: embedded defaults, overridden by a TOML file, then by flags.
///
/// The file is read as `up` reads it, a whole training configuration, so that one file and one
/// spelling (`[sim.robot]`, `[sim.sim]`, `[sim.sim.terrain]`) serve every command; only its
/// `sim` part is used here, but every field is validated.
pub fn sim_config(
    file: Option<&Path>,
    terrain: Option<&str>,
    seed: Option<u64>,
) -> Result<SimConfig> {
    let config = match file {
        Some(p) => read_config(p)?.sim,
        None => SimConfig::default(),
    };
    with_terrain(config, terrain, seed)
}

/// A training configuration file over the embedded defaults; errors name the file.
pub fn read_config(path: &Path) -> Result<TrainConfig> {
    TrainConfig::from_toml_file(path).map_err(|e| with_spelling_hint(path, e.into()))
}

/// `config` with the `--terrain` and `--seed` flags applied, validated.
pub fn with_terrain(
    mut config: SimConfig,
    terrain: Option<&str>,
    seed: Option<u64>,
) -> Result<SimConfig> {
    if let Some(t) = terrain {
        config.sim.terrain.kind = t.parse::<TerrainKind>()?;
    }
    if let Some(s) = seed {
        config.sim.terrain.seed = s;
    }
    config.validate()?;
    Ok(config)
}

/// Adds the right spelling to the error of a file written in the simulator's own layout
/// (`[robot]`, `[sim] dt_s`, `[sim.terrain]`), which `up` never accepted.
pub(crate) fn with_spelling_hint(path: &Path, e: anyhow::Error) -> anyhow::Error {
    let Some(table) = std::fs::read_to_string(path)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
    else {
        return e;
    };
    let sim = table.get("sim").and_then(|s| s.as_table());
    let old = [
        "dt_s",
        "terrain",
        "control_period_s",
        "friction",
        "gravity_m_per_s2",
    ];
    if table.contains_key("robot") || sim.is_some_and(|s| old.iter().any(|k| s.contains_key(*k))) {
        return e.context(format!(
            "{}: robot and simulator parameters go in [sim.robot], [sim.sim] and \
             [sim.sim.terrain], as for `up`",
            path.display()
        ));
    }
    e
}

/// Prints `value` as one JSON object on stdout.
pub fn print_json(value: &impl serde::Serialize) -> Result<()> {
    println!("{}", serde_json::to_string_pretty(value)?);
    Ok(())
}
