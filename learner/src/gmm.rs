//! Gaussian mixture model (GMM) fitted by expectation–maximisation, and the normal-inverse-Wishart
//! (NIW) prior it induces for a batch of points: the prior of the dynamics fit (Algorithm 1, line 3)
//! and of the policy linearisation (line 4).
//!
//! Follows `python/gps/utility/gmm.py` of cbfinn/gps (docs/algorithm.md, "GMM and NIW prior").
//! Quirk decisions:
//! - **Initialisation**: the reference gives every point a random label and divides each cluster's
//!   scatter by K instead of the cluster size (an empty cluster gives NaN). We seed the means by
//!   k-means++ (D² sampling, seeded ChaCha8), label each point by its nearest seed, and use the
//!   proper cluster covariance + 2e-6·I (an empty cluster starts from the global moments): EM then
//!   converges in fewer iterations and recovers separated clusters.
//! - **Convergence**: the reference test `|ll − prevll| < 1e-5·prevll` can never fire for a negative
//!   log-likelihood; we use `1e-5·|prevll|`. Kept: EM stops *before* the M-step when the
//!   log-likelihood decreases (only the jitter or round-off can cause that).
//! - **Reboot**: kept. A cluster whose mass drops below 1e-4/K gets uniform weights (the global
//!   moments) but keeps its tiny mass, so the reboot cannot make the next log-likelihood drop.
//! - **N for the prior**: the reference records N only at initialisation; we record it at every
//!   update, so `n0 = (N − 2 − D)/N` reflects the data the mixture was last fitted to. It is
//!   floored at 0: with N < D + 2 points the reference's negative n0 can make the posterior
//!   covariance of a small batch indefinite.
//! - **Moments**: Φ = Σ_k w_k (Σ_k + (μ_k − μ̄)(μ_k − μ̄)ᵀ), equal in exact arithmetic to the
//!   reference's `(μ_k − μ̄)μ_kᵀ` form, accumulated from second moments about the mixture mean.
//!   Clusters with mean responsibility below 1e-12 are skipped (a relative change below 1e-10),
//!   as are points with normalised weight below 1e-16 in a cluster's M-step scatter.
//!
//! Speed (same densities, different factorisations): a cluster's covariance is ZZᵀ + εI, with Z
//! its r weighted, centred points and ε the jitter, so for r < D/2 the E-step whitens by Woodbury
//! with an r × D matrix (one GEMM per block of points) instead of a D × D triangular solve; other
//! clusters keep a cached Cholesky factor (the reference refactors every cluster per E-step).
//! Rebooted clusters are identical, so they are fitted once and share their E-step densities.

mod cluster;
mod niw;

pub use niw::{GroupedInference, NiwPrior};

use cluster::{Cluster, Scratch, as_slice, as_slice_mut, log_obs};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{LltError, cholesky_in_place, cholesky_in_place_scratch};
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Col, ColRef, Mat, MatMut, MatRef, Par};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

/// EM iterations used by the dynamics and policy priors (the reference's default).
pub const EM_MAX_ITERATIONS: usize = 100;
const INIT_JITTER: f64 = 2e-6;
const M_STEP_JITTER: f64 = 1e-6;
const REBOOT_MASS_TIMES_K: f64 = 1e-4;
const CONVERGENCE_REL_TOL: f64 = 1e-5;

/// Failures of the GMM.
#[derive(Debug, thiserror::Error)]
pub enum GmmError {
    #[error("GMM update needs at least one point")]
    NoData,
    #[error("points have dimension {got}, the mixture has {expected}")]
    DimensionMismatch { expected: usize, got: usize },
    #[error("covariance of cluster {cluster} is not positive definite")]
    NotPositiveDefinite { cluster: usize },
    #[error("the mixture has not been fitted yet")]
    NotFitted,
}

/// What one [`Gmm::update`] did.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct EmReport {
    /// True when the clusters were (re)initialised rather than warm-started.
    pub initialised: bool,
    /// E-steps run (the last one may have stopped EM before its M-step).
    pub iterations: usize,
    /// Total log-likelihood (nats) of the data at the last E-step.
    pub log_likelihood: f64,
    pub converged: bool,
    /// Cluster reboots summed over the M-steps.
    pub reboots: usize,
}

