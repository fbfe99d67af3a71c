//! The S-step inner loop: the training tuples in f32, the hand-written forward and backward
//! passes of the precision-weighted loss on faer matmul, and Adam.

use super::SStepConfig;
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use std::collections::HashMap;
use tt4_shared::mlp::MlpPolicy;

/// Magnitude below which gradients, parameters and first moments are set to 0 (and
/// [`FLUSH_SECOND_MOMENT`] for the second moment). Under weight decay, Adam shrinks the weights of
/// dead ReLU units geometrically (the gradient shrinks with the weight, the second moment
/// remembers larger ones) until they are subnormal, and subnormal f32 arithmetic is ~100× slower
/// in training and in inference. TF, the reference, avoids this by running with flush-to-zero.
/// Flushing here changes an Adam step by at most `lr · FLUSH / ε ≈ 1e-7 · lr`.
pub const FLUSH: f32 = 1e-15;
/// Flush threshold of the Adam second moment (`FLUSH²`).
pub const FLUSH_SECOND_MOMENT: f32 = 1e-30;

#[inline(always)]
fn flush(x: f32, threshold: f32) -> f32 {
    if x.abs() < threshold { 0.0 } else { x }
}

/// The training tuples in f32, one tuple per column: normalised observations, target means, and
/// an index into the distinct symmetrised precisions (tuples of one condition and time step share
/// one, which keeps them in cache), with the normalised weights kept apart.
pub(super) struct TrainingSet {
    n: usize,
    obs_dim: usize,
    action_dim: usize,
    obs: Vec<f32>,
    mean: Vec<f32>,
    weight: Vec<f32>,
    precision_of: Vec<usize>,
    precision: Vec<f32>,
}

