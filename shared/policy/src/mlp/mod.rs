//! The global neural-network policy π_θ(u|o) = N(f_θ(o), diag(var)) of guided policy search:
//! an MLP with frozen observation normalisation, ReLU hidden layers and a linear output, plus a
//! diagonal policy variance. This module holds inference (single and batched, allocation-free), the
//! flat f32 parameter view published over shared memory, (in [`checkpoint`]) safetensors files and
//! (in `saved`) [`MlpPolicy::load_saved`], which loads any TT-4 policy by its own metadata.
//! Training (the S-step) lives in the learner.
//!
//! The network sees `o' = (o − obs_mean) / obs_std` (computed on the first S-step, then frozen);
//! hidden layer `l` computes `h_{l+1} = relu(W_l h_l + b_l)` and the last layer is linear.
//!
//! # Flat f32 layout ([`MlpPolicy::flat_params`])
//! With layer sizes `d_0 = obs_dim, d_1..d_L = hidden, d_{L+1} = action_dim`, in this order:
//! 1. for each layer `l` in `0..=L`: the weight `W_l` (`d_{l+1} × d_l`, row-major, i.e. `[out, in]`
//!    as in `torch.nn.Linear`), then the bias `b_l` (`d_{l+1}`);
//! 2. `obs_mean` (`obs_dim`), then `obs_std` (`obs_dim`);
//! 3. `variance` (`action_dim`), the diagonal of the policy covariance (action units²).
//!
//! The weights and biases (part 1, [`MlpPolicy::network_len`] values) are what the S-step optimises.
//! The iteration counter and the "normalisation fitted" flag are not part of the flat view: they
//! do not affect inference.

pub mod checkpoint;
pub mod deployment;
pub mod profile;
mod saved;

pub use checkpoint::{CheckpointError, CheckpointExpectation};
pub use deployment::DeploymentConfig;
pub use profile::{Integrity, RobotProfile, Undigested};

use crate::obs_space::ObservationSpace;
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Hidden layer sizes used by Luo et al.: three ReLU layers of 128 units.
pub const DEFAULT_HIDDEN: [usize; 3] = [128, 128, 128];
/// Standard deviation of the initial weights, as in cbfinn/gps (biases start at 0).
pub const DEFAULT_INIT_WEIGHT_STD: f32 = 0.01;
/// Initial policy variance, as `init_var` in cbfinn/gps (action units²).
pub const DEFAULT_INIT_VARIANCE: f32 = 0.1;
/// Lower bound on the normalisation std, so constant observation entries do not blow up.
pub const MIN_OBS_STD: f64 = 1e-3;

/// Where one layer's weight and bias live in the flat parameter vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerSlot {
    /// Input width d_l.
    pub inputs: usize,
    /// Output width d_{l+1}.
    pub outputs: usize,
    /// Offset of `W_l` (row-major `outputs × inputs`).
    pub weight_offset: usize,
    /// Offset of `b_l`.
    pub bias_offset: usize,
}

/// The flat vector does not fit this policy's dimensions.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("flat MLP parameters have {found} values but this policy needs {expected}")]
pub struct FlatLengthError {
    pub expected: usize,
    pub found: usize,
}

/// The global MLP policy. Parameters are f32; inputs and outputs of [`MlpPolicy::forward`] are f64.
#[derive(Clone, Debug, PartialEq)]
pub struct MlpPolicy {
    /// What the policy reads: its input width is the space's dimension.
    obs_space: ObservationSpace,
    obs_dim: usize,
    hidden: Vec<usize>,
    action_dim: usize,
    layers: Vec<LayerSlot>,
    params: Vec<f32>,
    normalisation_fitted: bool,
    /// GPS iteration whose S-step produced these parameters (set by the learner loop).
    pub iteration: u64,
    /// The robot the policy was trained for (set by the learner; saved in the file's metadata).
    pub profile: Option<RobotProfile>,
    /// Whether it is safe to deploy, as `up` measured it (saved in the file's metadata).
    pub certificate: Option<crate::verdict::Certificate>,
}

