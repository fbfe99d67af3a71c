//! Physical parameters of the TT-4 and of the simulator, with the "TT-4 nominal" defaults of
//! docs/model.md (with the source of every number) and the "Jianlan" set as a named alternative. Everything can
//! be overridden from TOML (`[robot]`, `[sim]`, `[sim.terrain]`); [`SimConfig::validate`] rejects
//! impossible values with a message naming the field and the value.

use serde::{Deserialize, Serialize};
use std::path::Path;

pub mod bounds;
mod terrain;
pub use terrain::{START_PATCH_HALF_M, TerrainKind, TerrainParams};

/// Default cable anchor radius (m); the choice is explained in `tt4_shared::sim::anchor`.
pub const ANCHOR_RADIUS_M: f64 = 0.008;

/// Robot parameters (SI units).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotParams {
    /// Rod length node to node (m).
    pub rod_length_m: f64,
    /// Rod collision radius (m).
    pub rod_radius_m: f64,
    /// Mass of one rod (kg).
    pub rod_mass_kg: f64,
    /// Cable stiffness k (N/m).
    pub cable_stiffness_n_per_m: f64,
    /// Cable damping c (N s/m), clipped so that |c l̇| ≤ |k (l − l0)| (NTRT).
    pub cable_damping_ns_per_m: f64,
    /// Pretension at the Jessen build geometry (N): l0_nominal = l_build − T0 / k.
    pub pretension_n: f64,
    /// Motor speed limit on the rest length (m/s).
    pub motor_speed_m_per_s: f64,
    /// Maximum cable tension the motor will pull against (N).
    pub max_tension_n: f64,
    /// Lower end of the rest-length window (m).
    pub rest_length_min_m: f64,
    /// Upper end of the rest-length window (m).
    pub rest_length_max_m: f64,
    /// Radial offset of the cable anchors from the rod axis at the end caps (m, ≤ the rod radius).
    /// The offset is what stops a rod spinning about its own axis; 0 puts the anchors on the axis,
    /// where rods spin freely (see `tt4_shared::sim::anchor`).
    pub cable_anchor_radius_m: f64,
}

impl RobotParams {
    /// The default "TT-4 nominal" set: seed-paper rod length, B. Cera's TT-4 cable and motor values.
    pub fn tt4_nominal() -> Self {
        Self {
            rod_length_m: 1.033,
            rod_radius_m: 0.0127,
            rod_mass_kg: 0.45,
            cable_stiffness_n_per_m: 515.0,
            cable_damping_ns_per_m: 20.0,
            pretension_n: 17.5,
            motor_speed_m_per_s: 0.15,
            max_tension_n: 1000.0,
            rest_length_min_m: 0.01,
            rest_length_max_m: 0.70,
            cable_anchor_radius_m: ANCHOR_RADIUS_M,
        }
    }

    /// E. Zhu's "TT4 parameters for Jianlan" (NTRT commit bbe80a5a).
    pub fn jianlan() -> Self {
        Self {
            rod_length_m: 1.04,
            rod_radius_m: 0.014,
            rod_mass_kg: 0.529,
            cable_stiffness_n_per_m: 258.25,
            cable_damping_ns_per_m: 10.0,
            pretension_n: 10.0,
            motor_speed_m_per_s: 0.05,
            max_tension_n: 4000.0,
            rest_length_min_m: 0.01,
            rest_length_max_m: 0.70,
            cable_anchor_radius_m: ANCHOR_RADIUS_M,
        }
    }

