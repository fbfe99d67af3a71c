//! The learner's whole training state on disk, written so that a learner killed at any instant
//! (even with SIGKILL) resumes exactly where the last completed iteration left it.
//!
//! A checkpoint directory holds:
//! - `checkpoint.json`, the manifest ([`manifest`]): format, version, iteration, the
//!   configuration (TOML) and the names and SHA-256 digests of the two data files below; it is
//!   replaced last, so it always names complete files;
//! - `policy-{iteration}.safetensors`: the global policy ([`MlpPolicy::save`]);
//! - `state-{iteration}.safetensors` (all little-endian f64): per condition `local.{m}.{gain,
//!   bias, cov, chol_cov, inv_cov}` (`[T, dU, dX]`, `[T, dU]`, `[T, dU, dU]` row-major — the factors
//!   are stored, not recomputed, so that resumed sampling and S-step targets are bit-identical),
//!   `window.{m}.{j}.{x,u}` (the dynamics-prior window, `[T, dX]`, `[T, dU]`), `eta`, `step_mult`
//!   (`[M]`) and `memory` (`[3]`: prev_laplace, prev_predicted, prev_mc; absent before iteration 1).
//!
//! Every file goes to a temporary name, is synced, and is renamed into place; files of older
//! iterations are removed only after the new manifest is in place. Loading refuses, naming the
//! file and the tensor, a data file whose digest differs from the manifest's, any non-finite
//! value, and a manifest that disagrees with the run (an iteration beyond its configuration,
//! another iteration's files, a policy saved at another iteration). The GMM priors and every
//! random stream are functions of these files and the run seed (see [`crate::mdgps`]), and Adam's
//! moments live within one S-step, so nothing else needs saving.

mod manifest;

use crate::dynamics::SampleWindow;
use crate::mdgps::{Mdgps, StepMemory, TrainingCost};
use anyhow::{Context, Result, bail, ensure};
use faer::{Col, Mat};
use manifest::{FORMAT, MANIFEST, Manifest, VERSION, read_verified, sha256_hex, sync_dir};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::path::Path;
use tt4_shared::config::TrainConfig;
use tt4_shared::linear_gaussian::LinearGaussian;
use tt4_shared::mlp::{CheckpointExpectation, MlpPolicy};
use tt4_shared::state::{ACTION_DIM as DU, STATE_DIM as DX};

/// Named f64 tensors, collected then serialised in one go.
#[derive(Default)]
struct Tensors(Vec<(String, Vec<usize>, Vec<u8>)>);

impl Tensors {
    fn push(&mut self, name: String, shape: Vec<usize>, values: impl Iterator<Item = f64>) {
        self.0
            .push((name, shape, values.flat_map(f64::to_le_bytes).collect()));
    }
    fn push_mats(&mut self, name: String, mats: &[Mat<f64>]) {
        let (r, c) = mats.first().map_or((0, 0), |m| m.shape());
        let values = mats
            .iter()
            .flat_map(|m| (0..r).flat_map(move |i| (0..c).map(move |j| m[(i, j)])));
        self.push(name, vec![mats.len(), r, c], values);
    }
    fn serialise(&self) -> Result<Vec<u8>> {
        let views = self
            .0
            .iter()
            .map(|(n, s, d)| Ok((n.clone(), TensorView::new(Dtype::F64, s.clone(), d)?)))
            .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()?;
        Ok(safetensors::serialize(views, None)?)
    }
}

/// Reads f64 tensors of an expected shape.
struct Reader<'a> {
    tensors: SafeTensors<'a>,
    path: &'a Path,
}

impl Reader<'_> {
    fn values(&self, name: &str, shape: &[usize]) -> Result<Vec<f64>> {
        let p = self.path.display();
        let view = self
            .tensors
            .tensor(name)
            .with_context(|| format!("{p}: tensor `{name}` is missing"))?;
        ensure!(
            view.dtype() == Dtype::F64 && view.shape() == shape,
            "{p}: tensor `{name}` is {} {:?}, expected F64 {shape:?}",
            view.dtype(),
            view.shape()
        );
        let bytes = view.data().chunks_exact(8);
        let values: Vec<f64> = bytes
            .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
            .collect();
        // Every saved quantity (gains, covariances and their factors, η, costs) is finite in a
        // healthy run; a NaN would poison the first C-step after the resume.
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            bail!(
                "{p}: tensor `{name}` holds non-finite values (the first, at flat index {i}, is {})",
                values[i]
            );
        }
        Ok(values)
    }
    fn mats(&self, name: &str, count: usize, rows: usize, cols: usize) -> Result<Vec<Mat<f64>>> {
        let v = self.values(name, &[count, rows, cols])?;
        let one = rows * cols;
        Ok((0..count)
            .map(|k| Mat::from_fn(rows, cols, |i, j| v[k * one + i * cols + j]))
            .collect())
    }
}

