//! Benchmark of the C-step numerics at the TT-4 size (dX = 96, dU = 24, T = 50) on one core:
//! one LQG backward pass, and one full C-step including the η dual search, on synthetic
//! seeded random stable dynamics. Compared with the numpy + OpenBLAS reference of cbfinn/gps
//! measured on one core (54 ms per backward pass, 0.73 s per C-step of 5 passes).

use crate::c_step::{CStepConfig, c_step};
use crate::cost_expansion::QuadraticCost;
use crate::dynamics::LinearDynamics;
use crate::kl::KlPenalty;
use crate::lqg::{
    Augmentation, LqgWorkspace, backward_flops, backward_flops_executed, backward_into,
};
use faer::{Col, Mat};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use tt4_shared::linear_gaussian::LinearGaussian;

/// numpy + OpenBLAS, one core: one backward pass (ms).
pub const NUMPY_BACKWARD_MS: f64 = 54.0;
/// numpy + OpenBLAS, one core: one C-step with 5 backward passes (ms).
pub const NUMPY_C_STEP_MS: f64 = 730.0;
/// Backward passes in the numpy C-step figure.
pub const NUMPY_C_STEP_PASSES: usize = 5;

/// Problem size and repetitions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CStepBenchConfig {
    pub dim_x: usize,
    pub dim_u: usize,
    pub horizon: usize,
    /// Timed repetitions (after one warm-up); the report gives the fastest and the median.
    pub repeats: usize,
    pub seed: u64,
    /// KL budget per time step: ε = kl_step · T.
    pub kl_step: f64,
}

impl Default for CStepBenchConfig {
    fn default() -> Self {
        Self {
            dim_x: 96,
            dim_u: 24,
            horizon: 50,
            repeats: 7,
            seed: 0,
            kl_step: 0.2,
        }
    }
}

/// What one run measured.
#[derive(Clone, Debug, Serialize)]
pub struct CStepBenchReport {
    pub dim_x: usize,
    pub dim_u: usize,
    pub horizon: usize,
    pub repeats: usize,
    /// Fastest wall time of one backward pass (ms): the least disturbed by other processes on
    /// a shared machine. The median follows.
    pub backward_ms: f64,
    pub backward_median_ms: f64,
    /// Nominal flops of one backward pass (the reference's full products, MFLOP).
    pub backward_mflop: f64,
    /// Nominal MFLOP / fastest time.
    pub backward_gflops: f64,
    /// Flops actually executed (symmetric products on one triangle only, MFLOP).
    pub backward_executed_mflop: f64,
    pub backward_executed_gflops: f64,
    /// Estimated f64 peak of one core (GFLOP/s): flop/cycle from the SIMD flags × clock.
    pub core_peak_gflops: Option<f64>,
    pub peak_basis: String,
    /// Executed GFLOP/s over the core peak: how busy the FMA units are.
    pub backward_fraction_of_peak: Option<f64>,
    /// Fastest and median wall time of one C-step (ms), dual search included.
    pub c_step_ms: f64,
    pub c_step_median_ms: f64,
    pub c_step_backward_passes: usize,
    pub c_step_iterations: usize,
    pub c_step_converged: bool,
    pub c_step_kl: f64,
    pub epsilon: f64,
    pub speedup_backward_vs_numpy: f64,
    pub speedup_c_step_vs_numpy: f64,
    /// Speed-up per backward pass of the C-step (it also runs forward passes and KLs), which
    /// corrects for a different number of passes than the reference's 5.
    pub speedup_c_step_per_pass_vs_numpy: f64,
}

fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize, scale: f64) -> Mat<f64> {
    Mat::from_fn(r, c, |_, _| scale * rng.sample::<f64, _>(StandardNormal))
}