/// A Gaussian mixture with a fixed number of clusters, seeded and warm-started.
#[derive(Clone, Debug)]
pub struct Gmm {
    k: usize,
    rng: ChaCha8Rng,
    clusters: Vec<Cluster>,
    /// Points in the last update (the reference's `self.N`).
    n_fit: usize,
    /// Mixture mean c, and column k = vec(Σ_k + (μ_k − c)(μ_k − c)ᵀ) (D² × K).
    centre: Col<f64>,
    second: Mat<f64>,
}

impl Gmm {
    /// An unfitted mixture of `k` clusters whose initialisation draws from ChaCha8(`seed`).
    pub fn new(k: usize, seed: u64) -> Self {
        assert!(k > 0, "a GMM needs at least one cluster");
        let rng = ChaCha8Rng::seed_from_u64(seed);
        let (centre, second) = (Col::zeros(0), Mat::zeros(0, 0));
        Self {
            k,
            rng,
            clusters: Vec::new(),
            n_fit: 0,
            centre,
            second,
        }
    }

    /// A fitted mixture from means (D each), covariances (D × D) and weights (normalised here), as
    /// if last fitted to `n_fit` points; the next update warm-starts from it.
    pub fn from_parts(
        means: &[Col<f64>],
        covs: &[Mat<f64>],
        weights: &[f64],
        n_fit: usize,
        seed: u64,
    ) -> Result<Self, GmmError> {
        let k = means.len();
        assert!(
            k > 0 && covs.len() == k && weights.len() == k,
            "one mean, cov, weight each"
        );
        let mut gmm = Self::new(k, seed);
        let total: f64 = weights.iter().sum();
        for (i, ((mean, cov), w)) in means.iter().zip(covs).zip(weights).enumerate() {
            let c = Cluster::dense(mean.clone(), cov.clone(), (w / total).ln(), i)?;
            gmm.clusters.push(c);
        }
        gmm.n_fit = n_fit;
        gmm.refresh_second_moments();
        Ok(gmm)
    }

    pub fn num_clusters(&self) -> usize {
        self.k
    }

    /// Changes the number of clusters; the next update re-initialises if it differs.
    pub fn set_num_clusters(&mut self, k: usize) {
        assert!(k > 0, "a GMM needs at least one cluster");
        if k != self.k {
            self.k = k;
            self.clusters.clear();
        }
    }

    pub fn is_fitted(&self) -> bool {
        !self.clusters.is_empty()
    }

    /// Dimension of the points, 0 before the first update.
    pub fn dim(&self) -> usize {
        self.clusters.first().map_or(0, |c| c.mean.nrows())
    }

