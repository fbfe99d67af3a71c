//! How a policy is to be run on the robot beyond its robot profile: the limits the gateway puts on
//! every command it sends. A policy file carries them (`profile.deployment`), the certificate and
//! the validation set run the policy under them, and `gateway --policy` applies them.
//!
//! - **Target speed** (`target_speed_share`): from one control cycle to the next each motor target
//!   moves at most share × `robot.motor_speed_m_per_s` × the control period. No motor then
//!   travels farther in a cycle than that share of the nominal motor's travel, whatever its own
//!   speed: on a robot whose motors spread by ±20 %, every motor faster than 0.8 × nominal
//!   travels as far per cycle as a 0.8 × nominal one. The limit is on the commands alone (blind
//!   to the encoders), so a delayed loop keeps its timing; holding targets near the encoder
//!   positions instead makes a 100-ms loop act on where the motors were, and every run of it
//!   falls below 70 % of the nominal one (docs/results/low-runs.md, "Slower motors").

use crate::params::{ParamError, SimConfig};
use serde::{Deserialize, Serialize};

/// The limits a deployment puts on a policy's commands.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeploymentConfig {
    /// Largest speed of a motor target, as a share of the robot's motor speed
    /// (`sim.robot.motor_speed_m_per_s`); 0: no limit. The embedded default, 0.8, trades 7–15 %
    /// of the nominal distance for the runs that fall short on robots unlike the model
    /// (docs/results/low-runs.md, "Slower motors").
    pub target_speed_share: f64,
}

/// The largest `target_speed_share` accepted, against typos and unit slips: four times the motor
/// speed is far above any motor a drawn robot has.
pub const MAX_TARGET_SPEED_SHARE: f64 = 4.0;

impl Default for DeploymentConfig {
    fn default() -> Self {
        Self {
            target_speed_share: 0.8,
        }
    }
}

impl DeploymentConfig {
    /// No limit: how a policy file without deployment settings (written before they existed)
    /// was certified, and so how it runs.
    pub fn none() -> Self {
        Self {
            target_speed_share: 0.0,
        }
    }

    /// Checks every field; the error names it (`deployment.…`) and its value.
    pub fn validate(&self) -> Result<(), ParamError> {
        let s = self.target_speed_share;
        if s == 0.0 || (s.is_finite() && s > 0.0 && s <= MAX_TARGET_SPEED_SHARE) {
            Ok(())
        } else {
            Err(ParamError::new(
                "deployment.target_speed_share",
                s,
                &format!("must be 0 (no limit) or in (0, {MAX_TARGET_SPEED_SHARE}]"),
            ))
        }
    }

    /// The largest move of a target in one control cycle on `sim` (m), if there is a limit.
    pub fn target_step_m(&self, sim: &SimConfig) -> Option<f64> {
        let step =
            self.target_speed_share * sim.robot.motor_speed_m_per_s * sim.sim.control_period_s;
        (self.target_speed_share > 0.0).then_some(step)
    }

    /// One line for a person.
    pub fn describe(&self) -> String {
        if self.target_speed_share > 0.0 {
            format!(
                "targets at most {} × the motor speed",
                self.target_speed_share
            )
        } else {
            "targets unlimited".into()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_target_step_is_the_share_of_one_cycles_travel_and_bad_shares_are_named() {
        let sim = SimConfig::default();
        let step = DeploymentConfig::default().target_step_m(&sim).unwrap();
        let travel = sim.robot.motor_speed_m_per_s * sim.sim.control_period_s;
        assert!((step - 0.8 * travel).abs() < 1e-15, "{step} vs {travel}");
        assert_eq!(DeploymentConfig::none().target_step_m(&sim), None);
        assert!(DeploymentConfig::none().validate().is_ok());
        for bad in [-0.1, f64::NAN, 4.5] {
            let e = DeploymentConfig {
                target_speed_share: bad,
            }
            .validate()
            .unwrap_err()
            .to_string();
            assert!(e.contains("deployment.target_speed_share"), "{e}");
        }
        let old: DeploymentConfig = serde_json::from_str("{}").unwrap();
        assert_eq!(old, DeploymentConfig::default());
    }
}
