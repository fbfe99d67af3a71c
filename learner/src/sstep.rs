//! The S-step (Algorithm 1, line 6): supervised projection of the local linear-Gaussian
//! controllers onto the global MLP policy, following cbfinn/gps `PolicyOpt*.update`.
//!
//! Given tuples (o_i, μ_i, Λ_i) from all conditions (observation, target mean K_t x + k_t and
//! target precision Σ_t⁻¹ of the new local controller), with normalised weights w_i, it minimises
//! `L = 1/(2|B|) Σ_{i∈B} (μ_i − f(o_i))ᵀ w_i Λ_i (μ_i − f(o_i)) + weight_decay · ½‖θ‖²`
//! over minibatches B with Adam, then sets the policy variance to
//! `var_j = Σ_i w_i / (Σ_i (Λ_i)_jj + 2 N ent_reg)` (the harmonic mean of the local variances when
//! the weights are uniform and ent_reg = 0). The observation normalisation is fitted on the first
//! S-step and then frozen. Forward and backward passes are written out by hand on faer f32 matmul.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tt4_shared::mlp::MlpPolicy;

/// S-step hyperparameters; defaults are cbfinn/gps `policy_opt/config.py` (gps-math §1b, §5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SStepConfig {
    /// Minibatch steps per S-step.
    pub iterations: usize,
    pub batch_size: usize,
    /// Adam step size α.
    pub learning_rate: f64,
    /// Adam β1 (`momentum` in cbfinn/gps).
    pub beta1: f64,
    pub beta2: f64,
    pub epsilon: f64,
    /// L2 penalty on all weights and biases, added to the gradient (not decoupled).
    pub weight_decay: f64,
    /// Entropy regulariser of the variance update.
    pub ent_reg: f64,
}

impl Default for SStepConfig {
    fn default() -> Self {
        Self {
            iterations: 5000,
            batch_size: 25,
            learning_rate: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
            weight_decay: 0.005,
            ent_reg: 0.0,
        }
    }
}

/// Outcome of one S-step. Losses are the weighted data term `1/(2N) Σ_i eᵢᵀ w_i Λ_i eᵢ` over all
/// N tuples (no weight decay), before and after training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SStepReport {
    pub loss_start: f64,
    pub loss_end: f64,
    pub iterations: usize,
}

/// cbfinn/gps weight normalisation: scale to mean 1, clip at twice the median of the entries
/// above 1e-2, then divide by that median. Constant weights all become 1.
pub fn normalise_weights(weights: &mut [f64]) {
    let total: f64 = weights.iter().sum();
    assert!(total > 0.0, "S-step weights must have a positive sum");
    let scale = weights.len() as f64 / total;
    weights.iter_mut().for_each(|w| *w *= scale);
    let mut big: Vec<f64> = weights.iter().copied().filter(|&w| w > 1e-2).collect();
    big.sort_by(f64::total_cmp);
    let mid = big.len() / 2;
    let median = if big.len() % 2 == 1 {
        big[mid]
    } else {
        0.5 * (big[mid - 1] + big[mid])
    };
    weights
        .iter_mut()
        .for_each(|w| *w = w.min(2.0 * median) / median);
}