impl MlpPolicy {
    /// A fresh policy: weights ~ N(0, 0.01²), biases 0, identity normalisation, variance 0.1.
    pub fn new(
        obs_space: ObservationSpace,
        hidden: &[usize],
        action_dim: usize,
        seed: u64,
    ) -> Self {
        Self::with_init_std(obs_space, hidden, action_dim, DEFAULT_INIT_WEIGHT_STD, seed)
    }

    /// As [`MlpPolicy::new`] with weights ~ N(0, `weight_std`²).
    pub fn with_init_std(
        obs_space: ObservationSpace,
        hidden: &[usize],
        action_dim: usize,
        weight_std: f32,
        seed: u64,
    ) -> Self {
        let obs_dim = obs_space.dim();
        let mut policy = Self::zeroed(obs_space, hidden, action_dim);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let normal = Normal::new(0.0f32, weight_std).expect("weight std must be finite and >= 0");
        for slot in policy.layers.clone() {
            let w = &mut policy.params[slot.weight_offset..slot.bias_offset];
            w.iter_mut().for_each(|x| *x = normal.sample(&mut rng));
        }
        let n = policy.network_len();
        let (mean, rest) = policy.params[n..].split_at_mut(obs_dim);
        let (std, var) = rest.split_at_mut(obs_dim);
        mean.fill(0.0);
        std.fill(1.0);
        var.fill(DEFAULT_INIT_VARIANCE);
        policy
    }

    /// All-zero parameters with the given architecture (checkpoint loading fills them in).
    pub(crate) fn zeroed(obs_space: ObservationSpace, hidden: &[usize], action_dim: usize) -> Self {
        let obs_dim = obs_space.dim();
        assert!(
            obs_dim > 0 && action_dim > 0,
            "MLP dimensions must be positive"
        );
        assert!(
            hidden.iter().all(|&h| h > 0),
            "hidden layer sizes must be positive"
        );
        let mut widths = Vec::with_capacity(hidden.len() + 2);
        widths.push(obs_dim);
        widths.extend_from_slice(hidden);
        widths.push(action_dim);
        let mut layers = Vec::with_capacity(widths.len() - 1);
        let mut offset = 0;
        for pair in widths.windows(2) {
            let (inputs, outputs) = (pair[0], pair[1]);
            layers.push(LayerSlot {
                inputs,
                outputs,
                weight_offset: offset,
                bias_offset: offset + inputs * outputs,
            });
            offset += (inputs + 1) * outputs;
        }
        Self {
            obs_space,
            obs_dim,
            hidden: hidden.to_vec(),
            action_dim,
            layers,
            params: vec![0.0; offset + 2 * obs_dim + action_dim],
            normalisation_fitted: false,
            iteration: 0,
            profile: None,
            certificate: None,
        }
    }

    /// The observation space the policy was trained on.
    pub fn obs_space(&self) -> &ObservationSpace {
        &self.obs_space
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }
    pub fn hidden(&self) -> &[usize] {
        &self.hidden
    }
    /// The layers, input layer first; `layers().len() == hidden().len() + 1`.
    pub fn layers(&self) -> &[LayerSlot] {
        &self.layers
    }
    /// Widest layer (input, hidden or output); the scratch row count.
    pub fn max_width(&self) -> usize {
        self.layers
            .iter()
            .map(|s| s.inputs.max(s.outputs))
            .max()
            .unwrap_or(0)
    }

