//! What a saved policy carries beside its weights: the robot profile it was trained for, and the
//! digest that proves its tensors and metadata are the ones written.
//!
//! - **Robot profile** (`profile`, JSON): the robot (`tt4`), the named parameter set its training
//!   robot matches, and the whole training [`SimConfig`]: rest-length window, control period,
//!   motor speed, terrain — and the [`DeploymentConfig`] it was certified under (the limits the
//!   gateway puts on its commands). A policy commands rest lengths inside its window at its control period;
//!   run in another window (the nominal 0.01–0.70 m instead of the hardware's 0.50–0.66 m) it
//!   rolls half as far. The commands that run a policy start from its profile
//!   ([`RobotProfile::contradictions`] names what an explicit configuration may not change).
//! - **Digest** (`digest`, `sha256:` + 64 hex digits): SHA-256 over every metadata entry but the
//!   digest itself, in key order, then every tensor in name order (name, dtype, shape, bytes).
//!   safetensors only checks that the header parses: a flipped byte in a weight or in the
//!   normalisation would otherwise load as a different policy. Loading verifies it; a file
//!   without one (written before the digest existed) is refused unless the caller accepts it
//!   ([`Undigested::Accept`]).

use super::deployment::DeploymentConfig;
use crate::params::{RobotParams, SimConfig};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::HashMap;

/// The robot every policy of this crate commands.
pub const ROBOT_TT4: &str = "tt4";
/// Name of the metadata entry holding the digest.
pub(crate) const DIGEST_KEY: &str = "digest";
/// Name of the metadata entry holding the robot profile.
pub(crate) const PROFILE_KEY: &str = "profile";
/// Name of the metadata entry holding the certificate ([`crate::verdict`]).
pub(crate) const CERTIFICATE_KEY: &str = "certificate";
const DIGEST_PREFIX: &str = "sha256:";

/// What a policy was trained for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotProfile {
    /// The robot (`tt4`).
    pub robot: String,
    /// The named parameter set ([`RobotParams::preset`]) the training robot's parameters equal,
    /// or `custom`.
    pub preset: String,
    /// The training robot and simulator.
    pub sim: SimConfig,
    /// How the policy runs on the robot; a file written before it existed ran without limits.
    #[serde(default = "DeploymentConfig::none")]
    pub deployment: DeploymentConfig,
}

impl RobotProfile {
    /// The profile of a policy trained on `sim`, to run as `deployment` says.
    pub fn of(sim: &SimConfig, deployment: &DeploymentConfig) -> Self {
        let preset = ["tt4-hardware", "tt4-nominal", "jianlan"]
            .into_iter()
            .find(|name| RobotParams::preset(name).is_ok_and(|p| p == sim.robot))
            .unwrap_or("custom");
        Self {
            robot: ROBOT_TT4.into(),
            preset: preset.into(),
            sim: sim.clone(),
            deployment: *deployment,
        }
    }

    /// The fields where `sim` differs from the profile and a policy cannot follow: the
    /// rest-length window it commands in and the control period it runs at. Each entry reads
    /// `field = value (the profile: value)`. Other parameters (masses, terrain, friction) may
    /// differ: that is running the policy on another robot, which the studies do on purpose.
    pub fn contradictions(&self, sim: &SimConfig) -> Vec<String> {
        let ours = &self.sim;
        [
            (
                "sim.robot.rest_length_min_m",
                sim.robot.rest_length_min_m,
                ours.robot.rest_length_min_m,
            ),
            (
                "sim.robot.rest_length_max_m",
                sim.robot.rest_length_max_m,
                ours.robot.rest_length_max_m,
            ),
            (
                "sim.sim.control_period_s",
                sim.sim.control_period_s,
                ours.sim.control_period_s,
            ),
        ]
        .into_iter()
        .filter(|(_, given, trained)| given != trained)
        .map(|(field, given, trained)| format!("{field} = {given} (the profile: {trained})"))
        .collect()
    }