    /// The TT-4 hardware's actuation: "TT-4 nominal" inside the motors' own limits, the profile
    /// a policy meant for the real robot trains in (and that the gateway's
    /// [`MotorLimits`](../../tt4_hw_gateway/safety/struct.MotorLimits.html) derive from).
    ///
    /// - Rest-length window 0.50–0.66 m: B. Cera's TT-4 walking controller clamps every cable's
    ///   length command to 0.52–0.68 m and converts length to rest length by −0.0187 m, i.e. a
    ///   rest-length window of 0.5013–0.6613 m (NTRT branch `ThrusterControl`, commit `4960900b`,
    ///   `src/dev/bcera/TT4_MPC_Walking/controllers/T6RollingControllerPrism.cpp`, lines
    ///   754–757), the 0.50–0.66 m of the hardware literature. The nominal rest length
    ///   (0.587 m) lies inside it; [`SimConfig::validate`] checks that.
    /// - Motor speed 0.15 m/s: the same author's TT-4 model (`targetVelocity`, same branch,
    ///   `TT4_MPC_Walking/PrismModel_modified.cpp`), as in "TT-4 nominal".
    /// - Maximum tension 1000 N: an estimate, not a measured motor limit. No public TT-4 source we
    ///   found gives the motors' stall tension (Cera's model sets 10 000 N, i.e. no limit); 1000 N
    ///   is NTRT's `tgBasicActuator` default and far above the ≈ 18 N pretension and the
    ///   ≈ 40 N a 0.66 m window lets a cable reach in the gait, so it never binds.
    pub fn tt4_hardware() -> Self {
        Self {
            rest_length_min_m: 0.50,
            rest_length_max_m: 0.66,
            motor_speed_m_per_s: 0.15,
            max_tension_n: 1000.0,
            ..Self::tt4_nominal()
        }
    }

    /// A named parameter set: `tt4-nominal`, `tt4-hardware` or `jianlan`.
    pub fn preset(name: &str) -> Result<Self, ParamError> {
        match name {
            "tt4-nominal" => Ok(Self::tt4_nominal()),
            "tt4-hardware" => Ok(Self::tt4_hardware()),
            "jianlan" => Ok(Self::jianlan()),
            other => Err(ParamError::new(
                "robot.preset",
                other,
                "known presets: tt4-nominal, tt4-hardware, jianlan",
            )),
        }
    }

    /// Anchor-to-anchor cable length at the Jessen build geometry (m).
    pub fn build_cable_length_m(&self) -> f64 {
        crate::geometry::jessen_anchor_length(self.rod_length_m, self.cable_anchor_radius_m)
    }

    /// Nominal rest length l0 = l_build − T0/k (m).
    pub fn nominal_rest_length_m(&self) -> f64 {
        self.build_cable_length_m() - self.pretension_n / self.cable_stiffness_n_per_m
    }
}

impl Default for RobotParams {
    fn default() -> Self {
        Self::tt4_nominal()
    }
}

/// Simulator parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimParams {
    /// Physics step (s). Explicit cable forces need ≤ 1 ms for the TT-4 values.
    pub dt_s: f64,
    /// Control period (s): one control step is `control_period_s / dt_s` physics steps.
    pub control_period_s: f64,
    /// Gravity magnitude (m/s²), along −z.
    pub gravity_m_per_s2: f64,
    /// Rod–ground (and rod–rod) friction coefficient.
    pub friction: f64,
    /// rapier solver substeps per physics step. 1 by default: rapier holds user forces constant
    /// over its substeps while positions move, which for n > 1 substeps makes an explicit spring
    /// gain energy (per step by ≈ (1 − (n+1)/(2n)) (ω dt)², measured: 12 J → 190 J in 2 s
    /// undamped at n = 4), whereas n = 1 is symplectic Euler and conserves it.
    pub solver_iterations: usize,
    /// Time the start state settles after the drop (s).
    pub settle_s: f64,
    /// Blow-up threshold on any node speed (m/s).
    pub max_node_speed_m_per_s: f64,
    /// Blow-up threshold on a cable's geometric strain (l − l_build) / l_build.
    pub max_cable_strain: f64,
    pub terrain: TerrainParams,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            dt_s: 0.001,
            control_period_s: 0.1,
            gravity_m_per_s2: 9.81,
            friction: 1.0,
            solver_iterations: 1,
            settle_s: 2.0,
            max_node_speed_m_per_s: 50.0,
            max_cable_strain: 0.5,
            terrain: TerrainParams::default(),
        }
    }
}

impl SimParams {
    /// Physics steps per control step.
    pub fn substeps(&self) -> usize {
        (self.control_period_s / self.dt_s).round() as usize
    }
}

