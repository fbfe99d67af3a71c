//! A tensegrity described in a file (`robots/*.toml`, every field in docs/robots.md): its nodes,
//! rods, cable sets, motors and sensors, checked before anything is built.
//!
//! [`RobotDescription::validate`] refuses a description that cannot stand, naming the field: a
//! member on a node that does not exist, a member listed twice, a node that ends no rod or two,
//! a node held by fewer than two cables, a sensor on a rod that does not exist, a motor window
//! that does not contain the cables' rest length, any value out of its range.
//!
//! The simulator builds one topology today, the TT-4's six-bar (12 nodes, 6 rods, 24 actuated
//! cables of one kind, an accelerometer on every rod): [`RobotDescription::tt4_params`] gives a
//! description of that structure as the [`RobotParams`] the simulator reads, and names the first
//! field where another description departs from it. `robots/tt4.toml` and
//! `robots/tt4-hardware.toml` are the presets [`RobotParams::tt4_nominal`] and
//! [`RobotParams::tt4_hardware`], value for value.

use crate::geometry::{CABLES_NODES, RODS_NODES};
use crate::params::{ParamError, RobotParams, SimConfig, non_negative, positive};
use crate::state::{NODES, RODS};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A robot as its file describes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotDescription {
    /// What the robot is called (a policy records it).
    pub name: String,
    pub nodes: Nodes,
    pub rods: Rods,
    /// The cable sets (`[[cables]]`), each of one kind; their members in order are the cables'
    /// order, the actuated ones the motors' order.
    pub cables: Vec<CableSet>,
    pub motors: Motors,
    pub sensors: Sensors,
}

/// Where the nodes are built: by a named generator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Nodes {
    /// `six-bar`: the 12 nodes of the six-bar icosahedron at the Jessen build geometry for the
    /// rod length (NTRT's `sixBarModel` numbering).
    pub generator: String,
}

/// The rods: node pairs and one rod kind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rods {
    /// (node a, node b) per rod; the rod's axis points from b to a.
    pub members: Vec<[usize; 2]>,
    /// Node to node (m).
    pub length_m: f64,
    /// Collision radius (m).
    pub radius_m: f64,
    pub mass_kg: f64,
}

/// A set of cables of one kind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CableSet {
    /// (node, node) per cable.
    pub members: Vec<[usize; 2]>,
    /// k (N/m).
    pub stiffness_n_per_m: f64,
    /// c (N s/m), clipped so that |c l̇| ≤ |k (l − l0)|.
    pub damping_ns_per_m: f64,
    /// Tension at the build geometry (N): the rest length is l_build − T0 / k.
    pub pretension_n: f64,
    /// Radial offset of the anchors from the rod axis at the end caps (m).
    pub anchor_radius_m: f64,
    /// A motor sets each cable's rest length (`[motors]`); a passive cable keeps its own.
    pub actuated: bool,
}

/// The motors of the actuated cables.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motors {
    /// Speed limit on the rest length (m/s).
    pub speed_m_per_s: f64,
    /// The largest tension a motor pulls against (N).
    pub max_tension_n: f64,
    /// The rest-length window a motor reaches (m).
    pub rest_length_min_m: f64,
    pub rest_length_max_m: f64,
}

/// What the robot measures of itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensors {
    /// Rods carrying an accelerometer along their axis.
    pub imu_rods: Vec<usize>,
    /// Every actuated cable's motor reports its rest length.
    pub encoders: bool,
}

/// The node count of each generator.
fn generated_nodes(generator: &str) -> Option<usize> {
    match generator {
        "six-bar" => Some(NODES),
        _ => None,
    }
}