    /// One line for a person: robot, preset, window, control rate and the command limits.
    pub fn describe(&self) -> String {
        format!(
            "{} ({}): rest lengths {}–{} m at {} Hz, {}",
            self.robot,
            self.preset,
            self.sim.robot.rest_length_min_m,
            self.sim.robot.rest_length_max_m,
            1.0 / self.sim.sim.control_period_s,
            self.deployment.describe()
        )
    }
}

/// What to do with a policy file that has no digest.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Undigested {
    /// Refuse it (the default everywhere).
    Refuse,
    /// Load it unverified (an explicit flag of the command; the command warns).
    Accept,
}

/// Whether a loaded file's digest was checked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Integrity {
    Verified,
    /// The file had no digest and [`Undigested::Accept`] let it in.
    Undigested,
}

/// The digest of a policy file's content (see the module doc): `meta` without its digest entry,
/// `tensors` as (name, dtype, shape, little-endian bytes) in any order.
pub(crate) fn digest<'a>(
    meta: &HashMap<String, String>,
    tensors: impl IntoIterator<Item = (&'a str, String, &'a [usize], &'a [u8])>,
) -> String {
    let mut h = Sha256::new();
    let mut keys: Vec<&String> = meta.keys().filter(|k| *k != DIGEST_KEY).collect();
    keys.sort();
    for k in keys {
        field(&mut h, k.as_bytes());
        field(&mut h, meta[k].as_bytes());
    }
    let mut tensors: Vec<_> = tensors.into_iter().collect();
    tensors.sort_by(|a, b| a.0.cmp(b.0));
    for (name, dtype, shape, bytes) in tensors {
        field(&mut h, name.as_bytes());
        field(&mut h, dtype.as_bytes());
        for &d in shape {
            h.update((d as u64).to_le_bytes());
        }
        field(&mut h, bytes);
    }
    let hex: String = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
    format!("{DIGEST_PREFIX}{hex}")
}

/// Length-prefixed, so that no two different inputs hash the same stream.
fn field(h: &mut Sha256, bytes: &[u8]) {
    h.update((bytes.len() as u64).to_le_bytes());
    h.update(bytes);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_profile_names_its_preset_and_what_contradicts_it() {
        let hardware = SimConfig {
            robot: RobotParams::tt4_hardware(),
            ..SimConfig::default()
        };
        let p = RobotProfile::of(&hardware, &DeploymentConfig::default());
        assert_eq!(
            (p.robot.as_str(), p.preset.as_str()),
            ("tt4", "tt4-hardware")
        );
        assert_eq!(
            RobotProfile::of(&SimConfig::default(), &DeploymentConfig::none()).preset,
            "tt4-nominal"
        );
        let mut heavy = hardware.clone();
        heavy.robot.rod_mass_kg = 0.6;
        assert_eq!(
            RobotProfile::of(&heavy, &DeploymentConfig::none()).preset,
            "custom"
        );
        assert!(
            p.contradictions(&heavy).is_empty(),
            "mass is another robot, not a contradiction"
        );
        let found = p.contradictions(&SimConfig::default());
        assert_eq!(
            found,
            [
                "sim.robot.rest_length_min_m = 0.01 (the profile: 0.5)",
                "sim.robot.rest_length_max_m = 0.7 (the profile: 0.66)"
            ]
        );
        let mut slow = hardware.clone();
        slow.sim.control_period_s = 0.2;
        assert_eq!(p.contradictions(&slow).len(), 1);
        assert!(
            p.describe()
                .contains("0.5–0.66 m at 10 Hz, targets at most 0.8 × the motor speed"),
            "{}",
            p.describe()
        );
    }

    #[test]
    fn the_digest_covers_every_entry_and_every_byte_but_itself() {
        let meta: HashMap<String, String> = [
            ("a".to_string(), "1".to_string()),
            (DIGEST_KEY.into(), "x".into()),
        ]
        .into();
        let t = |b: &'static [u8]| [("w", "F32".to_string(), &[1usize][..], b)];
        let base = digest(&meta, t(&[0, 0, 0, 0]));
        assert!(
            base.starts_with("sha256:") && base.len() == 7 + 64,
            "{base}"
        );
        let mut other = meta.clone();
        other.insert(DIGEST_KEY.into(), "y".into());
        assert_eq!(
            digest(&other, t(&[0, 0, 0, 0])),
            base,
            "the digest entry is not hashed"
        );
        assert_ne!(digest(&meta, t(&[0, 0, 0, 1])), base, "a flipped byte");
        other.insert("a".into(), "2".into());
        assert_ne!(digest(&other, t(&[0, 0, 0, 0])), base, "a changed entry");
        let empty = HashMap::new();
        assert_ne!(digest(&empty, t(&[0, 0, 0, 0])), base, "a dropped entry");
    }
}

