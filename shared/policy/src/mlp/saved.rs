//! Loading a saved TT-4 policy without knowing its architecture in advance: the file's metadata
//! names its observation space; the action dimension must be the TT-4's 24 motors. The one
//! loader behind `eval --policy`, the gateway's `--policy` and the studies.

use super::MlpPolicy;
use super::checkpoint::{CheckpointError, CheckpointExpectation};
use super::profile::{Integrity, Undigested};
use crate::obs_space::ObservationSpace;
use crate::state::ACTION_DIM;
use std::path::Path;

impl MlpPolicy {
    /// Loads any saved policy of the TT-4 (24 actions); its metadata says which observation
    /// space it reads, and its digest is verified (a file without one is refused). Every error
    /// names the file.
    pub fn load_saved(path: impl AsRef<Path>) -> Result<Self, CheckpointError> {
        Self::load_saved_with(path, Undigested::Refuse).map(|(p, _)| p)
    }

    /// [`MlpPolicy::load_saved`], saying what to do with a file that has no digest and whether
    /// it had one.
    pub fn load_saved_with(
        path: impl AsRef<Path>,
        undigested: Undigested,
    ) -> Result<(Self, Integrity), CheckpointError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|source| {
            CheckpointError::Format {
                path: path.to_path_buf(),
                source,
            }
        })?;
        let obs_space = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get("obs_space").cloned())
            .ok_or_else(|| CheckpointError::Missing {
                path: path.to_path_buf(),
                field: "obs_space".into(),
            })?;
        // The edge: the file's name of its observation space becomes the typed space here.
        let obs_space =
            ObservationSpace::parse(&obs_space).map_err(|e| CheckpointError::Invalid {
                path: path.to_path_buf(),
                field: "obs_space".into(),
                reason: e.to_string(),
            })?;
        let expected = CheckpointExpectation {
            obs_space,
            action_dim: ACTION_DIM,
        };
        Self::from_bytes_with(&bytes, path, &expected, undigested)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_saved_policy_loads_without_its_architecture_and_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.safetensors");
        let policy = MlpPolicy::new(ObservationSpace::acc6(), &[8, 8], ACTION_DIM, 3);
        policy.save(&path).unwrap();
        let back = MlpPolicy::load_saved(&path).unwrap();
        assert_eq!(back.flat_params(), policy.flat_params());
        assert_eq!(back.obs_space(), &ObservationSpace::acc6());
        std::fs::write(&path, b"not a policy").unwrap();
        let e = MlpPolicy::load_saved(&path).unwrap_err().to_string();
        assert!(e.contains("p.safetensors"), "{e}");
        let missing = dir.path().join("missing.safetensors");
        let e = MlpPolicy::load_saved(&missing).unwrap_err().to_string();
        assert!(e.contains("missing.safetensors"), "{e}");
    }
}
