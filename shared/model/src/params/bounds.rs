//! The range of every scalar robot and simulator parameter ([`super::RobotParams`],
//! [`super::SimParams`]): its lower rule and its upper bound, one row per field, checked by
//! [`super::SimConfig::validate`] before anything is built. A value past its upper bound is a typo
//! or a unit slip, not a robot: left through it trains to a meaningless cost (1e308 kg rods never
//! move) or overflows far from the cause. Each bound is generous against the TT-4
//! (docs/model.md): the nominal value is shown beside it. docs/algorithm.md, "Bounds", lists them
//! with the training configuration's.

use super::{ParamError, SimConfig, non_negative, positive};
use std::cmp::Ordering;
use std::fmt::Debug;

/// `robot.rod_length_m` (m; TT-4 1.033 m). It also bounds the rod radius (below a quarter of
/// it) and the anchor radius (at most the rod radius).
pub const MAX_ROD_LENGTH_M: f64 = 10.0;
/// `robot.rod_mass_kg` (kg; TT-4 0.45 kg).
pub const MAX_ROD_MASS_KG: f64 = 100.0;
/// `robot.cable_stiffness_n_per_m` (N/m; TT-4 515 N/m, so about 200 times the TT-4's).
pub const MAX_CABLE_STIFFNESS_N_PER_M: f64 = 1e5;
/// `robot.cable_damping_ns_per_m` (N s/m; TT-4 20 N s/m).
pub const MAX_CABLE_DAMPING_NS_PER_M: f64 = 1e4;
/// `robot.pretension_n` and `robot.max_tension_n` (N; TT-4 17.5 N and 1000 N).
pub const MAX_CABLE_TENSION_N: f64 = 1e5;
/// `robot.motor_speed_m_per_s` (m/s; TT-4 0.15 m/s). At 10 m/s a motor crosses the whole
/// rest-length window within one 0.1 s control step.
pub const MAX_MOTOR_SPEED_M_PER_S: f64 = 10.0;
/// `robot.rest_length_max_m` (m; TT-4 0.70 m), and so `rest_length_min_m` below it.
pub const MAX_REST_LENGTH_M: f64 = 10.0;
/// `sim.control_period_s` (s; 0.1 s).
pub const MAX_CONTROL_PERIOD_S: f64 = 1.0;
/// Physics steps per control step, `sim.control_period_s / sim.dt_s` (100 by default): this
/// bounds `sim.dt_s` from below, the cost of a control step from above.
pub const MAX_SUBSTEPS: usize = 10_000;
/// `sim.gravity_m_per_s2` (m/s²; 9.81 m/s²).
pub const MAX_GRAVITY_M_PER_S2: f64 = 100.0;
/// `sim.friction` (coefficient; 1.0).
pub const MAX_FRICTION: f64 = 10.0;
/// `sim.solver_iterations` (rapier substeps; 1).
pub const MAX_SOLVER_ITERATIONS: usize = 16;
/// `sim.settle_s` (s; 2 s).
pub const MAX_SETTLE_S: f64 = 60.0;
/// `sim.max_node_speed_m_per_s`, the blow-up threshold (m/s; 50 m/s).
pub const MAX_NODE_SPEED_M_PER_S: f64 = 1000.0;
/// `sim.max_cable_strain`, the blow-up threshold (dimensionless; 0.5).
pub const MAX_CABLE_STRAIN: f64 = 10.0;

/// `v` ≤ `max`, else an error naming `field`, the bound and its unit. NaN passes: the lower-bound
/// checks, which every bounded field also has, reject it as "not a finite number".
pub fn at_most<T: PartialOrd + Debug>(
    field: &str,
    v: T,
    max: T,
    unit: &str,
) -> Result<(), ParamError> {
    if v.partial_cmp(&max) != Some(Ordering::Greater) {
        Ok(())
    } else {
        // Debug: shortest round-trip form, 1e308 rather than 309 digits.
        let why = format!("must be at most {max:?} {unit}");
        Err(ParamError::new(field, format!("{v:?}"), why.trim_end()))
    }
}

/// [`at_most`] on each `(field, value, max, unit)` in turn.
pub fn at_most_each<T: PartialOrd + Debug + Copy>(
    bounds: &[(impl AsRef<str>, T, T, &str)],
) -> Result<(), ParamError> {
    bounds
        .iter()
        .try_for_each(|(field, v, max, unit)| at_most(field.as_ref(), *v, *max, unit))
}

