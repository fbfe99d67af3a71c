//! Gaussian mixture model (GMM) fitted by expectation–maximisation, and the normal-inverse-Wishart
//! (NIW) prior it induces for a batch of points: the prior of the dynamics fit (Algorithm 1, line 3)
//! and of the policy linearisation (line 4).
//!
//! Follows `python/gps/utility/gmm.py` of cbfinn/gps (gps-math.md §3c). Quirk decisions:
//! - **Initialisation**: the reference gives every point a random label and divides each cluster's
//!   scatter by K instead of the cluster size (an empty cluster gives NaN). We seed the means by
//!   k-means++ (D² sampling, seeded ChaCha8), assign each point to its nearest seed, and use the
//!   proper cluster covariance + 2e-6·I; an empty cluster starts from the global moments. Better
//!   separated starting points make EM converge in fewer iterations and recover separated clusters.
//! - **Convergence**: the reference test `|ll − prevll| < 1e-5·prevll` can never fire for a negative
//!   log-likelihood; we use `|ll − prevll| < 1e-5·|prevll|`. Kept: EM stops *before* the M-step
//!   when the log-likelihood decreases (only the jitter or round-off can cause that).
//! - **Reboot**: kept as in the reference. A cluster whose mass drops below 1e-4/K gets uniform
//!   weights (the global moments) but keeps its tiny mass, so the reboot cannot make the next
//!   log-likelihood drop and stop EM.
//! - **N for the prior**: the reference records N only at initialisation; we record it at every
//!   update, so `n0 = (N − 2 − D)/N` reflects the data the mixture was last fitted to.
//! - **Moments**: Φ = Σ_k w_k (Σ_k + (μ_k − μ̄)(μ_k − μ̄)ᵀ) in the symmetric form (equal in exact
//!   arithmetic to the reference's `(μ_k − μ̄)μ_kᵀ`). Clusters with mean responsibility below
//!   1e-12 are skipped (a relative change below 1e-10), which saves reading K covariances.
//!   Points whose normalised weight for a cluster is below 1e-16 are skipped in its M-step scatter.
//! - **Caching**: each cluster keeps its Cholesky factor and log-determinant, so inference does not
//!   refactor K covariances per call as the reference does.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{LltError, cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::matmul::triangular::{self as tri, BlockStructure};
use faer::linalg::triangular_solve::solve_lower_triangular_in_place;
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Accum, Col, ColRef, Mat, MatMut, MatRef, Par};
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
const MOMENT_WEIGHT_FLOOR: f64 = 1e-12;
const SCATTER_WEIGHT_FLOOR: f64 = 1e-16;
/// Points per block in the E- and M-steps: keeps the D × block scratch in cache.
const BLOCK: usize = 256;
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Normal-inverse-Wishart prior (μ0, Φ, m, n0) on the Gaussian of a batch of points.
#[derive(Clone, Debug)]
pub struct NiwPrior {
    pub mu0: Col<f64>,
    pub phi: Mat<f64>,
    pub m: f64,
    pub n0: f64,
}

impl NiwPrior {
    /// An all-zero prior of dimension `dim` (a buffer for [`Gmm::niw_from_weights`]).
    pub fn zeros(dim: usize) -> Self {
        Self {
            mu0: Col::zeros(dim),
            phi: Mat::zeros(dim, dim),
            m: 0.0,
            n0: 0.0,
        }
    }
}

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

#[derive(Clone, Debug)]
struct Cluster {
    mean: Col<f64>,
    cov: Mat<f64>,
    /// Lower Cholesky factor of `cov`.
    chol: Mat<f64>,
    /// Σ log diag(chol) = ½ log det cov.
    half_log_det: f64,
    log_mass: f64,
}

/// A Gaussian mixture with a fixed number of clusters, seeded and warm-started.
#[derive(Clone, Debug)]
pub struct Gmm {
    k: usize,
    rng: ChaCha8Rng,
    clusters: Vec<Cluster>,
    /// Points in the last update (the reference's `self.N`).
    n_fit: usize,
}

