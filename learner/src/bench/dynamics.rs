//! Benchmark of the dynamics numerics (Algorithm 1, line 3): the GMM prior update and the
//! per-condition dynamics fits, on synthetic samples of a random stable linear system, with speed-up
//! ratios against reference figures for the same math in numpy + OpenBLAS on one core
//! ([`REFERENCE_GMM_UPDATE_PER_CONDITION_S`], [`REFERENCE_DYNAMICS_FIT_PER_CONDITION_S`]).

use crate::dynamics::{
    ConditionSamples, DynamicsPrior, DynamicsPriorConfig, LinearDynamics, SampleWindow,
    fit_dynamics, fit_dynamics_conditions,
};
use crate::gmm::EmReport;
use faer::{Col, ColRef, Mat, MatRef};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Reference: one GMM prior update for one condition (numpy + OpenBLAS, one core), in s.
pub const REFERENCE_GMM_UPDATE_PER_CONDITION_S: f64 = 0.36;
/// Reference: one dynamics fit for one condition (numpy + OpenBLAS, one core), in s.
pub const REFERENCE_DYNAMICS_FIT_PER_CONDITION_S: f64 = 0.75;
/// Ridge on the [x; u] block (the reference examples' `regularization`).
pub const REGULARISATION: f64 = 1e-6;

/// x_{t+1} = A x_t + B u_t + c + noise_sd·ε, with A = 0.8·I + 0.05·G/√dX (spectral radius ≈ 0.85).
#[derive(Clone, Debug)]
pub struct SyntheticLinearSystem {
    pub a: Mat<f64>,
    pub b: Mat<f64>,
    pub c: Col<f64>,
    pub noise_sd: f64,
}

fn randn(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

impl SyntheticLinearSystem {
    pub fn random(dim_x: usize, dim_u: usize, noise_sd: f64, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (sx, su) = (0.05 / (dim_x as f64).sqrt(), 0.5 / (dim_u as f64).sqrt());
        let a = Mat::from_fn(dim_x, dim_x, |i, j| {
            (if i == j { 0.8 } else { 0.0 }) + sx * randn(&mut rng)
        });
        let b = Mat::from_fn(dim_x, dim_u, |_, _| su * randn(&mut rng));
        let c = Col::from_fn(dim_x, |_| 0.1 * randn(&mut rng));
        Self { a, b, c, noise_sd }
    }

    /// F = [A B] (dX × (dX+dU)).
    pub fn fm(&self) -> Mat<f64> {
        let (dx, du) = (self.a.nrows(), self.b.ncols());
        Mat::from_fn(dx, dx + du, |i, j| {
            if j < dx {
                self.a[(i, j)]
            } else {
                self.b[(i, j - dx)]
            }
        })
    }

    /// One trajectory (x: T × dX, u: T × dU) from `x0` with actions u_t ~ N(0, action_sd²·I).
    pub fn rollout(
        &self,
        x0: ColRef<'_, f64>,
        horizon: usize,
        action_sd: f64,
        rng: &mut ChaCha8Rng,
    ) -> (Mat<f64>, Mat<f64>) {
        let (dx, du) = (self.a.nrows(), self.b.ncols());
        let u = Mat::from_fn(horizon, du, |_, _| action_sd * randn(rng));
        let mut x = Mat::zeros(horizon, dx);
        x.row_mut(0).copy_from(x0.transpose());
        for t in 1..horizon {
            for i in 0..dx {
                let ax: f64 = (0..dx).map(|j| self.a[(i, j)] * x[(t - 1, j)]).sum();
                let bu: f64 = (0..du).map(|j| self.b[(i, j)] * u[(t - 1, j)]).sum();
                x[(t, i)] = ax + bu + self.c[i] + self.noise_sd * randn(rng);
            }
        }
        (x, u)
    }

    /// `samples` trajectories per condition; condition m starts near its own x0 ~ N(0, I)
    /// (per-sample spread `x0_sd`).
    pub fn sample_conditions(
        &self,
        conditions: usize,
        samples: usize,
        horizon: usize,
        x0_sd: f64,
        seed: u64,
    ) -> Vec<Vec<(Mat<f64>, Mat<f64>)>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let dx = self.a.nrows();
        (0..conditions)
            .map(|_| {
                let centre = Col::<f64>::from_fn(dx, |_| randn(&mut rng));
                (0..samples)
                    .map(|_| {
                        let x0 = Col::<f64>::from_fn(dx, |i| centre[i] + x0_sd * randn(&mut rng));
                        self.rollout(x0.as_ref(), horizon, 1.0, &mut rng)
                    })
                    .collect()
            })
            .collect()
    }
}

/// Mean over t in 0..T−1 of ‖F_t − F‖_F / ‖F‖_F.
pub fn relative_fm_error(fit: &LinearDynamics, fm: MatRef<'_, f64>) -> f64 {
    let steps = fit.fm.len() - 1;
    let e: f64 = fit.fm[..steps]
        .iter()
        .map(|f| (f - fm).norm_l2() / fm.norm_l2())
        .sum();
    e / steps as f64
}