/// Robot and simulator parameters together: what a `tt4_shared::sim::Simulator` is built from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub robot: RobotParams,
    pub sim: SimParams,
}

/// A parameter that is out of range or unknown, naming the field and the value (abridged,
/// [`crate::quote::abridge`]: a value of megabytes is quoted by its start and its size).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field} = {value}: {why}")]
pub struct ParamError {
    pub field: String,
    pub value: String,
    pub why: String,
}

impl ParamError {
    pub fn new(field: &str, value: impl std::fmt::Display, why: &str) -> Self {
        Self {
            field: field.into(),
            value: crate::quote::abridge(&value.to_string()).into_owned(),
            why: why.into(),
        }
    }
}

/// `v` is finite and > 0, else an error naming `field`.
pub fn positive(field: &str, v: f64) -> Result<(), ParamError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ParamError::new(field, v, "must be a finite number > 0"))
    }
}

/// `v` is finite and ≥ 0, else an error naming `field`.
pub fn non_negative(field: &str, v: f64) -> Result<(), ParamError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ParamError::new(field, v, "must be a finite number ≥ 0"))
    }
}

impl SimConfig {
    /// The TT-4 hardware (its motors' rest-length window) on the default simulator: the
    /// simulator of the embedded training defaults.
    pub fn tt4_hardware() -> Self {
        Self {
            robot: RobotParams::tt4_hardware(),
            ..Self::default()
        }
    }

    /// The robot the baselines run on: this one with at least the nominal TT-4 model's
    /// rest-length window (0.01–0.70 m). The hand gait rolls by contracting one cable to the
    /// window's lower end; with the hardware's 0.50 m it does not tip the robot at all (0.06 m in
    /// 60 s), so a ratio against it there would say nothing.
    pub fn for_baselines(&self) -> SimConfig {
        let nominal = RobotParams::tt4_nominal();
        let mut s = self.clone();
        s.robot.rest_length_min_m = s.robot.rest_length_min_m.min(nominal.rest_length_min_m);
        s.robot.rest_length_max_m = s.robot.rest_length_max_m.max(nominal.rest_length_max_m);
        s
    }