impl Gmm {
    /// An unfitted mixture of `k` clusters whose initialisation draws from ChaCha8(`seed`).
    pub fn new(k: usize, seed: u64) -> Self {
        assert!(k > 0, "a GMM needs at least one cluster");
        Self {
            k,
            rng: ChaCha8Rng::seed_from_u64(seed),
            clusters: Vec::new(),
            n_fit: 0,
        }
    }

    /// A fitted mixture from given means (D each), covariances (D × D) and weights (normalised
    /// here), as if last fitted to `n_fit` points; the next update warm-starts from it.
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
            "one mean, cov and weight each"
        );
        let total: f64 = weights.iter().sum();
        let mut clusters = Vec::with_capacity(k);
        for (i, ((mean, cov), w)) in means.iter().zip(covs).zip(weights).enumerate() {
            let mut c = Cluster {
                mean: mean.clone(),
                cov: cov.clone(),
                chol: Mat::zeros(0, 0),
                half_log_det: 0.0,
                log_mass: (w / total).ln(),
            };
            c.refactor()
                .map_err(|_| GmmError::NotPositiveDefinite { cluster: i })?;
            clusters.push(c);
        }
        Ok(Self {
            k,
            rng: ChaCha8Rng::seed_from_u64(seed),
            clusters,
            n_fit,
        })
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
    /// current clusters when they exist and have the same dimension. Clusters run in parallel.
    pub fn update(
        &mut self,
        data: MatRef<'_, f64>,
        max_iters: usize,
    ) -> Result<EmReport, GmmError> {
        let (n, d) = (data.nrows(), data.ncols());
        if n == 0 {
            return Err(GmmError::NoData);
        }
        let xt = data.transpose().to_owned();
        let initialised = !self.is_fitted() || self.dim() != d;
        if initialised {
            self.initialise(&xt)?;
        }
        self.n_fit = n;
        let mut logobs = Mat::<f64>::zeros(n, self.k);
        let mut row_lse = vec![0.0; n];
        let mut report = EmReport {
            initialised,
            iterations: 0,
            log_likelihood: f64::NEG_INFINITY,
            converged: false,
            reboots: 0,
        };
        let mut prev_ll = f64::NEG_INFINITY;
        for _ in 0..max_iters {
            log_obs(&self.clusters, &xt, logobs.as_mut(), true);
            let ll = row_log_sum_exp(logobs.as_ref(), &mut row_lse);
            report.iterations += 1;
            report.log_likelihood = ll;
            if ll < prev_ll {
                break;
            }
            if (ll - prev_ll).abs() < CONVERGENCE_REL_TOL * prev_ll.abs() {
                report.converged = true;
                break;
            }
            prev_ll = ll;
            report.reboots += self.m_step(&xt, logobs.as_mut(), &row_lse)?;
        }
        Ok(report)
    }

    /// The NIW prior for the batch `pts` (rows = points): the mixture's moments weighted by the
    /// mean posterior responsibilities of the points, with m = 1 and n0 = (N − 2 − D)/N.
    pub fn inference(&self, pts: MatRef<'_, f64>) -> Result<NiwPrior, GmmError> {
        let w = self.mean_responsibilities(pts, pts.nrows())?;
        let mut prior = NiwPrior::zeros(self.dim());
        self.niw_from_weights(w.col(0), &mut prior);
        Ok(prior)
    }

    /// Mean posterior responsibilities (K × G) of consecutive groups of `group_len` rows of `pts`:
    /// one batched, sequential E-step for G inferences (e.g. one group per time step).
    pub fn mean_responsibilities(
        &self,
        pts: MatRef<'_, f64>,
        group_len: usize,
    ) -> Result<Mat<f64>, GmmError> {
        if !self.is_fitted() {
            return Err(GmmError::NotFitted);
        }
        if pts.ncols() != self.dim() {
            return Err(GmmError::DimensionMismatch {
                expected: self.dim(),
                got: pts.ncols(),
            });
        }
        let n = pts.nrows();
        assert!(
            group_len > 0 && n % group_len == 0,
            "rows must split into whole groups"
        );
        let xt = pts.transpose().to_owned();
        let mut logobs = Mat::<f64>::zeros(n, self.k);
        log_obs(&self.clusters, &xt, logobs.as_mut(), false);
        let mut row_lse = vec![0.0; n];
        row_log_sum_exp(logobs.as_ref(), &mut row_lse);
        let groups = n / group_len;
        let scale = 1.0 / group_len as f64;
        Ok(Mat::from_fn(self.k, groups, |k, g| {
            let rows = g * group_len..(g + 1) * group_len;
            rows.map(|i| (logobs[(i, k)] - row_lse[i]).exp())
                .sum::<f64>()
                * scale
        }))
    }

    /// Writes into `out` the NIW prior given cluster weights `w` (K, summing to 1).
    pub fn niw_from_weights(&self, w: ColRef<'_, f64>, out: &mut NiwPrior) {
        let d = self.dim();
        assert!(w.nrows() == self.k && out.mu0.nrows() == d && out.phi.nrows() == d);
        out.mu0.fill(0.0);
        for (c, &wk) in self.clusters.iter().zip(w.iter()) {
            for (m0, mi) in out.mu0.iter_mut().zip(c.mean.iter()) {
                *m0 += wk * mi;
            }
        }
        out.phi.fill(0.0);
        let mut dev = Col::<f64>::zeros(d);
        for (c, &wk) in self.clusters.iter().zip(w.iter()) {
            if wk < MOMENT_WEIGHT_FLOOR {
                continue;
            }
            for (di, (mi, m0)) in dev.iter_mut().zip(c.mean.iter().zip(out.mu0.iter())) {
                *di = mi - m0;
            }
            let (phi, cov) = (out.phi.as_mut(), c.cov.as_ref());
            faer::zip!(phi, cov).for_each(|faer::unzip!(p, s)| *p += wk * *s);
            faer::linalg::matmul::matmul(
                out.phi.as_mut(),
                Accum::Add,
                dev.as_mat(),
                dev.as_mat().transpose(),
                wk,
                Par::Seq,
            );
        }
        out.m = 1.0;
        let n = self.n_fit as f64;
        out.n0 = (n - 2.0 - d as f64) / n;
    }

    /// k-means++ seeds, nearest-seed labels, then the labelled clusters' moments.
    fn initialise(&mut self, xt: &Mat<f64>) -> Result<(), GmmError> {
        let (d, n) = (xt.nrows(), xt.ncols());
        let sq = |a: usize, b: usize| {
            let (a, b) = (xt.col_as_slice(a), xt.col_as_slice(b));
            a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>()
        };
        let mut seeds = vec![self.rng.random_range(0..n)];
        let mut dist: Vec<f64> = (0..n).map(|j| sq(j, seeds[0])).collect();
        let mut label = vec![0usize; n];
        while seeds.len() < self.k {
            let total: f64 = dist.iter().sum();
            let next = if total > 0.0 {
                let mut r = self.rng.random::<f64>() * total;
                dist.iter()
                    .position(|&dj| {
                        r -= dj;
                        r < 0.0
                    })
                    .unwrap_or(n - 1)
            } else {
                self.rng.random_range(0..n)
            };
            let s = seeds.len();
            seeds.push(next);
            for j in 0..n {
                let dj = sq(j, next);
                if dj < dist[j] {
                    dist[j] = dj;
                    label[j] = s;
                }
            }
        }
        let mut z = Mat::zeros(d, BLOCK.min(n));
        let (mut g_mean, mut g_cov) = (Col::zeros(d), Mat::zeros(d, d));
        weighted_moments_into(
            xt,
            &vec![1.0 / n as f64; n],
            &mut g_mean,
            &mut g_cov,
            &mut z,
        );
        self.clusters.clear();
        for k in 0..self.k {
            let count = label.iter().filter(|&&l| l == k).count();
            let (mut mean, mut cov) = (g_mean.clone(), g_cov.clone());
            if count > 0 {
                let w: Vec<f64> = label
                    .iter()
                    .map(|&l| if l == k { 1.0 / count as f64 } else { 0.0 })
                    .collect();
                weighted_moments_into(xt, &w, &mut mean, &mut cov, &mut z);
            }
            for i in 0..d {
                cov[(i, i)] += INIT_JITTER;
            }
            let mut c = Cluster {
                mean,
                cov,
                chol: Mat::zeros(0, 0),
                half_log_det: 0.0,
                log_mass: -(self.k as f64).ln(),
            };
            c.refactor()
                .map_err(|_| GmmError::NotPositiveDefinite { cluster: k })?;
            self.clusters.push(c);
        }
        Ok(())
    }

    /// Turns `logobs` into column-normalised weights in place, then refits every cluster.
    /// Returns the number of rebooted clusters.
    fn m_step(
        &mut self,
        xt: &Mat<f64>,
        mut logobs: MatMut<'_, f64>,
        row_lse: &[f64],
    ) -> Result<usize, GmmError> {
        let (n, k) = (logobs.nrows(), self.k);
        let mut col_lse = vec![0.0; k];
        for (kk, lse) in col_lse.iter_mut().enumerate() {
            let col = logobs
                .rb_mut()
                .col_mut(kk)
                .try_as_col_major_mut()
                .expect("owned column");
            let col = col.as_slice_mut();
            for (v, r) in col.iter_mut().zip(row_lse) {
                *v -= r;
            }
            *lse = log_sum_exp(col);
        }
        let total = log_sum_exp(&col_lse);
        let mut reboots = 0;
        for (kk, (c, lse)) in self.clusters.iter_mut().zip(&col_lse).enumerate() {
            c.log_mass = lse - total;
            let mut col = logobs.rb_mut().col_mut(kk);
            if c.log_mass.exp() < REBOOT_MASS_TIMES_K / k as f64 {
                col.fill(1.0 / n as f64);
                reboots += 1;
            } else {
                col.iter_mut().for_each(|v| *v = (*v - lse).exp());
            }
        }
        let w = logobs.rb();
        let d = xt.nrows();
        let block = BLOCK.min(n);
        self.clusters
            .par_iter_mut()
            .zip(w.par_col_iter())
            .enumerate()
            .try_for_each_init(
                || Mat::zeros(d, block),
                |z, (kk, (c, wk))| {
                    let wk = wk.try_as_col_major().expect("owned column").as_slice();
                    weighted_moments_into(xt, wk, &mut c.mean, &mut c.cov, z);
                    for i in 0..d {
                        c.cov[(i, i)] += M_STEP_JITTER;
                    }
                    c.refactor()
                        .map_err(|_| GmmError::NotPositiveDefinite { cluster: kk })
                },
            )?;
        Ok(reboots)
    }
}