/// Diagonal policy variance from the unweighted precisions and the sum of normalised weights.
pub fn variance_update(precision: &[MatRef<'_, f64>], weight_sum: f64, ent_reg: f64) -> Vec<f64> {
    let du = precision[0].nrows();
    let n = precision.len() as f64;
    (0..du)
        .map(|j| {
            let diag: f64 = precision.iter().map(|p| p[(j, j)]).sum();
            weight_sum / (diag + 2.0 * n * ent_reg)
        })
        .collect()
}

/// S-step with the constant MDGPS weights (all 1 after normalisation).
pub fn s_step(
    policy: &mut MlpPolicy,
    obs: MatRef<'_, f64>,
    target_mean: MatRef<'_, f64>,
    target_precision: &[MatRef<'_, f64>],
    config: &SStepConfig,
    seed: u64,
) -> SStepReport {
    let weights = vec![1.0; obs.nrows()];
    s_step_weighted(
        policy,
        obs,
        target_mean,
        target_precision,
        &weights,
        config,
        seed,
    )
}

/// S-step on tuples `(obs row i, target_mean row i, target_precision[i], weights[i])`; the weights
/// are normalised with [`normalise_weights`] first. Shapes: `obs` N × obs_dim, `target_mean`
/// N × action_dim, each precision action_dim × action_dim (symmetric; the same matrix may be
/// referenced by many tuples).
pub fn s_step_weighted(
    policy: &mut MlpPolicy,
    obs: MatRef<'_, f64>,
    target_mean: MatRef<'_, f64>,
    target_precision: &[MatRef<'_, f64>],
    weights: &[f64],
    config: &SStepConfig,
    seed: u64,
) -> SStepReport {
    let n = obs.nrows();
    assert!(n > 0, "the S-step needs at least one tuple");
    assert_eq!(obs.ncols(), policy.obs_dim(), "observation width");
    assert_eq!(
        (target_mean.nrows(), target_mean.ncols()),
        (n, policy.action_dim())
    );
    assert_eq!(
        (target_precision.len(), weights.len()),
        (n, n),
        "one precision and weight per tuple"
    );
    if !policy.normalisation_fitted() {
        fit_normalisation(policy, obs);
    }
    let mut weights = weights.to_vec();
    normalise_weights(&mut weights);
    let data = TrainingSet::new(policy, obs, target_mean, target_precision, &weights);
    let batch = config.batch_size.clamp(1, n);
    let mut ws = Workspace::new(policy, batch.max(EVAL_CHUNK.min(n)));
    let loss_start = data.mean_loss(policy, &mut ws);

    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let mut adam = Adam::new(policy.network_len());
    let span = n / batch * batch;
    for i in 0..config.iterations {
        let start = (i * batch) % span;
        let indices = &order[start..start + batch];
        data.loss_and_gradient(policy, indices, config.weight_decay as f32, &mut ws);
        adam.step(policy.network_params_mut(), &ws.grad, config);
    }

    let loss_end = data.mean_loss(policy, &mut ws);
    let weight_sum: f64 = weights.iter().sum();
    policy.set_variance(&variance_update(
        target_precision,
        weight_sum,
        config.ent_reg,
    ));
    SStepReport {
        loss_start,
        loss_end,
        iterations: config.iterations,
    }
}

/// Mean and (population) std of every observation entry over all tuples.
fn fit_normalisation(policy: &mut MlpPolicy, obs: MatRef<'_, f64>) {
    let n = obs.nrows() as f64;
    let cols = 0..obs.ncols();
    let mean: Vec<f64> = cols
        .clone()
        .map(|j| obs.col(j).iter().sum::<f64>() / n)
        .collect();
    let std: Vec<f64> = cols
        .map(|j| {
            (obs.col(j)
                .iter()
                .map(|&o| (o - mean[j]).powi(2))
                .sum::<f64>()
                / n)
                .sqrt()
        })
        .collect();
    policy.set_normalisation(&mean, &std);
}

/// Tuples per chunk when evaluating the loss over the whole training set.
const EVAL_CHUNK: usize = 256;

/// The training tuples in f32, column-major (one tuple per column), observations normalised and
/// precisions weighted and symmetrised.
struct TrainingSet {
    n: usize,
    obs_dim: usize,
    action_dim: usize,
    obs: Vec<f32>,
    mean: Vec<f32>,
    precision: Vec<f32>,
}

impl TrainingSet {
    fn new(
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
            dst.iter_mut()
                .zip(target_mean.row(i).iter())
                .for_each(|(d, &m)| *d = m as f32);
        }
        let mut precision = vec![0.0f32; du * du * n];
        for ((dst, p), &w) in precision
            .chunks_exact_mut(du * du)
            .zip(target_precision)
            .zip(weights)
        {
            assert_eq!((p.nrows(), p.ncols()), (du, du), "precision shape");
            for r in 0..du {
                for c in 0..du {
                    dst[r * du + c] = (0.5 * w * (p[(r, c)] + p[(c, r)])) as f32;
                }
            }
        }
        Self {
            n,
            obs_dim,
            action_dim: du,
            obs: normalised,
            mean,
            precision,
        }
    }

    /// `1/(2N) Σ eᵀ P e` over all tuples.
    fn mean_loss(&self, policy: &MlpPolicy, ws: &mut Workspace) -> f64 {
        let all: Vec<usize> = (0..self.n).collect();
        let total: f64 = all
            .chunks(ws.capacity)
            .map(|chunk| self.forward_loss(policy, chunk, ws) * chunk.len() as f64)
            .sum();
        total / self.n as f64
    }

    /// Forward pass on `indices`; leaves dL/df in `ws.delta[0]` and returns the batch data loss.
    fn forward_loss(&self, policy: &MlpPolicy, indices: &[usize], ws: &mut Workspace) -> f64 {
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
        let mut loss = 0.0f64;
        for (k, &i) in indices.iter().enumerate() {
            let e = &mut ws.error[..d_u];
            let (yk, mu) = (
                &y[k * d_u..(k + 1) * d_u],
                &self.mean[i * d_u..(i + 1) * d_u],
            );
            e.iter_mut()
                .zip(yk.iter().zip(mu))
                .for_each(|(e, (&y, &m))| *e = y - m);
            let p = &self.precision[i * d_u * d_u..(i + 1) * d_u * d_u];
            let dk = &mut delta[k * d_u..(k + 1) * d_u];
            for (r, d) in dk.iter_mut().enumerate() {
                let pe: f32 = p[r * d_u..(r + 1) * d_u]
                    .iter()
                    .zip(e.iter())
                    .map(|(a, b)| a * b)
                    .sum();
                loss += 0.5 * (e[r] * pe) as f64;
                *d = pe / b as f32;
            }
        }
        loss / b as f64
    }

    /// Loss (data term + weight_decay·½‖θ‖²) on the minibatch `indices`; its gradient with
    /// respect to the network parameters goes to `ws.grad` (flat layout).
    fn loss_and_gradient(
        &self,
        policy: &MlpPolicy,
        indices: &[usize],
        weight_decay: f32,
        ws: &mut Workspace,
    ) -> f64 {
        let b = indices.len();
        let data_loss = self.forward_loss(policy, indices, ws);
        let layers = policy.layers();
        for l in (0..layers.len()).rev() {
            let s = layers[l];
            // dL/dy starts in delta[0]; each layer back-propagates into the other buffer.
            let [d0, d1] = &mut ws.delta;
            let (delta, delta_prev) = if (layers.len() - 1 - l) % 2 == 0 {
                (&*d0, d1)
            } else {
                (&*d1, d0)
            };
            let delta = MatRef::from_column_major_slice(&delta[..s.outputs * b], s.outputs, b);
            let act = MatRef::from_column_major_slice(&ws.acts[l][..s.inputs * b], s.inputs, b);
            let grad_w = &mut ws.grad[s.weight_offset..s.bias_offset];
            let grad_w = MatMut::from_row_major_slice_mut(grad_w, s.outputs, s.inputs);
            matmul(
                grad_w,
                Accum::Replace,
                delta,
                act.transpose(),
                1.0f32,
                Par::Seq,
            );
            let grad_b = &mut ws.grad[s.bias_offset..s.bias_offset + s.outputs];
            grad_b.fill(0.0);
            for k in 0..b {
                grad_b
                    .iter_mut()
                    .zip(delta.col(k).iter())
                    .for_each(|(g, &d)| *g += d);
            }
            if l > 0 {
                let back = &mut delta_prev[..s.inputs * b];
                let dst = MatMut::from_column_major_slice_mut(back, s.inputs, b);
                matmul(
                    dst,
                    Accum::Replace,
                    policy.weight(l).transpose(),
                    delta,
                    1.0f32,
                    Par::Seq,
                );
                // ReLU derivative: the activation is positive exactly where the unit was active.
                back.iter_mut()
                    .zip(&ws.acts[l][..s.inputs * b])
                    .for_each(|(g, &a)| {
                        if a <= 0.0 {
                            *g = 0.0
                        }
                    });
            }
        }
        let theta = policy.network_params();
        let mut decay = 0.0f64;
        for (g, &t) in ws.grad.iter_mut().zip(theta) {
            *g += weight_decay * t;
            decay += (t * t) as f64;
        }
        data_loss + 0.5 * weight_decay as f64 * decay
    }
}

/// Activations, back-propagated errors and the gradient for batches of up to `capacity` tuples.
struct Workspace {
    capacity: usize,
    /// `acts[l]` is the input of layer l (`acts[0]` the normalised observations), column-major.
    acts: Vec<Vec<f32>>,
    /// Ping-pong buffers for dL/dz of consecutive layers.
    delta: [Vec<f32>; 2],
    error: Vec<f32>,
    grad: Vec<f32>,
}

impl Workspace {
    fn new(policy: &MlpPolicy, capacity: usize) -> Self {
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

    fn step(&mut self, theta: &mut [f32], grad: &[f32], config: &SStepConfig) {
        self.t += 1;
        let (b1, b2) = (config.beta1, config.beta2);
        let rate = config.learning_rate * (1.0 - b2.powi(self.t)).sqrt() / (1.0 - b1.powi(self.t));
        let (b1, b2, rate, eps) = (b1 as f32, b2 as f32, rate as f32, config.epsilon as f32);
        for (((th, &g), m), v) in theta.iter_mut().zip(grad).zip(&mut self.m).zip(&mut self.v) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *th -= rate * *m / (v.sqrt() + eps);
        }
    }
}

#[cfg(test)]
mod tests;