    /// Checks every parameter: the range of each ([`bounds`]), then those that depend on
    /// another; the first impossible one is reported.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.validate_ranges()?;
        let r = &self.robot;
        if r.rod_radius_m >= r.rod_length_m / 4.0 {
            return Err(ParamError::new(
                "robot.rod_radius_m",
                r.rod_radius_m,
                "must be below a quarter of the rod length",
            ));
        }
        if r.cable_anchor_radius_m > r.rod_radius_m {
            return Err(ParamError::new(
                "robot.cable_anchor_radius_m",
                r.cable_anchor_radius_m,
                &format!(
                    "anchors sit on the end cap: at most the rod radius {} m",
                    r.rod_radius_m
                ),
            ));
        }
        if r.rest_length_min_m >= r.rest_length_max_m {
            return Err(ParamError::new(
                "robot.rest_length_min_m",
                format!("{} (max {})", r.rest_length_min_m, r.rest_length_max_m),
                "the rest-length window is inverted: min must be below max",
            ));
        }
        let l0 = r.nominal_rest_length_m();
        if !(r.rest_length_min_m..=r.rest_length_max_m).contains(&l0) {
            return Err(ParamError::new(
                "robot.pretension_n",
                r.pretension_n,
                &format!(
                    "gives a nominal rest length of {l0:.4} m outside the window [{}, {}] m",
                    r.rest_length_min_m, r.rest_length_max_m
                ),
            ));
        }
        let s = &self.sim;
        if s.dt_s > 0.01 {
            return Err(ParamError::new(
                "sim.dt_s",
                s.dt_s,
                "explicit cable forces are unstable above 10 ms (use ≤ 1 ms)",
            ));
        }
        let ratio = s.control_period_s / s.dt_s;
        if ratio < 1.0 || (ratio - ratio.round()).abs() > 1e-6 {
            return Err(ParamError::new(
                "sim.control_period_s",
                s.control_period_s,
                "must be a whole multiple of sim.dt_s",
            ));
        }
        s.terrain.validate()
    }

    /// Parses TOML text; unknown fields and impossible values are errors.
    pub fn from_toml_str(text: &str) -> Result<Self, String> {
        let cfg: SimConfig =
            toml::from_str(text).map_err(|e| crate::quote::abridge_message(&e.to_string()))?;
        cfg.validate().map_err(|e| e.to_string())?;
        Ok(cfg)
    }

    /// Loads and validates a TOML file; the error names the file.
    pub fn from_toml_file(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
        Self::from_toml_str(&text).map_err(|e| format!("{}: {e}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_match_the_research_note() {
        let c = SimConfig::default();
        c.validate().unwrap();
        // l_build − T0/k: 0.6326 m node to node, 11.9 mm less between the 8-mm end-cap anchors.
        assert!((c.robot.nominal_rest_length_m() - (0.6326 - 0.0119 - 17.5 / 515.0)).abs() < 1e-3);
        assert_eq!(c.sim.substeps(), 100);
        let j = SimConfig {
            robot: RobotParams::jianlan(),
            ..Default::default()
        };
        j.validate().unwrap();
        assert!((j.robot.nominal_rest_length_m() - (0.6369 - 0.0119 - 10.0 / 258.25)).abs() < 1e-3);
    }

    #[test]
    fn the_hardware_profile_holds_the_nominal_rest_length_inside_its_window() {
        let h = RobotParams::preset("tt4-hardware").unwrap();
        assert_eq!((h.rest_length_min_m, h.rest_length_max_m), (0.50, 0.66));
        assert_eq!(h.motor_speed_m_per_s, 0.15);
        let l0 = h.nominal_rest_length_m();
        assert!((0.55..0.62).contains(&l0), "{l0}");
        // Only the actuation differs from the nominal robot.
        let n = RobotParams::tt4_nominal();
        assert_eq!(
            (h.rod_length_m, h.rod_mass_kg),
            (n.rod_length_m, n.rod_mass_kg)
        );
        assert_eq!(l0, n.nominal_rest_length_m());
        SimConfig {
            robot: h,
            ..Default::default()
        }
        .validate()
        .unwrap();
    }

    #[test]
    fn impossible_values_are_rejected_by_name() {
        let e = SimConfig::from_toml_str("[robot]\ncable_stiffness_n_per_m = -5.0\n").unwrap_err();
        assert!(
            e.contains("robot.cable_stiffness_n_per_m") && e.contains("-5"),
            "{e}"
        );
        let e =
            SimConfig::from_toml_str("[robot]\nrest_length_min_m = 0.7\nrest_length_max_m = 0.5\n")
                .unwrap_err();
        assert!(
            e.contains("rest_length_min_m") && e.contains("inverted"),
            "{e}"
        );
        let e = SimConfig::from_toml_str("[sim]\ndt_s = 0.0\n").unwrap_err();
        assert!(e.contains("sim.dt_s"), "{e}");
        let e = SimConfig::from_toml_str("[sim]\ndt_s = -0.001\n").unwrap_err();
        assert!(e.contains("sim.dt_s"), "{e}");
        let e = SimConfig::from_toml_str("[robot]\nstiffness = 3.0\n").unwrap_err();
        assert!(e.contains("stiffness"), "{e}");
        let e = SimConfig::from_toml_str("[sim.terrain]\nkind = \"lava\"\n").unwrap_err();
        assert!(e.contains("lava"), "{e}");
        assert!(
            "lava"
                .parse::<TerrainKind>()
                .unwrap_err()
                .to_string()
                .contains("lava")
        );
        assert!(
            RobotParams::preset("tt5")
                .unwrap_err()
                .to_string()
                .contains("tt5")
        );
    }

    #[test]
    fn toml_overrides_single_fields() {
        let c = SimConfig::from_toml_str(
            "[robot]\nrod_mass_kg = 0.5\n[sim.terrain]\nkind = \"rough\"\n",
        )
        .unwrap();
        assert_eq!(c.robot.rod_mass_kg, 0.5);
        assert_eq!(c.robot.cable_stiffness_n_per_m, 515.0);
        assert_eq!(c.sim.terrain.kind, TerrainKind::Rough);
    }
}