impl Cluster {
    fn refactor(&mut self) -> Result<(), LltError> {
        if self.chol.nrows() != self.cov.nrows() {
            self.chol = Mat::zeros(self.cov.nrows(), self.cov.nrows());
        }
        self.chol.copy_from(&self.cov);
        cholesky_lower_in_place(self.chol.as_mut())?;
        self.half_log_det = (0..self.chol.nrows()).map(|i| self.chol[(i, i)].ln()).sum();
        Ok(())
    }

    /// log(mass · N(x_j; mean, cov)) for the columns `start..start + out.len()` of `xt`.
    fn log_density_into(
        &self,
        xt: &Mat<f64>,
        start: usize,
        scratch: &mut Mat<f64>,
        out: &mut [f64],
    ) {
        let (d, len) = (xt.nrows(), out.len());
        let c = -0.5 * d as f64 * LN_2PI - self.half_log_det + self.log_mass;
        let mean = self
            .mean
            .try_as_col_major()
            .expect("owned column")
            .as_slice();
        for j in 0..len {
            let x = xt.col_as_slice(start + j);
            for ((si, xi), mi) in scratch.col_as_slice_mut(j).iter_mut().zip(x).zip(mean) {
                *si = xi - mi;
            }
        }
        solve_lower_triangular_in_place(
            self.chol.as_ref(),
            scratch.as_mut().subcols_mut(0, len),
            Par::Seq,
        );
        for (j, o) in out.iter_mut().enumerate() {
            *o = c - 0.5 * sum_of_squares(scratch.col_as_slice(j));
        }
    }
}