/// Sizes of the benchmark (defaults: the TT-4's dX = 96, dU = 24, T = 50; six conditions of 15
/// samples).
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct DynamicsBenchConfig {
    pub dim_x: usize,
    pub dim_u: usize,
    pub horizon: usize,
    pub conditions: usize,
    pub samples_per_condition: usize,
    /// Each figure is the minimum over this many runs.
    pub repeats: usize,
    pub seed: u64,
}

impl Default for DynamicsBenchConfig {
    fn default() -> Self {
        Self {
            dim_x: 96,
            dim_u: 24,
            horizon: 50,
            conditions: 6,
            samples_per_condition: 15,
            repeats: 3,
            seed: 0,
        }
    }
}

/// Wall times (s, minimum over the repeats), the process CPU time of the same runs (s, all
/// threads, from /proc/self/stat: 10 ms resolution; robust to other load on a shared machine) and
/// the reference ratios (reference wall time / ours; > 1 means faster).
#[derive(Clone, Debug, Serialize)]
pub struct DynamicsBenchReport {
    pub config: DynamicsBenchConfig,
    pub rayon_threads: usize,
    /// Rows [x_t, u_t, x_{t+1}] and their dimension in the warm all-conditions GMM.
    pub gmm_points: usize,
    pub gmm_dim: usize,
    pub gmm_clusters: usize,
    /// First update of a fresh prior on all conditions' samples (initialisation + EM).
    pub gmm_update_all_cold_s: f64,
    pub gmm_update_all_cold_cpu_s: f64,
    pub gmm_update_all_cold_em: EmReport,
    /// The next update with a new batch of samples of all conditions (warm start).
    pub gmm_update_all_warm_s: f64,
    pub gmm_update_all_warm_cpu_s: f64,
    pub gmm_update_all_warm_em: EmReport,
    /// A fresh prior on one condition's samples: the reference's per-condition workload.
    pub gmm_update_one_condition_s: f64,
    pub gmm_update_one_condition_cpu_s: f64,
    pub gmm_update_one_condition_em: EmReport,
    /// Dynamics fits of all conditions (rayon over conditions) with the warm prior.
    pub dynamics_fit_all_s: f64,
    pub dynamics_fit_all_cpu_s: f64,
    /// One condition's dynamics fit, sequential on one thread.
    pub dynamics_fit_one_condition_s: f64,
    pub dynamics_fit_one_condition_cpu_s: f64,
    /// Sanity: mean relative error of F_t for condition 0.
    pub fm_relative_error: f64,
    pub reference_gmm_update_per_condition_s: f64,
    pub reference_dynamics_fit_per_condition_s: f64,
    /// conditions × reference / ours, for the all-conditions figures.
    pub speedup_gmm_all_cold: f64,
    pub speedup_gmm_all_warm: f64,
    pub speedup_gmm_one_condition: f64,
    pub speedup_dynamics_all: f64,
    pub speedup_dynamics_one_condition: f64,
}

/// User + system CPU time of this process (s), or NaN where /proc/self/stat is unavailable.
fn process_cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th, in
    // clock ticks (USER_HZ, 100 on Linux).
    let fields: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (ticks(11) + ticks(12)) / 100.0
}

/// Minimum wall and CPU time over `repeats` runs of `f`, with the last result.
fn time_min<R>(repeats: usize, mut f: impl FnMut() -> R) -> (f64, f64, R) {
    let (mut wall, mut cpu, mut out) = (f64::INFINITY, f64::INFINITY, None);
    for _ in 0..repeats.max(1) {
        let (start, cpu0) = (Instant::now(), process_cpu_s());
        out = Some(f());
        wall = wall.min(start.elapsed().as_secs_f64());
        // Whole ticks: round away the binary fractions of 0.01 s.
        cpu = cpu.min(((process_cpu_s() - cpu0) * 100.0).round() / 100.0);
    }
    (wall, cpu, out.expect("at least one run"))
}

/// Appends the (x, u) trajectories of each condition m = `batch[m]` to `window`.
pub(crate) fn extend_window(window: &mut SampleWindow, batch: &[Vec<(Mat<f64>, Mat<f64>)>]) {
    for (m, trajectories) in batch.iter().enumerate() {
        for (x, u) in trajectories {
            window.push(m, x.clone(), u.clone());
        }
    }
}