/// A lower-bound rule of a range: [`positive`] or [`non_negative`].
type Lower = fn(&str, f64) -> Result<(), ParamError>;

/// The upper bound of a field that has none of its own: a check of [`SimConfig::validate`]
/// against another field bounds it (the rod radius by the rod length, …).
const UNBOUNDED: f64 = f64::INFINITY;

impl SimConfig {
    /// The ranges of the scalar parameters, checked before the derived checks of
    /// [`SimConfig::validate`] (the nominal rest length inside its window, …), which would blame
    /// another field for a value far out of range. The upper bound of a row is checked before its
    /// lower rule, so that +∞ is reported as past the bound and NaN as not a finite number.
    pub(super) fn validate_ranges(&self) -> Result<(), ParamError> {
        let (r, s) = (&self.robot, &self.sim);
        #[rustfmt::skip]
        let ranges: [(&str, f64, Lower, f64, &str); 18] = [
            ("robot.rod_length_m",            r.rod_length_m,            positive,     MAX_ROD_LENGTH_M,            "m"),
            ("robot.rod_radius_m",            r.rod_radius_m,            positive,     UNBOUNDED,                   "m"),
            ("robot.cable_anchor_radius_m",   r.cable_anchor_radius_m,   non_negative, UNBOUNDED,                   "m"),
            ("robot.rod_mass_kg",             r.rod_mass_kg,             positive,     MAX_ROD_MASS_KG,             "kg"),
            ("robot.cable_stiffness_n_per_m", r.cable_stiffness_n_per_m, positive,     MAX_CABLE_STIFFNESS_N_PER_M, "N/m"),
            ("robot.cable_damping_ns_per_m",  r.cable_damping_ns_per_m,  non_negative, MAX_CABLE_DAMPING_NS_PER_M,  "N s/m"),
            ("robot.pretension_n",            r.pretension_n,            non_negative, MAX_CABLE_TENSION_N,         "N"),
            ("robot.max_tension_n",           r.max_tension_n,           positive,     MAX_CABLE_TENSION_N,         "N"),
            ("robot.motor_speed_m_per_s",     r.motor_speed_m_per_s,     positive,     MAX_MOTOR_SPEED_M_PER_S,     "m/s"),
            ("robot.rest_length_min_m",       r.rest_length_min_m,       positive,     UNBOUNDED,                   "m"),
            ("robot.rest_length_max_m",       r.rest_length_max_m,       positive,     MAX_REST_LENGTH_M,           "m"),
            ("sim.dt_s",                      s.dt_s,                    positive,     UNBOUNDED,                   "s"),
            ("sim.control_period_s",          s.control_period_s,        positive,     MAX_CONTROL_PERIOD_S,        "s"),
            ("sim.gravity_m_per_s2",          s.gravity_m_per_s2,        non_negative, MAX_GRAVITY_M_PER_S2,        "m/s²"),
            ("sim.friction",                  s.friction,                non_negative, MAX_FRICTION,                ""),
            ("sim.settle_s",                  s.settle_s,                non_negative, MAX_SETTLE_S,                "s"),
            ("sim.max_node_speed_m_per_s",    s.max_node_speed_m_per_s,  positive,     MAX_NODE_SPEED_M_PER_S,      "m/s"),
            ("sim.max_cable_strain",          s.max_cable_strain,        positive,     MAX_CABLE_STRAIN,            ""),
        ];
        for (field, v, lower, max, unit) in ranges {
            at_most(field, v, max, unit)?;
            lower(field, v)?;
        }
        let n = s.solver_iterations;
        if n == 0 {
            return Err(ParamError::new("sim.solver_iterations", 0, "must be ≥ 1"));
        }
        at_most(
            "sim.solver_iterations",
            n,
            MAX_SOLVER_ITERATIONS,
            "substeps",
        )?;
        // After the bound on the control period, so that this blames `dt_s` only for a step
        // that is really too short.
        if s.substeps() > MAX_SUBSTEPS {
            let why = format!(
                "gives {} physics steps per control step, at most {MAX_SUBSTEPS}",
                s.substeps()
            );
            return Err(ParamError::new("sim.dt_s", s.dt_s, &why));
        }
        Ok(())
    }
}
