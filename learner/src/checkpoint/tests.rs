//! Checkpoint round trips, and the refusal of damaged, non-finite and inconsistent checkpoints.

use super::*;
use crate::inprocess::tests::{small_config, tiny_config};
use crate::inprocess::{continue_in_process, train_in_process};

fn reports(r: &crate::inprocess::TrainResult) -> Vec<String> {
    r.iterations
        .iter()
        .map(|s| {
            let mut rep = s.report.clone();
            rep.seconds = Default::default();
            serde_json::to_string(&rep).unwrap()
        })
        .collect()
}

#[test]
fn a_resumed_run_repeats_an_uninterrupted_one_exactly() {
    resume_repeats(small_config());
}

#[test]
fn a_resumed_run_with_the_previous_command_in_the_state_repeats_too() {
    let mut config = small_config();
    config.dynamics.previous_command = true;
    resume_repeats(config);
}

fn resume_repeats(mut config: TrainConfig) {
    config.iterations = 3;
    let straight = train_in_process(&config, |_, _| Ok(())).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut first = config.clone();
    first.iterations = 2;
    train_in_process(&first, |_, learner| learner.save(dir.path())).unwrap();
    // Two iterations saved: only the last iteration's files remain.
    let files = std::fs::read_dir(dir.path()).unwrap().count();
    assert_eq!(files, 3, "manifest, policy and state");
    let resumed = Mdgps::load(dir.path(), &config).unwrap();
    assert_eq!(resumed.iteration(), 2);
    let rest = continue_in_process(resumed, |_, _| Ok(())).unwrap();
    assert_eq!(reports(&rest), reports(&straight)[2..].to_vec());
    assert_eq!(
        rest.learner.policy().flat_params(),
        straight.learner.policy().flat_params()
    );
    let (a, b) = (
        rest.learner.local_controller(1),
        straight.learner.local_controller(1),
    );
    assert_eq!(
        (&a.gain, &a.inv_cov(), &a.chol_cov()),
        (&b.gain, &b.inv_cov(), &b.chol_cov())
    );
}

#[test]
fn load_rejects_a_different_configuration_and_damaged_files() {
    let config = tiny_config();
    let dir = tempfile::tempdir().unwrap();
    Mdgps::new(&config).unwrap().save(dir.path()).unwrap();
    let mut other = config.clone();
    other.c_step.kl_step = 0.3;
    other.iterations = 9;
    let e = Mdgps::load(dir.path(), &other).err().unwrap().to_string();
    assert!(
        e.contains("checkpoint.json") && e.contains("c_step") && !e.contains("iterations"),
        "{e}"
    );
    let state = dir.path().join("state-000000.safetensors");
    std::fs::write(&state, b"garbage").unwrap();
    let e = format!("{:#}", Mdgps::load(dir.path(), &config).err().unwrap());
    assert!(e.contains("state-000000.safetensors"), "{e}");
    std::fs::remove_file(dir.path().join(MANIFEST)).unwrap();
    let e = format!("{:#}", Mdgps::load(dir.path(), &config).err().unwrap());
    assert!(e.contains("checkpoint.json"), "{e}");
}

/// A saved tiny checkpoint after one iteration (so that `memory` and a window exist).
fn saved() -> (TrainConfig, tempfile::TempDir) {
    let mut config = tiny_config();
    config.iterations = 1;
    let dir = tempfile::tempdir().unwrap();
    train_in_process(&config, |_, learner| learner.save(dir.path())).unwrap();
    config.iterations = 3;
    (config, dir)
}

fn load_error(dir: &Path, config: &TrainConfig) -> String {
    format!("{:#}", Mdgps::load(dir, config).err().expect("refused"))
}

/// Rewrites one field of the manifest.
fn edit_manifest(dir: &Path, field: &str, value: serde_json::Value) {
    let path = dir.join(MANIFEST);
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    m[field] = value;
    std::fs::write(&path, serde_json::to_string(&m).unwrap()).unwrap();
}