/// Runs the benchmark. Panics if a fit fails (synthetic data is always well-posed).
pub fn run(config: &DynamicsBenchConfig) -> DynamicsBenchReport {
    let c = *config;
    let sys = SyntheticLinearSystem::random(c.dim_x, c.dim_u, 0.01, c.seed);
    let gen_batch =
        |seed| sys.sample_conditions(c.conditions, c.samples_per_condition, c.horizon, 0.05, seed);
    let (first, second) = (gen_batch(c.seed + 1), gen_batch(c.seed + 2));
    let prior_cfg = DynamicsPriorConfig::default();
    let mut window = SampleWindow::new(c.conditions, prior_cfg.max_samples);
    extend_window(&mut window, &first);

    let (cold_s, cold_cpu, (cold_em, _)) = time_min(c.repeats, || {
        let mut prior = DynamicsPrior::new(prior_cfg, c.seed);
        (prior.update(&window).expect("cold GMM update"), prior)
    });
    let mut prior = DynamicsPrior::new(prior_cfg, c.seed);
    prior.update(&window).expect("cold GMM update");
    extend_window(&mut window, &second);
    let (warm_s, warm_cpu, (warm_em, prior)) = time_min(c.repeats, || {
        let mut p = prior.clone();
        (p.update(&window).expect("warm GMM update"), p)
    });
    let mut one = SampleWindow::new(1, prior_cfg.max_samples);
    extend_window(&mut one, &first[..1]);
    let (one_s, one_cpu, one_em) = time_min(c.repeats, || {
        let mut p = DynamicsPrior::new(prior_cfg, c.seed);
        p.update(&one).expect("one-condition GMM update")
    });

    let xs: Vec<Vec<MatRef<'_, f64>>> = second
        .iter()
        .map(|s| s.iter().map(|(x, _)| x.as_ref()).collect())
        .collect();
    let us: Vec<Vec<MatRef<'_, f64>>> = second
        .iter()
        .map(|s| s.iter().map(|(_, u)| u.as_ref()).collect())
        .collect();
    let conds: Vec<ConditionSamples<'_>> = xs
        .iter()
        .zip(&us)
        .map(|(x, u)| ConditionSamples { x, u })
        .collect();
    let (all_s, all_cpu, fits) = time_min(c.repeats, || {
        fit_dynamics_conditions(&conds, &prior, REGULARISATION).expect("dynamics fit")
    });
    let (fit_one_s, fit_one_cpu, _) = time_min(c.repeats, || {
        fit_dynamics(&xs[0], &us[0], &prior, 0, REGULARISATION).expect("dynamics fit")
    });

    let m = c.conditions as f64;
    let gmm = prior.gmm();
    DynamicsBenchReport {
        config: c,
        rayon_threads: rayon::current_num_threads(),
        gmm_points: (0..c.conditions).map(|m| window.count(m)).sum::<usize>() * (c.horizon - 1),
        gmm_dim: gmm.dim(),
        gmm_clusters: gmm.num_clusters(),
        gmm_update_all_cold_s: cold_s,
        gmm_update_all_cold_cpu_s: cold_cpu,
        gmm_update_all_cold_em: cold_em,
        gmm_update_all_warm_s: warm_s,
        gmm_update_all_warm_cpu_s: warm_cpu,
        gmm_update_all_warm_em: warm_em,
        gmm_update_one_condition_s: one_s,
        gmm_update_one_condition_cpu_s: one_cpu,
        gmm_update_one_condition_em: one_em,
        dynamics_fit_all_s: all_s,
        dynamics_fit_all_cpu_s: all_cpu,
        dynamics_fit_one_condition_s: fit_one_s,
        dynamics_fit_one_condition_cpu_s: fit_one_cpu,
        fm_relative_error: relative_fm_error(&fits[0], sys.fm().as_ref()),
        reference_gmm_update_per_condition_s: REFERENCE_GMM_UPDATE_PER_CONDITION_S,
        reference_dynamics_fit_per_condition_s: REFERENCE_DYNAMICS_FIT_PER_CONDITION_S,
        speedup_gmm_all_cold: m * REFERENCE_GMM_UPDATE_PER_CONDITION_S / cold_s,
        speedup_gmm_all_warm: m * REFERENCE_GMM_UPDATE_PER_CONDITION_S / warm_s,
        speedup_gmm_one_condition: REFERENCE_GMM_UPDATE_PER_CONDITION_S / one_s,
        speedup_dynamics_all: m * REFERENCE_DYNAMICS_FIT_PER_CONDITION_S / all_s,
        speedup_dynamics_one_condition: REFERENCE_DYNAMICS_FIT_PER_CONDITION_S / fit_one_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_benchmark_runs_and_fits_the_system() {
        let config = DynamicsBenchConfig {
            dim_x: 6,
            dim_u: 2,
            horizon: 8,
            conditions: 2,
            samples_per_condition: 12,
            repeats: 1,
            seed: 3,
        };
        let r = run(&config);
        assert_eq!((r.gmm_dim, r.gmm_points), (14, 2 * 20 * 7));
        assert!(r.fm_relative_error < 0.1, "F error {}", r.fm_relative_error);
        assert!(r.speedup_dynamics_all.is_finite() && r.gmm_update_all_warm_em.iterations > 0);
        assert!(
            r.dynamics_fit_all_cpu_s >= 0.0,
            "CPU time from /proc/self/stat"
        );
        serde_json::to_string(&r).expect("report serialises");
    }
}