#[cfg(test)]
mod file_tests {
    use crate::mlp::{CheckpointError, Integrity, MlpPolicy, RobotProfile, Undigested};
    use crate::params::{RobotParams, SimConfig};
    use crate::state::ACTION_DIM;

    fn policy() -> MlpPolicy {
        let mut p = MlpPolicy::new(
            crate::obs_space::ObservationSpace::acc6(),
            &[8, 8],
            ACTION_DIM,
            3,
        );
        p.profile = Some(RobotProfile::of(
            &SimConfig {
                robot: RobotParams::tt4_hardware(),
                ..SimConfig::default()
            },
            &crate::mlp::DeploymentConfig::default(),
        ));
        p
    }

    /// The file with its `digest` entry removed: what a file written before digests looks like.
    fn without_digest(bytes: &[u8]) -> Vec<u8> {
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
        header["__metadata__"]
            .as_object_mut()
            .unwrap()
            .remove(super::DIGEST_KEY)
            .expect("saved files carry a digest");
        let mut h = serde_json::to_vec(&header).unwrap();
        h.resize(h.len().next_multiple_of(8), b' ');
        let mut out = (h.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&h);
        out.extend_from_slice(&bytes[8 + n..]);
        out
    }

    #[test]
    fn a_saved_policy_carries_its_profile_and_a_digest_that_every_load_verifies() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.safetensors");
        let p = policy();
        p.save(&path).unwrap();
        let (back, integrity) = MlpPolicy::load_saved_with(&path, Undigested::Refuse).unwrap();
        assert_eq!((&back, integrity), (&p, Integrity::Verified));
        assert_eq!(back.profile.as_ref().unwrap().preset, "tt4-hardware");

        // One flipped bit in the last weight byte, and one in a normalisation digit.
        let good = std::fs::read(&path).unwrap();
        let mut bad = good.clone();
        *bad.last_mut().unwrap() ^= 0x40;
        std::fs::write(&path, &bad).unwrap();
        let e = MlpPolicy::load_saved(&path).unwrap_err();
        assert!(matches!(e, CheckpointError::Digest { .. }), "{e}");
        let text = e.to_string();
        assert!(
            text.contains("p.safetensors") && text.contains("digest"),
            "{text}"
        );
        let at = String::from_utf8_lossy(&good)
            .find("\"obs_std\":\"[1.0")
            .unwrap()
            + 12;
        let mut bad = good.clone();
        bad[at] = b'7';
        std::fs::write(&path, &bad).unwrap();
        let e = MlpPolicy::load_saved(&path).unwrap_err();
        assert!(matches!(e, CheckpointError::Digest { .. }), "{e}");

        // A file without a digest: refused, unless accepted, then loaded as unverified.
        std::fs::write(&path, without_digest(&good)).unwrap();
        let e = MlpPolicy::load_saved(&path).unwrap_err();
        assert!(matches!(e, CheckpointError::Undigested { .. }), "{e}");
        assert!(e.to_string().contains("--accept-undigested-policy"), "{e}");
        let (old, integrity) = MlpPolicy::load_saved_with(&path, Undigested::Accept).unwrap();
        assert_eq!((&old, integrity), (&p, Integrity::Undigested));
    }
}