/// Σ v_i², with eight partial sums so that it vectorises.
fn sum_of_squares(v: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let chunks = v.chunks_exact(8);
    let tail: f64 = chunks.remainder().iter().map(|x| x * x).sum();
    for ch in chunks {
        for (a, x) in acc.iter_mut().zip(ch) {
            *a += x * x;
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// log(mass_k · N(x_n | k)) into `logobs` (N × K). Blocks of points are the outer loop so that a
/// block stays in cache while every cluster visits it; blocks run in parallel when `parallel`.
fn log_obs(clusters: &[Cluster], xt: &Mat<f64>, logobs: MatMut<'_, f64>, parallel: bool) {
    let (d, n) = (xt.nrows(), xt.ncols());
    let block = BLOCK.min(n);
    let run = |scratch: &mut Mat<f64>, b: usize, mut out: MatMut<'_, f64>| {
        for (k, c) in clusters.iter().enumerate() {
            let col = out
                .rb_mut()
                .col_mut(k)
                .try_as_col_major_mut()
                .expect("contiguous column");
            c.log_density_into(xt, b * block, scratch, col.as_slice_mut());
        }
    };
    if parallel {
        logobs
            .par_row_chunks_mut(block)
            .enumerate()
            .for_each_init(|| Mat::zeros(d, block), |s, (b, out)| run(s, b, out));
    } else {
        let mut s = Mat::zeros(d, block);
        let mut logobs = logobs;
        for b in 0..n.div_ceil(block) {
            let len = block.min(n - b * block);
            run(&mut s, b, logobs.rb_mut().subrows_mut(b * block, len));
        }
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

/// Mean Σ w_j x_j and scatter Σ w_j (x_j − μ)(x_j − μ)ᵀ of the columns of `xt` (weights sum to 1;
/// weights below the floor are skipped) into `mean`, `cov`; `z` is a D × block scratch.
fn weighted_moments_into(
    xt: &Mat<f64>,
    w: &[f64],
    mean: &mut Col<f64>,
    cov: &mut Mat<f64>,
    z: &mut Mat<f64>,
) {
    let d = xt.nrows();
    if mean.nrows() != d {
        *mean = Col::zeros(d);
    }
    if cov.nrows() != d {
        *cov = Mat::zeros(d, d);
    }
    mean.fill(0.0);
    for (j, &wj) in w.iter().enumerate() {
        if wj > SCATTER_WEIGHT_FLOOR {
            for (m, x) in mean.iter_mut().zip(xt.col_as_slice(j)) {
                *m += wj * x;
            }
        }
    }
    cov.fill(0.0);
    let flush = |z: MatRef<'_, f64>, cov: &mut Mat<f64>| {
        tri::matmul(
            cov.as_mut(),
            BlockStructure::TriangularLower,
            Accum::Add,
            z,
            BlockStructure::Rectangular,
            z.transpose(),
            BlockStructure::Rectangular,
            1.0,
            Par::Seq,
        );
    };
    let mut len = 0;
    for (j, &wj) in w.iter().enumerate() {
        if wj <= SCATTER_WEIGHT_FLOOR {
            continue;
        }
        let s = wj.sqrt();
        let mean = mean.try_as_col_major().expect("owned column").as_slice();
        for ((zi, xi), mi) in z
            .col_as_slice_mut(len)
            .iter_mut()
            .zip(xt.col_as_slice(j))
            .zip(mean)
        {
            *zi = s * (xi - mi);
        }
        len += 1;
        if len == z.ncols() {
            flush(z.as_ref(), cov);
            len = 0;
        }
    }
    if len > 0 {
        flush(z.as_ref().subcols(0, len), cov);
    }
    symmetrise_from_lower(cov.as_mut());
}

/// Copies the strict lower triangle onto the upper one.
pub fn symmetrise_from_lower(mut a: MatMut<'_, f64>) {
    for j in 0..a.ncols() {
        for i in 0..j {
            a[(i, j)] = a[(j, i)];
        }
    }
}

/// A ← (A + Aᵀ)/2.
pub fn symmetrise(mut a: MatMut<'_, f64>) {
    for j in 0..a.ncols() {
        for i in 0..j {
            let v = 0.5 * (a[(i, j)] + a[(j, i)]);
            a[(i, j)] = v;
            a[(j, i)] = v;
        }
    }
}

/// In-place lower Cholesky factor (the strict upper triangle is left as it was).
pub fn cholesky_lower_in_place(a: MatMut<'_, f64>) -> Result<(), LltError> {
    let req = cholesky_in_place_scratch::<f64>(a.nrows(), Par::Seq, Default::default());
    let mut buf = MemBuffer::new(req);
    cholesky_in_place(
        a,
        Default::default(),
        Par::Seq,
        MemStack::new(&mut buf),
        Default::default(),
    )
    .map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, StandardNormal};

    /// Rows drawn from N(mean_c, diag(sd_c²)), `counts[c]` rows per cluster.
    fn sample_clusters(means: &[[f64; 3]], sds: &[f64], counts: &[usize], seed: u64) -> Mat<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n: usize = counts.iter().sum();
        let mut data = Mat::zeros(n, 3);
        let mut row = 0;
        for (c, &count) in counts.iter().enumerate() {
            for _ in 0..count {
                for j in 0..3 {
                    let e: f64 = StandardNormal.sample(&mut rng);
                    data[(row, j)] = means[c][j] + sds[c] * e;
                }
                row += 1;
            }
        }
        data
    }

    const MEANS: [[f64; 3]; 3] = [[0.0, 0.0, 0.0], [8.0, 0.0, 2.0], [0.0, -9.0, 5.0]];
    const SDS: [f64; 3] = [1.0, 0.5, 0.8];
    const COUNTS: [usize; 3] = [1000, 600, 400];

    fn fitted() -> Gmm {
        let data = sample_clusters(&MEANS, &SDS, &COUNTS, 7);
        let mut gmm = Gmm::new(3, 11);
        let report = gmm.update(data.as_ref(), EM_MAX_ITERATIONS).unwrap();
        assert!(report.initialised && report.log_likelihood.is_finite());
        gmm
    }

    /// Index of the fitted cluster nearest to `mean`.
    fn nearest(gmm: &Gmm, mean: &[f64]) -> usize {
        let dist = |m: ColRef<'_, f64>| {
            (0..m.nrows())
                .map(|j| (m[j] - mean[j]).powi(2))
                .sum::<f64>()
        };
        let d: Vec<f64> = gmm.means().map(dist).collect();
        (0..d.len()).min_by(|&a, &b| d[a].total_cmp(&d[b])).unwrap()
    }

    #[test]
    fn recovers_means_weights_and_covariances_of_separated_clusters() {
        let gmm = fitted();
        let (means, covs, weights): (Vec<_>, Vec<_>, _) = (
            gmm.means().collect(),
            gmm.covariances().collect(),
            gmm.weights(),
        );
        let mut seen = [false; 3];
        for c in 0..3 {
            let k = nearest(&gmm, &MEANS[c]);
            assert!(!seen[k], "two true clusters share fitted cluster {k}");
            seen[k] = true;
            for j in 0..3 {
                assert!(
                    (means[k][j] - MEANS[c][j]).abs() < 0.15,
                    "mean {c},{j}: {}",
                    means[k][j]
                );
                let var = covs[k][(j, j)];
                assert!(
                    (var / (SDS[c] * SDS[c]) - 1.0).abs() < 0.2,
                    "var {c},{j}: {var}"
                );
            }
            assert!(
                (weights[k] - COUNTS[c] as f64 / 2000.0).abs() < 0.01,
                "weight {c}"
            );
        }
    }

    #[test]
    fn inference_on_one_cluster_returns_its_moments() {
        let gmm = fitted();
        let k = nearest(&gmm, &MEANS[2]);
        let pts = sample_clusters(&MEANS[2..], &SDS[2..], &[40], 99);
        let prior = gmm.inference(pts.as_ref()).unwrap();
        let (mean, cov) = (
            gmm.means().nth(k).unwrap(),
            gmm.covariances().nth(k).unwrap(),
        );
        assert!((&prior.mu0 - mean).norm_max() < 1e-8);
        assert!((&prior.phi - cov).norm_max() < 1e-8);
        assert_eq!(prior.m, 1.0);
        assert!((prior.n0 - (2000.0 - 2.0 - 3.0) / 2000.0).abs() < 1e-15);
    }

    #[test]
    fn inference_mixes_moments_by_responsibility() {
        // Two 1-D clusters; the query points sit one at each centre, so w = (½, ½).
        let means = [Col::from_fn(1, |_| -5.0), Col::from_fn(1, |_| 5.0)];
        let covs = [
            Mat::from_fn(1, 1, |_, _| 1.0),
            Mat::from_fn(1, 1, |_, _| 4.0),
        ];
        let gmm = Gmm::from_parts(&means, &covs, &[0.5, 0.5], 10, 0).unwrap();
        let prior = gmm
            .inference(Mat::from_fn(2, 1, |i, _| [-5.0, 5.0][i]).as_ref())
            .unwrap();
        // Responsibilities at the centres are not exactly one-hot: compute them by hand.
        let r = |x: f64| {
            let a = 0.5 * (-(x + 5.0f64).powi(2) / 2.0).exp() / (2.0 * std::f64::consts::PI).sqrt();
            let b = 0.5 * (-(x - 5.0f64).powi(2) / 8.0).exp() / (8.0 * std::f64::consts::PI).sqrt();
            a / (a + b)
        };
        let w0 = 0.5 * (r(-5.0) + r(5.0));
        let mu = -5.0 * w0 + 5.0 * (1.0 - w0);
        let phi = w0 * (1.0 + (-5.0 - mu).powi(2)) + (1.0 - w0) * (4.0 + (5.0 - mu).powi(2));
        assert!((prior.mu0[0] - mu).abs() < 1e-12 && (prior.phi[(0, 0)] - phi).abs() < 1e-12);
        assert!((prior.n0 - 7.0 / 10.0).abs() < 1e-15);
    }

    #[test]
    fn one_em_step_matches_hand_computation() {
        let means = [Col::from_fn(1, |_| 0.0), Col::from_fn(1, |_| 10.0)];
        let covs = [
            Mat::from_fn(1, 1, |_, _| 1.0),
            Mat::from_fn(1, 1, |_, _| 1.0),
        ];
        let mut gmm = Gmm::from_parts(&means, &covs, &[0.5, 0.5], 4, 0).unwrap();
        let xs = [-1.0, 1.0, 9.0, 12.0];
        let data = Mat::from_fn(4, 1, |i, _| xs[i]);
        let report = gmm.update(data.as_ref(), 1).unwrap();
        let pdf =
            |x: f64, m: f64| (-(x - m) * (x - m) / 2.0).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let ll: f64 = xs
            .iter()
            .map(|&x| (0.5 * pdf(x, 0.0) + 0.5 * pdf(x, 10.0)).ln())
            .sum();
        assert!(!report.initialised && report.iterations == 1);
        assert!((report.log_likelihood - ll).abs() < 1e-10);
        // M-step with responsibilities r_n = P(cluster 0 | x_n).
        let r: Vec<f64> = xs
            .iter()
            .map(|&x| pdf(x, 0.0) / (pdf(x, 0.0) + pdf(x, 10.0)))
            .collect();
        let n0: f64 = r.iter().sum();
        let m0 = r.iter().zip(&xs).map(|(r, x)| r * x).sum::<f64>() / n0;
        let v0 = r
            .iter()
            .zip(&xs)
            .map(|(r, x)| r * (x - m0).powi(2))
            .sum::<f64>()
            / n0
            + 1e-6;
        let k = nearest(&gmm, &[0.0]);
        assert!((gmm.means().nth(k).unwrap()[0] - m0).abs() < 1e-12);
        assert!((gmm.covariances().nth(k).unwrap()[(0, 0)] - v0).abs() < 1e-12);
        assert!((gmm.weights()[k] - n0 / 4.0).abs() < 1e-12);
    }

    #[test]
    fn starved_cluster_is_rebooted_to_global_moments() {
        let means = [Col::from_fn(1, |_| 0.0), Col::from_fn(1, |_| 1e3)];
        let covs = [
            Mat::from_fn(1, 1, |_, _| 1.0),
            Mat::from_fn(1, 1, |_, _| 1.0),
        ];
        let mut gmm = Gmm::from_parts(&means, &covs, &[0.5, 0.5], 4, 0).unwrap();
        let xs = [-1.0, 0.0, 1.0, 2.0];
        let report = gmm
            .update(Mat::from_fn(4, 1, |i, _| xs[i]).as_ref(), 1)
            .unwrap();
        assert_eq!(report.reboots, 1);
        // The rebooted cluster has the global moments (mean ½, variance 5/4) and keeps its tiny mass.
        let w = gmm.weights();
        let k = if w[0] < w[1] { 0 } else { 1 };
        assert!((gmm.means().nth(k).unwrap()[0] - 0.5).abs() < 1e-12);
        assert!((gmm.covariances().nth(k).unwrap()[(0, 0)] - (1.25 + 1e-6)).abs() < 1e-12);
        assert!(w[k] < 1e-4 / 2.0);
    }

    #[test]
    fn log_sum_exp_is_shifted_and_handles_minus_infinity() {
        let v = [1000.0, 1000.0];
        assert!((log_sum_exp(&v) - (1000.0 + 2f64.ln())).abs() < 1e-12);
        let v = [-1000.0, f64::NEG_INFINITY];
        assert!((log_sum_exp(&v) + 1000.0).abs() < 1e-12);
        assert_eq!(log_sum_exp(&[f64::NEG_INFINITY; 2]), f64::NEG_INFINITY);
    }

    #[test]
    fn seeded_fit_is_deterministic_and_warm_start_stays_put() {
        let data = sample_clusters(&MEANS, &SDS, &COUNTS, 7);
        let (mut a, mut b) = (Gmm::new(3, 5), Gmm::new(3, 5));
        a.update(data.as_ref(), 20).unwrap();
        b.update(data.as_ref(), 20).unwrap();
        for (ma, mb) in a.means().zip(b.means()) {
            assert_eq!(ma, mb);
        }
        let before: Vec<Col<f64>> = a.means().map(|m| m.to_owned()).collect();
        let report = a.update(data.as_ref(), EM_MAX_ITERATIONS).unwrap();
        assert!(!report.initialised && report.converged);
        for (m, m0) in a.means().zip(&before) {
            assert!((m - m0).norm_max() < 1e-3);
        }
    }
}