impl TrainingSet {
    pub(super) fn new(
        policy: &MlpPolicy,
        obs: MatRef<'_, f64>,
        target_mean: MatRef<'_, f64>,
        target_precision: &[MatRef<'_, f64>],
        weights: &[f64],
    ) -> Self {
        let (n, obs_dim, du) = (obs.nrows(), obs.ncols(), target_mean.ncols());
        let mut normalised = vec![0.0f32; obs_dim * n];
        for (i, dst) in normalised.chunks_exact_mut(obs_dim).enumerate() {
            policy.normalise_into(obs.row(i).iter().copied(), dst);
        }
        let mut mean = vec![0.0f32; du * n];
        for (i, dst) in mean.chunks_exact_mut(du).enumerate() {
            let row = target_mean.row(i);
            dst.iter_mut()
                .zip(row.iter())
                .for_each(|(d, &m)| *d = m as f32);
        }
        // Matrices are identified by their memory (same pointer and strides), not by value.
        let mut distinct = HashMap::new();
        let mut precision = Vec::new();
        let precision_of = target_precision
            .iter()
            .map(|p| {
                assert_eq!((p.nrows(), p.ncols()), (du, du), "precision shape");
                let key = (p.as_ptr() as usize, p.row_stride(), p.col_stride());
                *distinct.entry(key).or_insert_with(|| {
                    let index = precision.len() / (du * du);
                    for c in 0..du {
                        for r in 0..du {
                            precision.push((0.5 * (p[(r, c)] + p[(c, r)])) as f32);
                        }
                    }
                    index
                })
            })
            .collect();
        let weight = weights.iter().map(|&w| w as f32).collect();
        let action_dim = du;
        Self {
            n,
            obs_dim,
            action_dim,
            obs: normalised,
            mean,
            weight,
            precision_of,
            precision,
        }
    }

    /// `1/(2N) Σ eᵀ w P e` over all tuples.
    pub(super) fn mean_loss(&self, policy: &MlpPolicy, ws: &mut Workspace) -> f64 {
        let all: Vec<usize> = (0..self.n).collect();
        let chunks = all.chunks(ws.capacity);
        let total: f64 = chunks
            .map(|c| self.forward_loss(policy, c, ws) * c.len() as f64)
            .sum();
        total / self.n as f64
    }

    /// Forward pass on `indices`; leaves dL/df in `ws.delta[0]` and returns the batch data loss.
    #[inline(always)]
    pub(super) fn forward_loss(
        &self,
        policy: &MlpPolicy,
        indices: &[usize],
        ws: &mut Workspace,
    ) -> f64 {
        let (b, d_o, d_u) = (indices.len(), self.obs_dim, self.action_dim);
        for (k, &i) in indices.iter().enumerate() {
            ws.acts[0][k * d_o..(k + 1) * d_o].copy_from_slice(&self.obs[i * d_o..(i + 1) * d_o]);
        }
        let last = policy.layers().len() - 1;
        for (l, s) in policy.layers().iter().enumerate() {
            let (head, tail) = ws.acts.split_at_mut(l + 1);
            let input = MatRef::from_column_major_slice(&head[l][..s.inputs * b], s.inputs, b);
            let out = &mut tail[0][..s.outputs * b];
            let z = MatMut::from_column_major_slice_mut(out, s.outputs, b);
            matmul(z, Accum::Replace, policy.weight(l), input, 1.0f32, Par::Seq);
            let bias = policy.bias(l);
            for col in out.chunks_exact_mut(s.outputs) {
                col.iter_mut().zip(bias).for_each(|(v, &c)| *v += c);
                if l != last {
                    col.iter_mut().for_each(|v| *v = v.max(0.0));
                }
            }
        }
        let y = &ws.acts[last + 1];
        let delta = &mut ws.delta[0];
        let e = &mut ws.error[..d_u];
        let mut loss = 0.0f64;
        for (k, &i) in indices.iter().enumerate() {
            let (yk, mu) = (
                &y[k * d_u..(k + 1) * d_u],
                &self.mean[i * d_u..(i + 1) * d_u],
            );
            e.iter_mut()
                .zip(yk.iter().zip(mu))
                .for_each(|(e, (&y, &m))| *e = y - m);
            let p = self.precision_of[i] * d_u * d_u;
            let p = &self.precision[p..p + d_u * d_u];
            let dk = &mut delta[k * d_u..(k + 1) * d_u];
            // P e as a sum of columns, so the inner loop vectorises.
            dk.fill(0.0);
            for (column, &ec) in p.chunks_exact(d_u).zip(e.iter()) {
                dk.iter_mut().zip(column).for_each(|(d, &pc)| *d += pc * ec);
            }
            let quad: f32 = dk.iter().zip(e.iter()).map(|(pe, e)| pe * e).sum();
            let w = self.weight[i];
            loss += 0.5 * (w * quad) as f64;
            let scale = w / b as f32;
            dk.iter_mut().for_each(|d| *d *= scale);
        }
        loss / b as f64
    }

    /// Data loss on the minibatch `indices`; the gradient of the data loss plus the weight decay
    /// `weight_decay·½‖θ‖²` with respect to the network parameters goes to `ws.grad`.
    #[inline(always)]
    pub(super) fn gradient(
        &self,
        policy: &MlpPolicy,
        indices: &[usize],
        weight_decay: f32,
        ws: &mut Workspace,
    ) -> f64 {
        let b = indices.len();
        let data_loss = self.forward_loss(policy, indices, ws);
        let layers = policy.layers();
        for (l, s) in layers.iter().enumerate().rev() {
            // dL/dy starts in delta[0]; each layer back-propagates into the other buffer.
            let [d0, d1] = &mut ws.delta;
            let (delta, delta_prev) = if (layers.len() - 1 - l).is_multiple_of(2) {
                (&*d0, d1)
            } else {
                (&*d1, d0)
            };
            let delta = &delta[..s.outputs * b];
            let delta_m = MatRef::from_column_major_slice(delta, s.outputs, b);
            let act = MatRef::from_column_major_slice(&ws.acts[l][..s.inputs * b], s.inputs, b);
            let grad_w = &mut ws.grad[s.weight_offset..s.bias_offset];
            let grad_w = MatMut::from_row_major_slice_mut(grad_w, s.outputs, s.inputs);
            matmul(
                grad_w,
                Accum::Replace,
                delta_m,
                act.transpose(),
                1.0f32,
                Par::Seq,
            );
            let grad_b = &mut ws.grad[s.bias_offset..s.bias_offset + s.outputs];
            grad_b.fill(0.0);
            for col in delta.chunks_exact(s.outputs) {
                grad_b.iter_mut().zip(col).for_each(|(g, &d)| *g += d);
            }
            if l > 0 {
                let back = &mut delta_prev[..s.inputs * b];
                let dst = MatMut::from_column_major_slice_mut(&mut *back, s.inputs, b);
                let weight_t = policy.weight(l).transpose();
                matmul(dst, Accum::Replace, weight_t, delta_m, 1.0f32, Par::Seq);
                // ReLU derivative: the activation is positive exactly where the unit was active.
                let act = &ws.acts[l][..s.inputs * b];
                back.iter_mut()
                    .zip(act)
                    .for_each(|(g, &a)| *g = if a > 0.0 { *g } else { 0.0 });
            }
        }
        let theta = policy.network_params();
        ws.grad
            .iter_mut()
            .zip(theta)
            .for_each(|(g, &t)| *g += weight_decay * t);
        data_loss
    }
}

/// The weight-decay term `weight_decay·½‖θ‖²` of the loss.
#[cfg(test)]
pub(super) fn penalty(policy: &MlpPolicy, weight_decay: f64) -> f64 {
    let sq: f64 = policy
        .network_params()
        .iter()
        .map(|&t| (t as f64).powi(2))
        .sum();
    0.5 * weight_decay * sq
}

/// Activations, back-propagated errors and the gradient for batches of up to `capacity` tuples.
pub(super) struct Workspace {
    capacity: usize,
    /// `acts[l]` is the input of layer l (`acts[0]` the normalised observations), column-major.
    acts: Vec<Vec<f32>>,
    /// Ping-pong buffers for dL/dz of consecutive layers.
    delta: [Vec<f32>; 2],
    error: Vec<f32>,
    pub(super) grad: Vec<f32>,
}

impl Workspace {
    pub(super) fn new(policy: &MlpPolicy, capacity: usize) -> Self {
        let layers = policy.layers();
        let mut acts: Vec<Vec<f32>> = layers
            .iter()
            .map(|s| vec![0.0; s.inputs * capacity])
            .collect();
        acts.push(vec![0.0; policy.action_dim() * capacity]);
        let width = policy.max_width() * capacity;
        Self {
            capacity,
            acts,
            delta: [vec![0.0; width], vec![0.0; width]],
            error: vec![0.0; policy.action_dim()],
            grad: vec![0.0; policy.network_len()],
        }
    }
}

/// Adam with bias correction (Kingma & Ba; the TF/Caffe solver of cbfinn/gps).
struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    t: i32,
}