impl RobotDescription {
    /// Reads and checks a description; every error names the file and the field.
    pub fn from_file(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
        Self::from_toml_str(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// The simulator's parameters of the six-bar described in `path` ([`Self::from_file`], then
    /// [`Self::tt4_params`]); every error names the file and the field.
    pub fn tt4_params_from_file(path: &Path) -> Result<RobotParams, String> {
        Self::from_file(path)?
            .tt4_params()
            .map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Parses and checks TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, String> {
        let d: Self =
            toml::from_str(text).map_err(|e| crate::quote::abridge_message(&e.to_string()))?;
        d.validate().map_err(|e| e.to_string())?;
        Ok(d)
    }

    /// Checks that the structure can stand: members, values, sensors, the motors' window.
    pub fn validate(&self) -> Result<(), ParamError> {
        if self.name.trim().is_empty() {
            return Err(ParamError::new("name", "\"\"", "must name the robot"));
        }
        let nodes = generated_nodes(&self.nodes.generator).ok_or_else(|| {
            ParamError::new("nodes.generator", &self.nodes.generator, "known: six-bar")
        })?;
        let mut seen: Vec<([usize; 2], String)> = Vec::new();
        let mut rods_at = vec![0usize; nodes];
        let mut cables_at = vec![0usize; nodes];
        let mut member = |field: String, m: [usize; 2]| -> Result<(), ParamError> {
            let value = format!("[{}, {}]", m[0], m[1]);
            if let Some(&n) = m.iter().find(|&&n| n >= nodes) {
                let why = format!("node {n} does not exist (the nodes are 0–{})", nodes - 1);
                return Err(ParamError::new(&field, value, &why));
            }
            if m[0] == m[1] {
                return Err(ParamError::new(&field, value, "joins a node to itself"));
            }
            let key = [m[0].min(m[1]), m[0].max(m[1])];
            if let Some((_, first)) = seen.iter().find(|(k, _)| *k == key) {
                let why = format!("the same node pair as {first}");
                return Err(ParamError::new(&field, value, &why));
            }
            seen.push((key, field));
            Ok(())
        };
        if self.rods.members.is_empty() {
            return Err(ParamError::new("rods.members", "[]", "a robot needs rods"));
        }
        for (i, &m) in self.rods.members.iter().enumerate() {
            member(format!("rods.members[{i}]"), m)?;
            for n in m {
                rods_at[n] += 1;
            }
        }
        if self.cables.is_empty() {
            return Err(ParamError::new("cables", "[]", "a robot needs cables"));
        }
        for (s, set) in self.cables.iter().enumerate() {
            for (i, &m) in set.members.iter().enumerate() {
                member(format!("cables[{s}].members[{i}]"), m)?;
                for n in m {
                    cables_at[n] += 1;
                }
            }
            let field = |f: &str| format!("cables[{s}].{f}");
            positive(&field("stiffness_n_per_m"), set.stiffness_n_per_m)?;
            non_negative(&field("damping_ns_per_m"), set.damping_ns_per_m)?;
            non_negative(&field("pretension_n"), set.pretension_n)?;
            non_negative(&field("anchor_radius_m"), set.anchor_radius_m)?;
        }
        if let Some(n) = (0..nodes).find(|&n| rods_at[n] != 1) {
            let why = format!(
                "node {n} ends {} rods: every node ends exactly one",
                rods_at[n]
            );
            return Err(ParamError::new("rods.members", n, &why));
        }
        if let Some(n) = (0..nodes).find(|&n| cables_at[n] < 2) {
            let why = format!(
                "node {n} is held by {} cable(s): a node needs at least two besides its rod",
                cables_at[n]
            );
            return Err(ParamError::new("cables", n, &why));
        }
        for (i, &r) in self.sensors.imu_rods.iter().enumerate() {
            if r >= self.rods.members.len() {
                let why = format!("rod {r} does not exist ({} rods)", self.rods.members.len());
                return Err(ParamError::new(&format!("sensors.imu_rods[{i}]"), r, &why));
            }
            if self.sensors.imu_rods[..i].contains(&r) {
                let why = "listed twice";
                return Err(ParamError::new(&format!("sensors.imu_rods[{i}]"), r, why));
            }
        }
        if !self
            .cables
            .iter()
            .any(|s| s.actuated && !s.members.is_empty())
        {
            return Err(ParamError::new(
                "cables",
                "no actuated cable",
                "nothing can move it",
            ));
        }
        // The ranges of every value and the motors' window around the actuated cables' rest
        // length, as the simulator checks its parameters, reported under this file's names.
        for set in self.cables.iter().filter(|s| s.actuated) {
            let config = SimConfig {
                robot: self.params_with(set),
                ..SimConfig::default()
            };
            config.validate().map_err(|e| self.renamed(e))?;
        }
        Ok(())
    }

    /// The simulator's parameters for this robot with its cables all of `set`'s kind.
    fn params_with(&self, set: &CableSet) -> RobotParams {
        RobotParams {
            rod_length_m: self.rods.length_m,
            rod_radius_m: self.rods.radius_m,
            rod_mass_kg: self.rods.mass_kg,
            cable_stiffness_n_per_m: set.stiffness_n_per_m,
            cable_damping_ns_per_m: set.damping_ns_per_m,
            pretension_n: set.pretension_n,
            motor_speed_m_per_s: self.motors.speed_m_per_s,
            max_tension_n: self.motors.max_tension_n,
            rest_length_min_m: self.motors.rest_length_min_m,
            rest_length_max_m: self.motors.rest_length_max_m,
            cable_anchor_radius_m: set.anchor_radius_m,
        }
    }

    /// A parameter error under this file's field names.
    fn renamed(&self, mut e: ParamError) -> ParamError {
        let names = [
            ("robot.rod_length_m", "rods.length_m"),
            ("robot.rod_radius_m", "rods.radius_m"),
            ("robot.rod_mass_kg", "rods.mass_kg"),
            ("robot.cable_stiffness_n_per_m", "cables.stiffness_n_per_m"),
            ("robot.cable_damping_ns_per_m", "cables.damping_ns_per_m"),
            ("robot.pretension_n", "cables.pretension_n"),
            ("robot.cable_anchor_radius_m", "cables.anchor_radius_m"),
            ("robot.motor_speed_m_per_s", "motors.speed_m_per_s"),
            ("robot.max_tension_n", "motors.max_tension_n"),
            ("robot.rest_length_min_m", "motors.rest_length_min_m"),
            ("robot.rest_length_max_m", "motors.rest_length_max_m"),
        ];
        if let Some((_, ours)) = names.iter().find(|(theirs, _)| *theirs == e.field) {
            e.field = (*ours).into();
        }
        e
    }

    /// This description as the parameters of the simulator's TT-4 six-bar; the first field
    /// where it departs from that structure is named.
    pub fn tt4_params(&self) -> Result<RobotParams, ParamError> {
        let only = |field: &str, value: String, what: &str| {
            let why = format!("the simulator builds the TT-4's six-bar only: {what}");
            Err(ParamError::new(field, value, &why))
        };
        if self.nodes.generator != "six-bar" {
            return only("nodes.generator", self.nodes.generator.clone(), "six-bar");
        }
        let rods: Vec<[usize; 2]> = RODS_NODES.iter().map(|&(a, b)| [a, b]).collect();
        if self.rods.members != rods {
            return only(
                "rods.members",
                format!("{:?}", self.rods.members),
                "its 6 rods",
            );
        }
        let [set] = self.cables.as_slice() else {
            let n = self.cables.len();
            return only("cables", format!("{n} sets"), "one set of 24 cables");
        };
        let cables: Vec<[usize; 2]> = CABLES_NODES.iter().map(|&(a, b)| [a, b]).collect();
        if set.members != cables {
            let value = format!("{} members", set.members.len());
            return only("cables[0].members", value, "its 24 cables in motor order");
        }
        if !set.actuated {
            return only("cables[0].actuated", "false".into(), "every cable actuated");
        }
        let all: Vec<usize> = (0..RODS).collect();
        if self.sensors.imu_rods != all || !self.sensors.encoders {
            let value = format!("{:?}", self.sensors.imu_rods);
            return only(
                "sensors",
                value,
                "an IMU on every rod and an encoder per motor",
            );
        }
        Ok(self.params_with(set))
    }
}

#[cfg(test)]
mod tests;