fn rand_col(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Col<f64> {
    Col::from_fn(n, |_| scale * rng.sample::<f64, _>(StandardNormal))
}

/// Synthetic condition: F_x = 0.9 I + 0.05 G/√dX (spectral radius ≈ 0.95 < 1), random F_u, small noise;
/// a positive-definite quadratic cost with random linear terms; a random KL target.
pub fn synthetic_problem(
    config: &CStepBenchConfig,
) -> (LinearGaussian, LinearDynamics, QuadraticCost) {
    let (nx, nu, horizon) = (config.dim_x, config.dim_u, config.horizon);
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let sq = (nx as f64).sqrt();
    let fm = (0..horizon)
        .map(|_| {
            let mut f = randn(&mut rng, nx, nx + nu, 0.05 / sq);
            for i in 0..nx {
                f[(i, i)] += 0.9;
            }
            for j in nx..nx + nu {
                for i in 0..nx {
                    f[(i, j)] *= 2.0;
                }
            }
            f
        })
        .collect();
    let diag = |n: usize, v: f64| Mat::from_fn(n, n, |i, j| if i == j { v } else { 0.0 });
    let dynamics = LinearDynamics {
        dim_x: nx,
        dim_u: nu,
        fm,
        fv: (0..horizon).map(|_| rand_col(&mut rng, nx, 0.01)).collect(),
        dyn_covar: vec![diag(nx, 1e-4); horizon],
        x0_mean: rand_col(&mut rng, nx, 0.1),
        x0_cov: diag(nx, 1e-2),
    };
    let mut cost = QuadraticCost::zeros(horizon, nx, nu);
    for t in 0..horizon {
        cost.lxx[t] = Mat::from_fn(nx, nx, |i, j| {
            if i == j {
                0.5 + (i % 7) as f64 * 0.1
            } else {
                0.0
            }
        });
        cost.luu[t] = diag(nu, 1e-2);
        cost.lx[t] = rand_col(&mut rng, nx, 1.0);
        cost.lu[t] = rand_col(&mut rng, nu, 0.1);
    }
    let target = LinearGaussian::from_parts(
        (0..horizon)
            .map(|_| randn(&mut rng, nu, nx, 0.05))
            .collect(),
        (0..horizon).map(|_| rand_col(&mut rng, nu, 0.1)).collect(),
        vec![diag(nu, 0.1); horizon],
    )
    .expect("diagonal covariance is positive definite");
    (target, dynamics, cost)
}

/// f64 flop/cycle of one core from /proc/cpuinfo flags, times its clock.
fn core_peak() -> (Option<f64>, String) {
    let Ok(info) = std::fs::read_to_string("/proc/cpuinfo") else {
        return (None, "no /proc/cpuinfo".into());
    };
    let field = |name: &str| {
        info.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split(':').nth(1))
            .map(|v| v.trim().to_string())
    };
    let flags = field("flags").unwrap_or_default();
    let has = |f: &str| flags.split_whitespace().any(|x| x == f);
    let (per_cycle, isa) = if has("avx512f") {
        (32.0, "AVX-512 (2 FMA × 8 f64 × 2)")
    } else if has("avx2") && has("fma") {
        (16.0, "AVX2 FMA (2 FMA × 4 f64 × 2)")
    } else {
        (4.0, "SSE2")
    };
    match field("cpu MHz").and_then(|m| m.parse::<f64>().ok()) {
        Some(mhz) => (Some(per_cycle * mhz / 1e3), format!("{isa} × {mhz:.0} MHz")),
        None => (None, format!("{isa}, clock unknown")),
    }
}

/// (fastest, median) of a non-empty list of timings.
fn min_median(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[0], v[v.len() / 2])
}