/// Sets value `index` of f64 tensor `name` in the state file to NaN, and the manifest's
/// digest to the new file's: a checkpoint that is consistent but holds a NaN.
fn poison_state(dir: &Path, name: &str, index: usize) {
    let path = dir.join("state-000001.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors = Tensors::default();
    for (n, view) in st.tensors() {
        let mut values: Vec<f64> = view
            .data()
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
            .collect();
        if n == name {
            values[index] = f64::NAN;
        }
        tensors.push(n, view.shape().to_vec(), values.into_iter());
    }
    let new = tensors.serialise().unwrap();
    std::fs::write(&path, &new).unwrap();
    edit_manifest(dir, "state_sha256", sha256_hex(&new).into());
}

#[test]
fn flipped_bytes_are_refused_naming_the_file() {
    use rand::{Rng, SeedableRng};
    for file in ["state-000001.safetensors", "policy-000001.safetensors"] {
        let (config, dir) = saved();
        Mdgps::load(dir.path(), &config).expect("the intact checkpoint loads");
        let path = dir.path().join(file);
        let mut bytes = std::fs::read(&path).unwrap();
        // 64 random bytes of the tensor data (past the header), each XOR-ed with a non-zero
        // value, as a failing disk or a bad copy would.
        let header = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..64 {
            let i = rng.random_range(header..bytes.len());
            bytes[i] ^= rng.random_range(1..=255u8);
        }
        std::fs::write(&path, &bytes).unwrap();
        let e = load_error(dir.path(), &config);
        assert!(e.contains(file) && e.contains("SHA-256"), "{e}");
    }
}

#[test]
fn non_finite_tensors_are_refused_naming_the_file_and_the_tensor() {
    let (config, dir) = saved();
    poison_state(dir.path(), "local.1.gain", 7);
    let e = load_error(dir.path(), &config);
    assert!(
        e.contains("state-000001.safetensors") && e.contains("`local.1.gain`"),
        "{e}"
    );
    assert!(e.contains("index 7") && e.contains("NaN"), "{e}");
    let (config, dir) = saved();
    poison_state(dir.path(), "memory", 1);
    assert!(load_error(dir.path(), &config).contains("`memory`"));
    // A NaN weight in the policy file, with its digest updated.
    let (config, dir) = saved();
    let path = dir.path().join("policy-000001.safetensors");
    let expect = CheckpointExpectation {
        obs_space: config.obs_space.clone(),
        action_dim: DU,
    };
    let mut policy = MlpPolicy::load(&path, &expect).unwrap();
    policy.network_params_mut()[3] = f32::NAN;
    policy.save(&path).unwrap();
    let digest = sha256_hex(&std::fs::read(&path).unwrap());
    edit_manifest(dir.path(), "policy_sha256", digest.into());
    let e = load_error(dir.path(), &config);
    assert!(
        e.contains("policy-000001.safetensors") && e.contains("`layers.0.weight`"),
        "{e}"
    );
}

#[test]
fn a_manifest_that_disagrees_with_the_run_is_refused() {
    let (config, dir) = saved();
    edit_manifest(dir.path(), "iteration", 99.into());
    let e = load_error(dir.path(), &config);
    assert!(
        e.contains("checkpoint.json") && e.contains("iteration 99") && e.contains("iterations = 3"),
        "{e}"
    );
    // Another iteration's files.
    edit_manifest(dir.path(), "iteration", 2.into());
    let e = load_error(dir.path(), &config);
    assert!(e.contains("policy-000002.safetensors"), "{e}");
    // Files renamed to match a lying iteration: the policy itself says when it was saved.
    for f in ["policy", "state"] {
        let (from, to) = (format!("{f}-000001"), format!("{f}-000002"));
        let d = dir.path();
        std::fs::rename(
            d.join(format!("{from}.safetensors")),
            d.join(format!("{to}.safetensors")),
        )
        .unwrap();
        edit_manifest(d, &format!("{f}_file"), format!("{to}.safetensors").into());
    }
    let e = load_error(dir.path(), &config);
    assert!(
        e.contains("saved at iteration 1") && e.contains("says 2"),
        "{e}"
    );
    // A version-1 manifest (no digests) is not trusted.
    let (config, dir) = saved();
    edit_manifest(dir.path(), "version", 1.into());
    assert!(load_error(dir.path(), &config).contains("version 1"));
}