    pub fn means(&self) -> impl Iterator<Item = ColRef<'_, f64>> {
        self.clusters.iter().map(|c| c.mean.as_ref())
    }

    pub fn covariances(&self) -> impl Iterator<Item = MatRef<'_, f64>> {
        self.clusters.iter().map(|c| c.cov.as_ref())
    }

    /// Mixing weights (sum to 1).
    pub fn weights(&self) -> Vec<f64> {
        self.clusters.iter().map(|c| c.log_mass.exp()).collect()
    }

    /// Runs up to `max_iters` EM iterations on `data` (rows = points), warm-starting from the
    /// current clusters when they exist and have the same dimension. Runs in parallel (rayon).
    pub fn update(
        &mut self,
        data: MatRef<'_, f64>,
        max_iters: usize,
    ) -> Result<EmReport, GmmError> {
        let n = data.nrows();
        if n == 0 {
            return Err(GmmError::NoData);
        }
        let xt = data.transpose().to_owned();
        let initialised = !self.is_fitted() || self.dim() != data.ncols();
        if initialised {
            self.initialise(&xt)?;
        }
        self.n_fit = n;
        let (mut logobs, mut row_lse) = (Mat::<f64>::zeros(n, self.k), vec![0.0; n]);
        let mut report = EmReport {
            initialised,
            iterations: 0,
            log_likelihood: f64::NEG_INFINITY,
            converged: false,
            reboots: 0,
        };
        for _ in 0..max_iters {
            log_obs(&self.clusters, &xt, logobs.as_mut(), true);
            let (prev_ll, ll) = (
                report.log_likelihood,
                row_log_sum_exp(logobs.as_ref(), &mut row_lse),
            );
            report.iterations += 1;
            report.log_likelihood = ll;
            if ll < prev_ll {
                break;
            }
            if (ll - prev_ll).abs() < CONVERGENCE_REL_TOL * prev_ll.abs() {
                report.converged = true;
                break;
            }
            report.reboots += self.m_step(&xt, logobs.as_mut(), &row_lse)?;
        }
        self.refresh_second_moments();
        Ok(report)
    }

    fn refresh_second_moments(&mut self) {
        let (d, w) = (self.dim(), self.weights());
        self.centre = Col::zeros(d);
        for (c, wk) in self.clusters.iter().zip(&w) {
            self.centre += faer::Scale(*wk) * &c.mean;
        }
        self.second = Mat::zeros(d * d, self.k);
        for (k, c) in self.clusters.iter().enumerate() {
            let s = self.second.col_as_slice_mut(k);
            for j in 0..d {
                let dj = c.mean[j] - self.centre[j];
                for i in 0..d {
                    s[i + j * d] = c.cov[(i, j)] + (c.mean[i] - self.centre[i]) * dj;
                }
            }
        }
    }

    /// k-means++ seeds, nearest-seed labels, then the labelled clusters' moments.
    fn initialise(&mut self, xt: &Mat<f64>) -> Result<(), GmmError> {
        let (d, n) = (xt.nrows(), xt.ncols());
        let sq = |a: usize, b: usize| squared_distance(xt.col_as_slice(a), xt.col_as_slice(b));
        let first = self.rng.random_range(0..n);
        let mut dist: Vec<f64> = (0..n).map(|j| sq(j, first)).collect();
        let mut label = vec![0usize; n];
        for s in 1..self.k {
            let total: f64 = dist.iter().sum();
            let mut r = self.rng.random::<f64>() * total;
            let next = if total > 0.0 {
                let pick = dist.iter().position(|&dj| {
                    r -= dj;
                    r < 0.0
                });
                pick.unwrap_or(n - 1)
            } else {
                self.rng.random_range(0..n)
            };
            for j in 0..n {
                let dj = sq(j, next);
                if dj < dist[j] {
                    (dist[j], label[j]) = (dj, s);
                }
            }
        }
        let mut scratch = Scratch::new(d, n);
        self.clusters.clear();
        for k in 0..self.k {
            let count = label.iter().filter(|&&l| l == k).count();
            // An empty cluster (only with duplicate points) starts from the global moments.
            let w: Vec<f64> = match count {
                0 => vec![1.0 / n as f64; n],
                _ => label
                    .iter()
                    .map(|&l| f64::from(l == k) / count as f64)
                    .collect(),
            };
            let mut c = Cluster::empty(d, -(self.k as f64).ln());
            c.fit(xt, &w, INIT_JITTER, &mut scratch)
                .map_err(|_| GmmError::NotPositiveDefinite { cluster: k })?;
            self.clusters.push(c);
        }
        Ok(())
    }

    /// Turns `logobs` into column-normalised weights in place, then refits every cluster in
    /// parallel. Returns the number of rebooted clusters.
    fn m_step(
        &mut self,
        xt: &Mat<f64>,
        mut logobs: MatMut<'_, f64>,
        row_lse: &[f64],
    ) -> Result<usize, GmmError> {
        let (n, k) = (logobs.nrows(), self.k);
        let mut col_lse = vec![0.0; k];
        for (kk, lse) in col_lse.iter_mut().enumerate() {
            let col = as_slice_mut(logobs.rb_mut().col_mut(kk));
            col.iter_mut().zip(row_lse).for_each(|(v, r)| *v -= r);
            *lse = log_sum_exp(col);
        }
        let total = log_sum_exp(&col_lse);
        let mut rebooted = vec![false; k];
        for (kk, (c, lse)) in self.clusters.iter_mut().zip(&col_lse).enumerate() {
            c.log_mass = lse - total;
            let col = as_slice_mut(logobs.rb_mut().col_mut(kk));
            rebooted[kk] = c.log_mass.exp() < REBOOT_MASS_TIMES_K / k as f64;
            col.iter_mut().for_each(|v| *v = (*v - lse).exp());
        }
        let (d, w) = (xt.nrows(), logobs.rb());
        let not_pd = |kk| move |_| GmmError::NotPositiveDefinite { cluster: kk };
        let clusters = self
            .clusters
            .par_iter_mut()
            .zip(w.par_col_iter())
            .enumerate();
        clusters
            .filter(|(kk, _)| !rebooted[*kk])
            .try_for_each_init(
                || Scratch::new(d, n),
                |s, (kk, (c, wk))| {
                    c.fit(xt, as_slice(wk), M_STEP_JITTER, s)
                        .map_err(not_pd(kk))
                },
            )?;
        // Uniform weights give every rebooted cluster the same (global) moments: fit them once.
        let Some(first) = rebooted.iter().position(|&r| r) else {
            return Ok(0);
        };
        let mut global = Cluster::empty(d, 0.0);
        global
            .fit(
                xt,
                &vec![1.0 / n as f64; n],
                M_STEP_JITTER,
                &mut Scratch::new(d, n),
            )
            .map_err(not_pd(first))?;
        for (kk, c) in self
            .clusters
            .iter_mut()
            .enumerate()
            .filter(|(kk, _)| rebooted[*kk])
        {
            let same_as = (kk != first).then_some(first);
            *c = Cluster {
                log_mass: c.log_mass,
                same_as,
                ..global.clone()
            };
        }
        Ok(rebooted.iter().filter(|&&r| r).count())
    }
}

