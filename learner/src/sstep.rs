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

mod train;

use faer::MatRef;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use train::{AdamSteps, TrainingSet, Workspace};
use tt4_shared::mlp::MlpPolicy;

pub use train::{FLUSH, FLUSH_SECOND_MOMENT};

// S-step hyperparameters; defined with the configuration (its `[s_step]` table), where each
// field's meaning and the reference defaults are documented.
pub use tt4_shared::config::SStepParams as SStepConfig;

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
/// N × action_dim, each precision action_dim × action_dim (symmetric). Tuples of one condition
/// and time step should reference the same precision matrix: it is then stored (and cached) once.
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
    let mean_shape = (target_mean.nrows(), target_mean.ncols());
    assert_eq!(mean_shape, (n, policy.action_dim()), "target mean shape");
    let counts = (target_precision.len(), weights.len());
    assert_eq!(counts, (n, n), "one precision and weight per tuple");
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
    let steps = AdamSteps {
        data: &data,
        order: &order,
        batch,
        config,
    };
    steps.run(policy, &mut ws);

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
    let column_mean = |j: usize| obs.col(j).iter().sum::<f64>() / n;
    let mean: Vec<f64> = (0..obs.ncols()).map(column_mean).collect();
    let column_std = |j: usize| {
        let ss: f64 = obs.col(j).iter().map(|&o| (o - mean[j]).powi(2)).sum();
        (ss / n).sqrt()
    };
    let std: Vec<f64> = (0..obs.ncols()).map(column_std).collect();
    policy.set_normalisation(&mean, &std);
}

/// Tuples per chunk when evaluating the loss over the whole training set.
const EVAL_CHUNK: usize = 256;

#[cfg(test)]
mod tests;
