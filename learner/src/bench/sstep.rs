//! Benchmark of the S-step and of global-policy inference: one S-step with the default
//! hyperparameters on conditions × samples × horizon synthetic tuples with full action-dim
//! precision matrices (one per condition and time step, shared by that step's samples, as the
//! C-step produces them), then the mean-action cost per observation, one at a time and batched.

use crate::sstep::{SStepConfig, s_step};
use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::hint::black_box;
use std::time::Instant;
use tt4_shared::mlp::{DEFAULT_HIDDEN, MlpPolicy, MlpScratch};
use tt4_shared::obs::ObservationSpace;
use tt4_shared::state::ACTION_DIM;

/// Target wall time of one default S-step on the default problem, in s.
pub const TARGET_SSTEP_S: f64 = 1.0;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SStepBenchConfig {
    pub conditions: usize,
    pub samples_per_condition: usize,
    pub horizon: usize,
    /// The observations' space (its size is the network's input width).
    #[serde(deserialize_with = "tt4_shared::obs::obs_space_named")]
    pub obs_space: ObservationSpace,
    pub hidden: Vec<usize>,
    pub sstep: SStepConfig,
    /// Inference figures are the minimum over this many passes over all tuples.
    pub inference_repeats: usize,
    pub seed: u64,
}

impl Default for SStepBenchConfig {
    fn default() -> Self {
        Self {
            conditions: 6,
            samples_per_condition: 15,
            horizon: 50,
            obs_space: ObservationSpace::parse("acc12").expect("acc12 is a known space"),
            hidden: DEFAULT_HIDDEN.to_vec(),
            sstep: SStepConfig::default(),
            inference_repeats: 5,
            seed: 0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SStepBenchReport {
    pub config: SStepBenchConfig,
    pub tuples: usize,
    /// Weights and biases trained.
    pub network_params: usize,
    pub sstep_s: f64,
    pub sstep_us_per_iteration: f64,
    pub target_sstep_s: f64,
    pub meets_target: bool,
    pub loss_start: f64,
    pub loss_end: f64,
    /// `MlpPolicy::forward`, one observation per call, µs per observation.
    pub inference_single_us: f64,
    /// `MlpPolicy::forward_batch` on all tuples at once, µs per observation.
    pub inference_batched_us_per_obs: f64,
    pub inference_batch: usize,
}

fn randn(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// Runs the benchmark (single-threaded numerics; takes about a second with the defaults).
pub fn run(config: &SStepBenchConfig) -> SStepBenchReport {
    let c = config;
    let (du, d_o) = (ACTION_DIM, c.obs_space.dim());
    let steps = c.conditions * c.horizon;
    let n = steps * c.samples_per_condition;
    let mut rng = ChaCha8Rng::seed_from_u64(c.seed);

    // Λ_{m,t} = A Aᵀ/du + I, scaled like the inverse of a 0.01 m² action variance.
    let precisions: Vec<Mat<f64>> = (0..steps)
        .map(|_| {
            let a = Mat::from_fn(du, du, |_, _| randn(&mut rng));
            Mat::from_fn(du, du, |r, col| {
                let aat: f64 = (0..du).map(|k| a[(r, k)] * a[(col, k)]).sum();
                100.0 * (aat / du as f64 + if r == col { 1.0 } else { 0.0 })
            })
        })
        .collect();
    // Tuple (m, i, t) sits at row (m·samples + i)·horizon + t.
    let precision_refs: Vec<_> = (0..n)
        .map(|row| {
            let (m, t) = (row / (c.samples_per_condition * c.horizon), row % c.horizon);
            precisions[m * c.horizon + t].as_ref()
        })
        .collect();
    let obs = Mat::from_fn(n, d_o, |_, _| randn(&mut rng));
    let mixing = Mat::from_fn(du, d_o, |_, _| randn(&mut rng) / (d_o as f64).sqrt());
    let target_mean = Mat::from_fn(n, du, |i, k| {
        let z: f64 = (0..d_o).map(|j| mixing[(k, j)] * obs[(i, j)]).sum();
        0.3 + 0.05 * z.tanh()
    });

    let mut policy = MlpPolicy::new(c.obs_space.clone(), &c.hidden, du, c.seed);
    let start = Instant::now();
    let report = s_step(
        &mut policy,
        obs.as_ref(),
        target_mean.as_ref(),
        &precision_refs,
        &c.sstep,
        c.seed,
    );
    let sstep_s = start.elapsed().as_secs_f64();

    let mut scratch = MlpScratch::new(&policy, n);
    let mut action = vec![0.0; du];
    let rows: Vec<Vec<f64>> = (0..n)
        .map(|i| obs.row(i).iter().copied().collect())
        .collect();
    let mut single_s = f64::INFINITY;
    let mut batched_s = f64::INFINITY;
    let mut out = Mat::<f64>::zeros(n, du);
    for _ in 0..c.inference_repeats.max(1) {
        let start = Instant::now();
        for row in &rows {
            policy.forward(black_box(row), &mut scratch, &mut action);
            black_box(&action);
        }
        single_s = single_s.min(start.elapsed().as_secs_f64());
        let start = Instant::now();
        policy.forward_batch(black_box(obs.as_ref()), &mut scratch, out.as_mut());
        black_box(&out);
        batched_s = batched_s.min(start.elapsed().as_secs_f64());
    }

    SStepBenchReport {
        config: c.clone(),
        tuples: n,
        network_params: policy.network_len(),
        sstep_s,
        sstep_us_per_iteration: 1e6 * sstep_s / c.sstep.iterations.max(1) as f64,
        target_sstep_s: TARGET_SSTEP_S,
        meets_target: sstep_s <= TARGET_SSTEP_S,
        loss_start: report.loss_start,
        loss_end: report.loss_end,
        inference_single_us: 1e6 * single_s / n as f64,
        inference_batched_us_per_obs: 1e6 * batched_s / n as f64,
        inference_batch: n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_run_reports_consistent_figures() {
        let config = SStepBenchConfig {
            conditions: 2,
            samples_per_condition: 3,
            horizon: 10,
            obs_space: ObservationSpace::acc6(),
            hidden: vec![16],
            sstep: SStepConfig {
                iterations: 300,
                ..Default::default()
            },
            inference_repeats: 1,
            seed: 1,
        };
        let report = run(&config);
        assert_eq!(report.tuples, 60);
        assert_eq!(report.network_params, 6 * 16 + 16 + 16 * 24 + 24);
        assert!(report.loss_end < report.loss_start, "{report:?}");
        assert!(report.inference_single_us > 0.0 && report.inference_batched_us_per_obs > 0.0);
        let json = serde_json::to_string(&report).unwrap();
        assert!(json.contains("\"sstep_s\""));
    }
}