/// Runs the benchmark (single-threaded faer; run it on an otherwise idle core for stable numbers).
pub fn run(config: &CStepBenchConfig) -> CStepBenchReport {
    let (target, dynamics, cost) = synthetic_problem(config);
    let (nx, nu, horizon) = (config.dim_x, config.dim_u, config.horizon);
    let repeats = config.repeats.max(1);
    let penalty = KlPenalty::new(&target);
    let aug = Augmentation::new(&penalty, 1.0, 0.0);
    let mut ws = LqgWorkspace::new(nx, nu);
    let mut out = target.clone();
    let mut pass_ms = Vec::with_capacity(repeats);
    for i in 0..=repeats {
        let start = Instant::now();
        backward_into(&dynamics, &cost, Some(&aug), &mut out, &mut ws).expect("PD cost");
        if i > 0 {
            pass_ms.push(start.elapsed().as_secs_f64() * 1e3);
        }
    }
    let epsilon = config.kl_step * horizon as f64;
    let c_config = CStepConfig::default();
    let mut step_ms = Vec::with_capacity(repeats);
    let mut last = None;
    for i in 0..=repeats {
        let start = Instant::now();
        let r = c_step(&target, &dynamics, &cost, epsilon, 1.0, &c_config).expect("C-step");
        if i > 0 {
            step_ms.push(start.elapsed().as_secs_f64() * 1e3);
        }
        last = Some(r);
    }
    let r = last.expect("at least one C-step");
    let ((backward_ms, backward_median_ms), (c_step_ms, c_step_median_ms)) =
        (min_median(pass_ms), min_median(step_ms));
    let (flops, executed) = (
        backward_flops(horizon, nx, nu),
        backward_flops_executed(horizon, nx, nu),
    );
    let gflops = flops / (backward_ms * 1e-3) / 1e9;
    let executed_gflops = executed / (backward_ms * 1e-3) / 1e9;
    let (peak, peak_basis) = core_peak();
    let numpy_per_pass = NUMPY_C_STEP_MS / NUMPY_C_STEP_PASSES as f64;
    CStepBenchReport {
        dim_x: nx,
        dim_u: nu,
        horizon,
        repeats,
        backward_ms,
        backward_median_ms,
        backward_mflop: flops / 1e6,
        backward_gflops: gflops,
        backward_executed_mflop: executed / 1e6,
        backward_executed_gflops: executed_gflops,
        core_peak_gflops: peak,
        peak_basis,
        backward_fraction_of_peak: peak.map(|p| executed_gflops / p),
        c_step_ms,
        c_step_median_ms,
        c_step_backward_passes: r.backward_passes,
        c_step_iterations: r.iterations,
        c_step_converged: r.converged,
        c_step_kl: r.kl,
        epsilon,
        speedup_backward_vs_numpy: NUMPY_BACKWARD_MS / backward_ms,
        speedup_c_step_vs_numpy: NUMPY_C_STEP_MS / c_step_ms,
        speedup_c_step_per_pass_vs_numpy: numpy_per_pass / (c_step_ms / r.backward_passes as f64),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_benchmark_runs_and_reports_consistent_figures() {
        let config = CStepBenchConfig {
            dim_x: 8,
            dim_u: 3,
            horizon: 6,
            repeats: 1,
            ..Default::default()
        };
        let r = run(&config);
        assert!(r.backward_ms > 0.0 && r.c_step_ms > 0.0);
        assert!(r.c_step_backward_passes >= r.c_step_iterations && r.c_step_iterations >= 1);
        assert!((r.backward_mflop * 1e6 - backward_flops(6, 8, 3)).abs() < 1e-6);
        assert!((r.speedup_backward_vs_numpy * r.backward_ms - NUMPY_BACKWARD_MS).abs() < 1e-9);
        let json = serde_json::to_value(&r).unwrap();
        assert!(json.get("backward_gflops").is_some());
    }

    #[test]
    fn synthetic_dynamics_are_stable_and_seeded() {
        let config = CStepBenchConfig {
            dim_x: 12,
            dim_u: 4,
            horizon: 3,
            ..Default::default()
        };
        let (a, d, _) = synthetic_problem(&config);
        let (b, e, _) = synthetic_problem(&config);
        assert_eq!(a.gain, b.gain);
        assert_eq!(d.fm, e.fm);
        // Stable: F_x¹⁰⁰ has decayed (spectral radius ≈ 0.95).
        let fx = d.fm[0].as_ref().submatrix(0, 0, 12, 12).to_owned();
        let mut p = Mat::<f64>::identity(12, 12);
        for _ in 0..100 {
            p = &fx * &p;
        }
        assert!(p.norm_max() < 0.1, "‖F_x¹⁰⁰‖ = {}", p.norm_max());
    }
}