    /// `W_l` as a `outputs × inputs` matrix view.
    pub fn weight(&self, layer: usize) -> MatRef<'_, f32> {
        let s = self.layers[layer];
        MatRef::from_row_major_slice(
            &self.params[s.weight_offset..s.bias_offset],
            s.outputs,
            s.inputs,
        )
    }
    /// `b_l`.
    pub fn bias(&self, layer: usize) -> &[f32] {
        let s = self.layers[layer];
        &self.params[s.bias_offset..s.bias_offset + s.outputs]
    }

    /// Number of weights and biases (the leading part of the flat layout).
    pub fn network_len(&self) -> usize {
        let last = self.layers.last().expect("an MLP has at least one layer");
        last.bias_offset + last.outputs
    }
    /// The weights and biases, in flat layout order.
    pub fn network_params(&self) -> &[f32] {
        &self.params[..self.network_len()]
    }
    /// Mutable weights and biases, for the optimiser.
    pub fn network_params_mut(&mut self) -> &mut [f32] {
        let n = self.network_len();
        &mut self.params[..n]
    }

    pub fn obs_mean(&self) -> &[f32] {
        let n = self.network_len();
        &self.params[n..n + self.obs_dim]
    }
    pub fn obs_std(&self) -> &[f32] {
        let n = self.network_len() + self.obs_dim;
        &self.params[n..n + self.obs_dim]
    }
    /// Whether the observation normalisation has been fitted (it is then frozen).
    pub fn normalisation_fitted(&self) -> bool {
        self.normalisation_fitted
    }
    /// Sets (and freezes) the observation normalisation; `std` entries are clamped to [`MIN_OBS_STD`].
    pub fn set_normalisation(&mut self, mean: &[f64], std: &[f64]) {
        assert_eq!(mean.len(), self.obs_dim, "normalisation mean length");
        assert_eq!(std.len(), self.obs_dim, "normalisation std length");
        let n = self.network_len();
        let (m, rest) = self.params[n..].split_at_mut(self.obs_dim);
        let (s, _) = rest.split_at_mut(self.obs_dim);
        m.iter_mut().zip(mean).for_each(|(d, &v)| *d = v as f32);
        s.iter_mut()
            .zip(std)
            .for_each(|(d, &v)| *d = v.max(MIN_OBS_STD) as f32);
        self.normalisation_fitted = true;
    }
    pub(crate) fn set_normalisation_fitted(&mut self, fitted: bool) {
        self.normalisation_fitted = fitted;
    }

    /// Diagonal of the policy covariance (action units²).
    pub fn variance(&self) -> &[f32] {
        &self.params[self.params.len() - self.action_dim..]
    }
    pub fn set_variance(&mut self, variance: &[f64]) {
        assert_eq!(variance.len(), self.action_dim, "variance length");
        let start = self.params.len() - self.action_dim;
        let dst = &mut self.params[start..];
        dst.iter_mut()
            .zip(variance)
            .for_each(|(d, &v)| *d = v as f32);
    }

    /// All parameters in the documented flat layout (see the module doc).
    pub fn flat_params(&self) -> &[f32] {
        &self.params
    }
    pub fn flat_len(&self) -> usize {
        self.params.len()
    }
    /// Overwrites all parameters from a flat vector in the documented layout.
    pub fn load_flat(&mut self, flat: &[f32]) -> Result<(), FlatLengthError> {
        if flat.len() != self.params.len() {
            return Err(FlatLengthError {
                expected: self.params.len(),
                found: flat.len(),
            });
        }
        self.params.copy_from_slice(flat);
        Ok(())
    }

    /// Writes the normalised observation `(o − mean)/std` into `dst` (f64 arithmetic, f32 result).
    pub fn normalise_into(&self, obs: impl Iterator<Item = f64>, dst: &mut [f32]) {
        let (mean, std) = (self.obs_mean(), self.obs_std());
        for (((d, o), &m), &s) in dst.iter_mut().zip(obs).zip(mean).zip(std) {
            *d = normalise(o, m, s);
        }
    }

    /// Mean action f_θ(o) of one observation. Allocation-free; `scratch` must come from
    /// [`MlpScratch::new`] for a policy of the same architecture (or any scratch: it grows once).
    pub fn forward(&self, obs: &[f64], scratch: &mut MlpScratch, out: &mut [f64]) {
        assert_eq!(obs.len(), self.obs_dim, "observation length");
        assert_eq!(out.len(), self.action_dim, "action length");
        let result = self.forward_f32(obs.iter().copied(), 1, scratch);
        out.iter_mut().zip(result).for_each(|(o, &r)| *o = r as f64);
    }

    /// Mean actions of many observations: row `i` of `obs` (`n × obs_dim`) gives row `i` of `out`
    /// (`n × action_dim`). Allocation-free once `scratch` holds `n` columns (it grows otherwise),
    /// apart from a one-time set-up inside faer on the first large product (measured: ~500 small
    /// allocations once, none afterwards).
    pub fn forward_batch(
        &self,
        obs: MatRef<'_, f64>,
        scratch: &mut MlpScratch,
        mut out: MatMut<'_, f64>,
    ) {
        let n = obs.nrows();
        assert_eq!(obs.ncols(), self.obs_dim, "observation width");
        assert_eq!(
            (out.nrows(), out.ncols()),
            (n, self.action_dim),
            "output shape"
        );
        // Column-major obs_dim × n, so each observation is one contiguous network input column.
        let values = (0..n).flat_map(|i| (0..self.obs_dim).map(move |j| obs[(i, j)]));
        let result = self.forward_f32(values, n, scratch);
        for i in 0..n {
            let col = &result[i * self.action_dim..(i + 1) * self.action_dim];
            for (k, &r) in col.iter().enumerate() {
                out[(i, k)] = r as f64;
            }
        }
    }

    /// Runs the network on `n` observations given column by column; returns the
    /// `action_dim × n` column-major output, which lives in `scratch`.
    fn forward_f32<'s>(
        &self,
        obs: impl Iterator<Item = f64>,
        n: usize,
        scratch: &'s mut MlpScratch,
    ) -> &'s [f32] {
        scratch.reserve(self.max_width(), n);
        let MlpScratch { front, back, .. } = scratch;
        let (mean, std) = (self.obs_mean(), self.obs_std());
        for (idx, o) in obs.enumerate() {
            let j = idx % self.obs_dim;
            front[idx] = normalise(o, mean[j], std[j]);
        }
        let last = self.layers.len() - 1;
        for (l, s) in self.layers.iter().enumerate() {
            let input = MatRef::from_column_major_slice(&front[..s.inputs * n], s.inputs, n);
            let z = MatMut::from_column_major_slice_mut(&mut back[..s.outputs * n], s.outputs, n);
            matmul(z, Accum::Replace, self.weight(l), input, 1.0f32, Par::Seq);
            let bias = self.bias(l);
            for col in back[..s.outputs * n].chunks_exact_mut(s.outputs) {
                if l == last {
                    col.iter_mut().zip(bias).for_each(|(v, &b)| *v += b);
                } else {
                    col.iter_mut()
                        .zip(bias)
                        .for_each(|(v, &b)| *v = (*v + b).max(0.0));
                }
            }
            std::mem::swap(front, back);
        }
        &front[..self.action_dim * n]
    }
}

/// One normalised input: the subtraction and division are done in f64 so that large raw
/// observations keep their precision; the Python reference does the same.
#[inline]
fn normalise(obs: f64, mean: f32, std: f32) -> f32 {
    ((obs - mean as f64) / std as f64) as f32
}

/// Reusable activation buffers for [`MlpPolicy::forward`] and [`MlpPolicy::forward_batch`].
#[derive(Clone, Debug, Default)]
pub struct MlpScratch {
    front: Vec<f32>,
    back: Vec<f32>,
}

impl MlpScratch {
    /// Buffers for batches of up to `max_batch` observations of `policy`.
    pub fn new(policy: &MlpPolicy, max_batch: usize) -> Self {
        let mut scratch = Self::default();
        scratch.reserve(policy.max_width(), max_batch.max(1));
        scratch
    }

    fn reserve(&mut self, width: usize, n: usize) {
        let len = width * n;
        if self.front.len() < len {
            self.front.resize(len, 0.0);
            self.back.resize(len, 0.0);
        }
    }
}

#[cfg(test)]
mod tests;