/// The top-level configuration fields in which `a` and `b` differ, ignoring `iterations`
/// (a run may be resumed to train longer).
fn config_differences(a: &TrainConfig, b: &TrainConfig) -> Vec<String> {
    let (mut a, mut b) = (
        serde_json::to_value(a).unwrap_or_default(),
        serde_json::to_value(b).unwrap_or_default(),
    );
    for v in [&mut a, &mut b] {
        if let Some(o) = v.as_object_mut() {
            o.remove("iterations");
        }
    }
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
        return vec!["<not a table>".into()];
    };
    a.keys()
        .filter(|k| a.get(*k) != b.get(*k))
        .cloned()
        .collect()
}

impl Mdgps {
    /// Whether `dir` holds a committed checkpoint. The manifest, renamed into place last, is the
    /// commit: a directory without one (a learner killed during its first save) holds none.
    pub fn has_checkpoint(dir: &Path) -> bool {
        dir.join(MANIFEST).exists()
    }

    /// Writes the whole training state into directory `dir` (created if needed), atomically.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let k = self.iteration;
        let (policy_file, state_file) = manifest::file_names(k);
        let policy_path = dir.join(&policy_file);
        self.policy.save(&policy_path)?;
        // The digest of the bytes on disk, not of those meant to be written.
        let policy_sha256 = sha256_hex(
            &std::fs::read(&policy_path)
                .with_context(|| format!("{}: cannot read back", policy_path.display()))?,
        );
        let mut t = Tensors::default();
        for (m, lg) in self.local.iter().enumerate() {
            t.push_mats(format!("local.{m}.gain"), &lg.gain);
            let bias = lg.bias.iter().flat_map(|b| b.iter().copied());
            t.push(format!("local.{m}.bias"), vec![lg.horizon, lg.dim_u], bias);
            t.push_mats(format!("local.{m}.cov"), lg.cov());
            t.push_mats(format!("local.{m}.chol_cov"), lg.chol_cov());
            t.push_mats(format!("local.{m}.inv_cov"), lg.inv_cov());
        }
        for m in 0..self.window.conditions() {
            for (j, (x, u)) in self.window.trajectories(m).enumerate() {
                t.push_mats(format!("window.{m}.{j}.x"), std::slice::from_ref(x));
                t.push_mats(format!("window.{m}.{j}.u"), std::slice::from_ref(u));
            }
        }
        t.push("eta".into(), vec![self.eta.len()], self.eta.iter().copied());
        t.push(
            "step_mult".into(),
            vec![self.step_mult.len()],
            self.step_mult.iter().copied(),
        );
        if let Some(mem) = self.memory {
            let v = [mem.prev_laplace, mem.prev_predicted, mem.prev_mc];
            t.push("memory".into(), vec![3], v.into_iter());
        }
        let state = t.serialise()?;
        manifest::write_atomic(&dir.join(&state_file), &state)?;
        let manifest = Manifest {
            format: FORMAT.into(),
            version: VERSION,
            iteration: k,
            policy_file: policy_file.clone(),
            policy_sha256,
            state_file: state_file.clone(),
            state_sha256: sha256_hex(&state),
            config_toml: self.config.to_toml(),
        };
        manifest::write_atomic(
            &dir.join(MANIFEST),
            serde_json::to_string_pretty(&manifest)?.as_bytes(),
        )?;
        sync_dir(dir)?;
        for entry in std::fs::read_dir(dir)?.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let ours = name.starts_with("policy-") || name.starts_with("state-");
            if ours && name.ends_with(".safetensors") && name != policy_file && name != state_file {
                let _ = std::fs::remove_file(entry.path());
            }
        }
        Ok(())
    }

    /// Restores the state saved in `dir`. `config` must equal the saved one except for
    /// `iterations`, which must not be below the saved iteration; it becomes the learner's
    /// configuration.
    pub fn load(dir: &Path, config: &TrainConfig) -> Result<Self> {
        let mpath = dir.join(MANIFEST);
        let manifest = Manifest::read(dir, config)?;
        let saved = TrainConfig::from_toml_str(&manifest.config_toml, &mpath)?;
        let diff = config_differences(&saved, config);
        if !diff.is_empty() {
            bail!(
                "{}: the configuration differs from the checkpoint's in: {}",
                mpath.display(),
                diff.join(", ")
            );
        }
        config.validate()?;
        let obs = config.observation_space();
        let expect = CheckpointExpectation {
            obs_space: obs.clone(),
            action_dim: DU,
        };
        let ppath = dir.join(&manifest.policy_file);
        let bytes = read_verified(&ppath, &manifest.policy_sha256)?;
        let policy = MlpPolicy::from_bytes(&bytes, &ppath, &expect)?;
        ensure!(
            policy.hidden() == config.hidden.as_slice(),
            "{}: hidden layers {:?}, configuration {:?}",
            ppath.display(),
            policy.hidden(),
            config.hidden
        );
        ensure!(
            policy.iteration == manifest.iteration as u64,
            "{}: the policy was saved at iteration {}, the manifest {} says {}",
            ppath.display(),
            policy.iteration,
            mpath.display(),
            manifest.iteration
        );
        let spath = dir.join(&manifest.state_file);
        let bytes = read_verified(&spath, &manifest.state_sha256)?;
        let tensors = SafeTensors::deserialize(&bytes)
            .with_context(|| format!("{}: not a safetensors file", spath.display()))?;
        let r = Reader {
            tensors,
            path: &spath,
        };
        let (m_, t_) = (config.conditions.len(), config.horizon);
        // The planning state (`dynamics.previous_command`): the window's and, once a C-step has
        // run, the local controllers' (the initial ones read the state alone).
        let dp = config.dynamics.plan_dim();
        let local_dx = if manifest.iteration > 0 { dp } else { DX };
        let mut local = Vec::with_capacity(m_);
        for m in 0..m_ {
            let bias = r.values(&format!("local.{m}.bias"), &[t_, DU])?;
            // The factors as the C-step computed them, verified against Σ: recomputing them
            // would move their last bits and a resumed run would not repeat an uninterrupted one.
            let lg = LinearGaussian::from_factors(
                r.mats(&format!("local.{m}.gain"), t_, DU, local_dx)?,
                (0..t_)
                    .map(|t| Col::from_fn(DU, |i| bias[t * DU + i]))
                    .collect(),
                r.mats(&format!("local.{m}.cov"), t_, DU, DU)?,
                r.mats(&format!("local.{m}.chol_cov"), t_, DU, DU)?,
                r.mats(&format!("local.{m}.inv_cov"), t_, DU, DU)?,
            )
            .with_context(|| format!("{}: local controller {m}", spath.display()))?;
            if (lg.horizon, lg.dim_x, lg.dim_u) != (t_, local_dx, DU) {
                bail!("{}: local controller {m}: wrong shape", spath.display());
            }
            local.push(lg);
        }
        let mut window = SampleWindow::new(m_, config.dynamics.prior.max_samples);
        for m in 0..m_ {
            let mut j = 0;
            while r.tensors.tensor(&format!("window.{m}.{j}.x")).is_ok() {
                let x = r.mats(&format!("window.{m}.{j}.x"), 1, t_, dp)?.remove(0);
                let u = r.mats(&format!("window.{m}.{j}.u"), 1, t_, DU)?.remove(0);
                window.push(m, x, u);
                j += 1;
            }
        }
        let memory = match r.tensors.tensor("memory") {
            Ok(_) => {
                let v = r.values("memory", &[3])?;
                Some(StepMemory {
                    prev_laplace: v[0],
                    prev_predicted: v[1],
                    prev_mc: v[2],
                })
            }
            Err(_) => None,
        };
        Ok(Self {
            config: config.clone(),
            cost: TrainingCost::new(config),
            iteration: manifest.iteration,
            policy,
            local,
            eta: r.values("eta", &[m_])?,
            step_mult: r.values("step_mult", &[m_])?,
            memory,
            window,
        })
    }
}

#[cfg(test)]
mod tests;