impl Adam {
    fn new(len: usize) -> Self {
        Self {
            m: vec![0.0; len],
            v: vec![0.0; len],
            t: 0,
        }
    }

    #[inline(always)]
    fn step(&mut self, theta: &mut [f32], grad: &[f32], config: &SStepConfig) {
        self.t += 1;
        let (b1, b2) = (config.beta1, config.beta2);
        let rate = config.learning_rate * (1.0 - b2.powi(self.t)).sqrt() / (1.0 - b1.powi(self.t));
        let (b1, b2, rate, eps) = (b1 as f32, b2 as f32, rate as f32, config.epsilon as f32);
        for (((th, &g), m), v) in theta.iter_mut().zip(grad).zip(&mut self.m).zip(&mut self.v) {
            let g = flush(g, FLUSH);
            *m = flush(b1 * *m + (1.0 - b1) * g, FLUSH);
            *v = flush(b2 * *v + (1.0 - b2) * g * g, FLUSH_SECOND_MOMENT);
            *th = flush(*th - rate * *m / (v.sqrt() + eps), FLUSH);
        }
    }
}

/// The Adam steps of one S-step: `config.iterations` minibatches of `batch` tuples of `data`,
/// taken in turn from `order`.
pub(super) struct AdamSteps<'a> {
    pub(super) data: &'a TrainingSet,
    pub(super) order: &'a [usize],
    pub(super) batch: usize,
    pub(super) config: &'a SStepConfig,
}

impl AdamSteps<'_> {
    /// Trains `policy`; Adam's moments start at zero and live within the call, as in `sstep`.
    pub(super) fn run(&self, policy: &mut MlpPolicy, ws: &mut Workspace) {
        // The element-wise loops (bias, ReLU, P e, Adam) take about half the time when compiled
        // for the baseline x86-64 target; recompiling them for the running CPU's vector width
        // halves it. No float contraction happens in Rust, so every path computes bit-identical
        // results.
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F, checked just above.
                return unsafe { self.run_avx512(policy, ws) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { self.run_avx2(policy, ws) };
            }
        }
        self.run_inlined(policy, ws);
    }

    /// The training loop; inlined into each target-feature variant below.
    #[inline(always)]
    fn run_inlined(&self, policy: &mut MlpPolicy, ws: &mut Workspace) {
        let (order, batch, config) = (self.order, self.batch, self.config);
        let mut adam = Adam::new(policy.network_len());
        // Batch i takes order[s..s + batch] with s = i·batch mod (⌊N/batch⌋·batch), as cbfinn/gps.
        let span = order.len() / batch * batch;
        for i in 0..config.iterations {
            let start = (i * batch) % span;
            let indices = &order[start..start + batch];
            self.data
                .gradient(policy, indices, config.weight_decay as f32, ws);
            adam.step(policy.network_params_mut(), &ws.grad, config);
        }
    }
}

/// [`AdamSteps::run_inlined`] compiled for one target feature, so the loop uses its wider
/// registers.
macro_rules! run_with_feature {
    ($name:ident, $feature:literal) => {
        impl AdamSteps<'_> {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = $feature)]
            fn $name(&self, policy: &mut MlpPolicy, ws: &mut Workspace) {
                self.run_inlined(policy, ws);
            }
        }
    };
}
run_with_feature!(run_avx512, "avx512f");
run_with_feature!(run_avx2, "avx2");