/// Per-row log-sum-exp of `logobs` into `out`; returns their sum (the log-likelihood).
fn row_log_sum_exp(logobs: MatRef<'_, f64>, out: &mut [f64]) -> f64 {
    let mut row = vec![0.0; logobs.ncols()];
    for (i, o) in out.iter_mut().enumerate() {
        row.iter_mut()
            .enumerate()
            .for_each(|(k, v)| *v = logobs[(i, k)]);
        *o = log_sum_exp(&row);
    }
    out.iter().sum()
}

/// Max-shifted log Σ exp(v); a max of −∞ is replaced by 0 (so all −∞ gives −∞, not NaN).
pub fn log_sum_exp(v: &[f64]) -> f64 {
    let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let shift = if max == f64::NEG_INFINITY { 0.0 } else { max };
    shift + v.iter().map(|x| (x - shift).exp()).sum::<f64>().ln()
}

/// Σ (a_i − b_i)², with eight partial sums so that it vectorises.
fn squared_distance(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| (x - y) * (x - y))
        .sum();
    for (xa, xb) in ca.zip(cb) {
        for ((s, x), y) in acc.iter_mut().zip(xa).zip(xb) {
            *s += (x - y) * (x - y);
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// A ← (A + Aᵀ)/2.
pub fn symmetrise(mut a: MatMut<'_, f64>) {
    for j in 0..a.ncols() {
        for i in 0..j {
            let v = 0.5 * (a[(i, j)] + a[(j, i)]);
            (a[(i, j)], a[(j, i)]) = (v, v);
        }
    }
}

/// In-place lower Cholesky factor (the strict upper triangle is left as it was).
pub fn cholesky_lower_in_place(a: MatMut<'_, f64>) -> Result<(), LltError> {
    let req = cholesky_in_place_scratch::<f64>(a.nrows(), Par::Seq, Default::default());
    let mut buf = MemBuffer::new(req);
    let stack = MemStack::new(&mut buf);
    cholesky_in_place(a, Default::default(), Par::Seq, stack, Default::default()).map(|_| ())
}

#[cfg(test)]
mod tests;
