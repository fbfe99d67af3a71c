//! Gaussian mixture model (GMM) fitted by expectation–maximisation, and the normal-inverse-Wishart
//! (NIW) prior it induces for a batch of points: the prior of the dynamics fit (Algorithm 1, line 3)
//! and of the policy linearisation (line 4).
//!
//! Follows `python/gps/utility/gmm.py` of cbfinn/gps (gps-math.md §3c). Quirk decisions:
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

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{LltError, cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::matmul::matmul;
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
const SCATTER_WEIGHT_FLOOR: f64 = 1e-16;
const MOMENT_WEIGHT_FLOOR: f64 = 1e-12;
/// Columns of Φ accumulated together from every cluster (a cache-sized tile).
const MOMENT_TILE_COLS: usize = 16;
/// Points per block in the E- and M-steps: a D × block scratch stays in cache.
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
    /// An all-zero prior of dimension `dim` (a buffer for [`GroupedInference::prior_into`]).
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

/// How a cluster whitens v = x − μ for its Mahalanobis distance vᵀΣ⁻¹v.
#[derive(Clone, Debug)]
enum Whitening {
    /// The lower Cholesky factor L of Σ: ‖L⁻¹v‖².
    Dense(Mat<f64>),
    /// Σ = ZZᵀ + εI with r < D/2 columns (a cluster's weighted scatter plus jitter):
    /// M = L_r⁻¹Zᵀ (r × D) with L_r = chol(εI + ZᵀZ), and by Woodbury (‖v‖² − ‖Mv‖²)/ε.
    LowRank { m: Mat<f64>, eps: f64 },
}

#[derive(Clone, Debug)]
struct Cluster {
    mean: Col<f64>,
    cov: Mat<f64>,
    whitening: Whitening,
    /// ½ log det cov.
    half_log_det: f64,
    log_mass: f64,
    /// An earlier cluster with the same mean and covariance (rebooted ones): the E-step reuses
    /// its densities.
    same_as: Option<usize>,
}

/// Per-thread buffers of the E- and M-steps: z is D × block, y is D/2 × block.
struct Scratch {
    z: Mat<f64>,
    y: Mat<f64>,
}

impl Scratch {
    fn new(d: usize, n: usize) -> Self {
        let block = BLOCK.min(n);
        Self {
            z: Mat::zeros(d, block),
            y: Mat::zeros(d / 2, block),
        }
    }
}

impl Cluster {
    fn empty(d: usize, log_mass: f64) -> Self {
        let (mean, cov, whitening) = (
            Col::zeros(d),
            Mat::zeros(d, d),
            Whitening::Dense(Mat::zeros(d, d)),
        );
        Self {
            mean,
            cov,
            whitening,
            half_log_det: 0.0,
            log_mass,
            same_as: None,
        }
    }

    /// A cluster with the given moments and a dense whitening.
    fn dense(mean: Col<f64>, cov: Mat<f64>, log_mass: f64, index: usize) -> Result<Self, GmmError> {
        let mut c = Self::empty(mean.nrows(), log_mass);
        (c.mean, c.cov) = (mean, cov);
        c.factor_dense()
            .map_err(|_| GmmError::NotPositiveDefinite { cluster: index })?;
        Ok(c)
    }

    fn factor_dense(&mut self) -> Result<(), LltError> {
        let mut chol = self.cov.clone();
        cholesky_lower_in_place(chol.as_mut())?;
        self.half_log_det = (0..chol.nrows()).map(|i| chol[(i, i)].ln()).sum();
        self.whitening = Whitening::Dense(chol);
        Ok(())
    }

    /// Refits the mean, cov = weighted scatter + `jitter`·I and the whitening, from the weights
    /// `w` (summing to 1) of the columns of `xt`.
    fn fit(
        &mut self,
        xt: &Mat<f64>,
        w: &[f64],
        jitter: f64,
        s: &mut Scratch,
    ) -> Result<(), LltError> {
        let d = xt.nrows();
        self.same_as = None;
        let r = weighted_moments_into(xt, w, &mut self.mean, &mut self.cov, &mut s.z);
        add_to_diagonal(self.cov.as_mut(), jitter);
        if 2 * r >= d {
            return self.factor_dense();
        }
        // s.z[:, ..r] still holds Z (r fits in one block).
        let z = s.z.as_ref().subcols(0, r);
        let mut g = Mat::zeros(r, r);
        matmul(g.as_mut(), Accum::Replace, z.transpose(), z, 1.0, Par::Seq);
        add_to_diagonal(g.as_mut(), jitter);
        cholesky_lower_in_place(g.as_mut())?;
        let mut m = z.transpose().to_owned();
        solve_lower_triangular_in_place(g.as_ref(), m.as_mut(), Par::Seq);
        let log_diag: f64 = (0..r).map(|i| g[(i, i)].ln()).sum();
        self.half_log_det = 0.5 * (d - r) as f64 * jitter.ln() + log_diag;
        self.whitening = Whitening::LowRank { m, eps: jitter };
        Ok(())
    }

    /// log(mass · N(x_j; mean, cov)) for the columns `start..start + out.len()` of `xt`.
    fn log_density_into(&self, xt: &Mat<f64>, start: usize, s: &mut Scratch, out: &mut [f64]) {
        let (d, len) = (xt.nrows(), out.len());
        let c = -0.5 * d as f64 * LN_2PI - self.half_log_det + self.log_mass;
        let mean = as_slice(self.mean.as_ref());
        for j in 0..len {
            let x = xt.col_as_slice(start + j);
            for ((zi, xi), mi) in s.z.col_as_slice_mut(j).iter_mut().zip(x).zip(mean) {
                *zi = xi - mi;
            }
        }
        let z = s.z.as_mut().subcols_mut(0, len);
        match &self.whitening {
            Whitening::Dense(chol) => {
                solve_lower_triangular_in_place(chol.as_ref(), z, Par::Seq);
                for (j, o) in out.iter_mut().enumerate() {
                    *o = c - 0.5 * sum_of_squares(s.z.col_as_slice(j));
                }
            }
            Whitening::LowRank { m, eps } => {
                let r = m.nrows();
                let y = s.y.as_mut().submatrix_mut(0, 0, r, len);
                matmul(y, Accum::Replace, m.as_ref(), z.rb(), 1.0, Par::Seq);
                for (j, o) in out.iter_mut().enumerate() {
                    let (vv, yy) = (
                        sum_of_squares(s.z.col_as_slice(j)),
                        sum_of_squares(&s.y.col_as_slice(j)[..r]),
                    );
                    *o = c - 0.5 * ((vv - yy) / eps).max(0.0);
                }
            }
        }
    }
}

/// The mean posterior responsibilities of G groups of points, from which
/// [`GroupedInference::prior_into`] builds each group's NIW prior.
pub struct GroupedInference<'a> {
    gmm: &'a Gmm,
    /// K × G.
    weights: Mat<f64>,
}

impl GroupedInference<'_> {
    pub fn num_groups(&self) -> usize {
        self.weights.ncols()
    }

    /// Writes group `g`'s prior into `out` (dimension D): μ0 = Σ_k w_k μ_k and
    /// Φ = Σ_k w_k (Σ_k + (μ_k − c)(μ_k − c)ᵀ) − (μ0 − c)(μ0 − c)ᵀ, the mixture covariance.
    pub fn prior_into(&self, g: usize, out: &mut NiwPrior) {
        self.priors_into(g, std::slice::from_mut(out));
    }

    /// [`GroupedInference::prior_into`] for groups `g0..g0 + out.len()` at once: column by
    /// column, so each cluster's second moment is read from memory once for all of them.
    pub fn priors_into(&self, g0: usize, out: &mut [NiwPrior]) {
        let (gmm, d) = (self.gmm, self.gmm.dim());
        let w = |k: usize, i: usize| self.weights[(k, g0 + i)];
        let active: Vec<usize> = (0..gmm.k)
            .filter(|&k| (0..out.len()).any(|i| w(k, i) >= MOMENT_WEIGHT_FLOOR))
            .collect();
        for (i, o) in out.iter_mut().enumerate() {
            o.mu0.fill(0.0);
            for (k, c) in gmm.clusters.iter().enumerate() {
                o.mu0 += faer::Scale(w(k, i)) * &c.mean;
            }
            o.phi.fill(0.0);
        }
        // Tiles of columns keep each cluster's slice contiguous and in cache for all groups.
        for j0 in (0..d).step_by(MOMENT_TILE_COLS) {
            let cols = j0..(j0 + MOMENT_TILE_COLS).min(d);
            for &k in &active {
                let tile = &gmm.second.col_as_slice(k)[j0 * d..cols.end * d];
                for (i, o) in out.iter_mut().enumerate() {
                    let wk = w(k, i);
                    if wk < MOMENT_WEIGHT_FLOOR {
                        continue;
                    }
                    for (j, s) in cols.clone().zip(tile.chunks_exact(d)) {
                        let phi = o.phi.col_as_slice_mut(j);
                        phi.iter_mut().zip(s).for_each(|(p, s)| *p += wk * s);
                    }
                }
            }
        }
        let n = gmm.n_fit as f64;
        for o in out.iter_mut() {
            let dev = Col::<f64>::from_fn(d, |i| o.mu0[i] - gmm.centre[i]);
            let dev = dev.as_mat();
            matmul(
                o.phi.as_mut(),
                Accum::Add,
                dev,
                dev.transpose(),
                -1.0,
                Par::Seq,
            );
            (o.m, o.n0) = (1.0, ((n - 2.0 - d as f64) / n).max(0.0));
        }
    }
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

    /// The NIW prior for the batch `pts` (rows = points): the mixture's moments weighted by the
    /// mean posterior responsibilities of the points, with m = 1 and n0 = max(0, (N − 2 − D)/N).
    pub fn inference(&self, pts: MatRef<'_, f64>) -> Result<NiwPrior, GmmError> {
        let mut prior = NiwPrior::zeros(self.dim());
        self.inference_grouped(pts, pts.nrows())?
            .prior_into(0, &mut prior);
        Ok(prior)
    }

    /// [`Gmm::inference`] for each run of `group_len` consecutive rows of `pts` (e.g. one group
    /// per time step), sharing one E-step. Sequential.
    pub fn inference_grouped(
        &self,
        pts: MatRef<'_, f64>,
        group_len: usize,
    ) -> Result<GroupedInference<'_>, GmmError> {
        let (d, n) = (self.dim(), pts.nrows());
        if !self.is_fitted() {
            return Err(GmmError::NotFitted);
        }
        if pts.ncols() != d {
            return Err(GmmError::DimensionMismatch {
                expected: d,
                got: pts.ncols(),
            });
        }
        assert!(
            group_len > 0 && n % group_len == 0,
            "rows must split into whole groups"
        );
        let xt = pts.transpose().to_owned();
        let (mut logobs, mut row_lse) = (Mat::<f64>::zeros(n, self.k), vec![0.0; n]);
        log_obs(&self.clusters, &xt, logobs.as_mut(), false);
        row_log_sum_exp(logobs.as_ref(), &mut row_lse);
        let weights = Mat::from_fn(self.k, n / group_len, |k, g| {
            let rows = g * group_len..(g + 1) * group_len;
            rows.map(|i| (logobs[(i, k)] - row_lse[i]).exp())
                .sum::<f64>()
                / group_len as f64
        });
        Ok(GroupedInference { gmm: self, weights })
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

/// log(mass_k · N(x_n | k)) into `logobs` (N × K). Blocks of points are the outer loop, so a block
/// stays in cache while every cluster visits it; blocks run in parallel when `parallel`.
fn log_obs(clusters: &[Cluster], xt: &Mat<f64>, mut logobs: MatMut<'_, f64>, parallel: bool) {
    let (d, n) = (xt.nrows(), xt.ncols());
    let block = BLOCK.min(n);
    let run = |z: &mut Scratch, b: usize, mut out: MatMut<'_, f64>| {
        for (k, c) in clusters.iter().enumerate() {
            if let Some(j) = c.same_as {
                let shift = c.log_mass - clusters[j].log_mass;
                for i in 0..out.nrows() {
                    out[(i, k)] = out[(i, j)] + shift;
                }
                continue;
            }
            c.log_density_into(xt, b * block, z, as_slice_mut(out.rb_mut().col_mut(k)));
        }
    };
    if parallel {
        let blocks = logobs.par_row_chunks_mut(block).enumerate();
        blocks.for_each_init(|| Scratch::new(d, n), |z, (b, out)| run(z, b, out));
    } else {
        let mut z = Scratch::new(d, n);
        for b in 0..n.div_ceil(block) {
            let len = block.min(n - b * block);
            run(&mut z, b, logobs.rb_mut().subrows_mut(b * block, len));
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

/// Σ v_i², with eight partial sums so that it vectorises.
fn sum_of_squares(v: &[f64]) -> f64 {
    let (mut acc, chunks) = ([0.0; 8], v.chunks_exact(8));
    let tail: f64 = chunks.remainder().iter().map(|x| x * x).sum();
    for ch in chunks {
        acc.iter_mut().zip(ch).for_each(|(a, x)| *a += x * x);
    }
    acc.iter().sum::<f64>() + tail
}

fn as_slice(c: ColRef<'_, f64>) -> &[f64] {
    c.try_as_col_major().expect("contiguous column").as_slice()
}

fn as_slice_mut(c: faer::ColMut<'_, f64>) -> &mut [f64] {
    c.try_as_col_major_mut()
        .expect("contiguous column")
        .as_slice_mut()
}

fn add_to_diagonal(mut a: MatMut<'_, f64>, v: f64) {
    a.rb_mut()
        .diagonal_mut()
        .column_vector_mut()
        .iter_mut()
        .for_each(|x| *x += v);
}

/// Mean Σ w_j x_j and scatter Σ w_j (x_j − μ)(x_j − μ)ᵀ of the columns of `xt` (weights sum to 1;
/// weights below the floor are skipped) into `mean`, `cov`; `z` is a D × block scratch. Returns the
/// number r of points used; if r ≤ block, `z[:, ..r]` holds Z = [√w_j (x_j − μ)] on return.
fn weighted_moments_into(
    xt: &Mat<f64>,
    w: &[f64],
    mean: &mut Col<f64>,
    cov: &mut Mat<f64>,
    z: &mut Mat<f64>,
) -> usize {
    let d = xt.nrows();
    mean.fill(0.0);
    let mean_s = mean
        .try_as_col_major_mut()
        .expect("owned column")
        .as_slice_mut();
    for (j, &wj) in w
        .iter()
        .enumerate()
        .filter(|(_, w)| **w > SCATTER_WEIGHT_FLOOR)
    {
        mean_s
            .iter_mut()
            .zip(xt.col_as_slice(j))
            .for_each(|(m, x)| *m += wj * x);
    }
    let mean_s = as_slice(mean.as_ref());
    cov.fill(0.0);
    let flush = |z: MatRef<'_, f64>, cov: &mut Mat<f64>| {
        let (lower, rect) = (BlockStructure::TriangularLower, BlockStructure::Rectangular);
        tri::matmul(
            cov,
            lower,
            Accum::Add,
            z,
            rect,
            z.transpose(),
            rect,
            1.0,
            Par::Seq,
        );
    };
    let (mut len, mut r) = (0, 0);
    for (j, &wj) in w
        .iter()
        .enumerate()
        .filter(|(_, w)| **w > SCATTER_WEIGHT_FLOOR)
    {
        r += 1;
        let (s, x) = (wj.sqrt(), xt.col_as_slice(j));
        for ((zi, xi), mi) in z.col_as_slice_mut(len).iter_mut().zip(x).zip(mean_s) {
            *zi = s * (xi - mi);
        }
        len += 1;
        if len == z.ncols() {
            flush(z.as_ref(), cov);
            len = 0;
        }
    }
    flush(z.as_ref().subcols(0, len), cov);
    for j in 0..d {
        for i in 0..j {
            cov[(i, j)] = cov[(j, i)];
        }
    }
    r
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
mod tests {
    use super::*;
    use rand_distr::{Distribution, StandardNormal};

    const MEANS: [[f64; 3]; 3] = [[0.0, 0.0, 0.0], [8.0, 0.0, 2.0], [0.0, -9.0, 5.0]];
    const SDS: [f64; 3] = [1.0, 0.5, 0.8];
    const COUNTS: [usize; 3] = [1000, 600, 400];

    /// `counts[c]` rows from N(MEANS[c], SDS[c]²·I) for each c in `clusters`.
    fn sample(clusters: &[usize], counts: &[usize], seed: u64) -> Mat<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let labels: Vec<usize> = clusters
            .iter()
            .zip(counts)
            .flat_map(|(&c, &n)| vec![c; n])
            .collect();
        Mat::from_fn(labels.len(), 3, |i, j| {
            let e: f64 = StandardNormal.sample(&mut rng);
            MEANS[labels[i]][j] + SDS[labels[i]] * e
        })
    }

    fn fitted() -> Gmm {
        let mut gmm = Gmm::new(3, 11);
        let report = gmm
            .update(sample(&[0, 1, 2], &COUNTS, 7).as_ref(), EM_MAX_ITERATIONS)
            .unwrap();
        assert!(report.initialised && report.converged);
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

    /// A 1-D mixture with the given means, variances and weights.
    fn mixture_1d(means: &[f64], vars: &[f64], weights: &[f64], n: usize) -> Gmm {
        let means: Vec<_> = means.iter().map(|&m| Col::from_fn(1, |_| m)).collect();
        let covs: Vec<_> = vars.iter().map(|&v| Mat::from_fn(1, 1, |_, _| v)).collect();
        Gmm::from_parts(&means, &covs, weights, n, 0).unwrap()
    }

    fn pdf(x: f64, m: f64, v: f64) -> f64 {
        (-(x - m) * (x - m) / (2.0 * v)).exp() / (2.0 * std::f64::consts::PI * v).sqrt()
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
        let prior = gmm.inference(sample(&[2], &[40], 99).as_ref()).unwrap();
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
        // The query points sit at the two centres; responsibilities computed by hand.
        let gmm = mixture_1d(&[-5.0, 5.0], &[1.0, 4.0], &[0.5, 0.5], 10);
        let grouped = gmm
            .inference_grouped(
                Mat::from_fn(4, 1, |i, _| [-5.0, 5.0, 5.0, 5.0][i]).as_ref(),
                2,
            )
            .unwrap();
        let r = |x: f64| pdf(x, -5.0, 1.0) / (pdf(x, -5.0, 1.0) + pdf(x, 5.0, 4.0));
        let mut prior = NiwPrior::zeros(1);
        for (g, w0) in [0.5 * (r(-5.0) + r(5.0)), r(5.0)].into_iter().enumerate() {
            grouped.prior_into(g, &mut prior);
            let mu = -5.0 * w0 + 5.0 * (1.0 - w0);
            let phi = w0 * (1.0 + (-5.0 - mu).powi(2)) + (1.0 - w0) * (4.0 + (5.0 - mu).powi(2));
            assert!((prior.mu0[0] - mu).abs() < 1e-12 && (prior.phi[(0, 0)] - phi).abs() < 1e-12);
            assert!((prior.n0 - 7.0 / 10.0).abs() < 1e-15);
        }
        // Fitted to N = 2 < D + 2 points: n0 = −1/2 is floored at 0.
        let few = mixture_1d(&[-5.0, 5.0], &[1.0, 4.0], &[0.5, 0.5], 2);
        assert_eq!(
            few.inference(Mat::from_fn(1, 1, |_, _| 0.0).as_ref())
                .unwrap()
                .n0,
            0.0
        );
    }

    #[test]
    fn one_em_step_matches_hand_computation() {
        let mut gmm = mixture_1d(&[0.0, 10.0], &[1.0, 1.0], &[0.5, 0.5], 4);
        let xs = [-1.0, 1.0, 9.0, 12.0];
        let report = gmm
            .update(Mat::from_fn(4, 1, |i, _| xs[i]).as_ref(), 1)
            .unwrap();
        let ll: f64 = xs
            .iter()
            .map(|&x| (0.5 * pdf(x, 0.0, 1.0) + 0.5 * pdf(x, 10.0, 1.0)).ln())
            .sum();
        assert!(!report.initialised && report.iterations == 1);
        assert!((report.log_likelihood - ll).abs() < 1e-10);
        // M-step with responsibilities r_n = P(cluster 0 | x_n).
        let r: Vec<f64> = xs
            .iter()
            .map(|&x| pdf(x, 0.0, 1.0) / (pdf(x, 0.0, 1.0) + pdf(x, 10.0, 1.0)))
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
    fn starved_clusters_are_rebooted_to_global_moments() {
        let mut gmm = mixture_1d(&[0.0, 1e3, 2e3], &[1.0; 3], &[1.0; 3], 4);
        let data = Mat::from_fn(4, 1, |i, _| [-1.0, 0.0, 1.0, 2.0][i]);
        assert_eq!(gmm.update(data.as_ref(), 1).unwrap().reboots, 2);
        // The rebooted clusters have the global moments (mean ½, variance 5/4), keep tiny masses.
        let (w, means, covs) = (
            gmm.weights(),
            gmm.means().collect::<Vec<_>>(),
            gmm.covariances().collect::<Vec<_>>(),
        );
        for k in 1..3 {
            assert!((means[k][0] - 0.5).abs() < 1e-12 && w[k] < 1e-4 / 3.0);
            assert!((covs[k][(0, 0)] - (1.25 + 1e-6)).abs() < 1e-12);
        }
        // The E-step reuses the first rebooted cluster's densities: same as without sharing.
        assert_eq!(
            (gmm.clusters[1].same_as, gmm.clusters[2].same_as),
            (None, Some(1))
        );
        let mut plain = gmm.clone();
        plain.clusters.iter_mut().for_each(|c| c.same_as = None);
        let xt = Mat::from_fn(1, 3, |_, j| [0.3, 5.0, -7.0][j]);
        let (mut a, mut b) = (Mat::zeros(3, 3), Mat::zeros(3, 3));
        log_obs(&gmm.clusters, &xt, a.as_mut(), false);
        log_obs(&plain.clusters, &xt, b.as_mut(), false);
        assert!((&a - &b).norm_max() < 1e-9, "{a:?} vs {b:?}");
    }

    #[test]
    fn low_rank_whitening_matches_dense_cholesky() {
        let (d, n) = (10, 7);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let xt = Mat::from_fn(d, n, |_, _| StandardNormal.sample(&mut rng));
        // Three points carry the weight: Σ = ZZᵀ + εI with r = 3 < D/2.
        let w = [0.5, 0.0, 0.3, 0.0, 0.0, 0.2, 0.0];
        let mut scratch = Scratch::new(d, n);
        let mut low = Cluster::empty(d, 0.3f64.ln());
        low.fit(&xt, &w, M_STEP_JITTER, &mut scratch).unwrap();
        assert!(matches!(low.whitening, Whitening::LowRank { .. }));
        let dense = Cluster::dense(low.mean.clone(), low.cov.clone(), low.log_mass, 0).unwrap();
        assert!((low.half_log_det - dense.half_log_det).abs() < 1e-9 * dense.half_log_det.abs());
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        low.log_density_into(&xt, 0, &mut scratch, &mut a);
        dense.log_density_into(&xt, 0, &mut scratch, &mut b);
        for (a, b) in a.iter().zip(&b) {
            assert!(
                (a - b).abs() < 1e-7 * b.abs().max(1.0),
                "low rank {a}, dense {b}"
            );
        }
    }

    #[test]
    fn log_sum_exp_is_shifted_and_handles_minus_infinity() {
        assert!((log_sum_exp(&[1000.0, 1000.0]) - (1000.0 + 2f64.ln())).abs() < 1e-12);
        assert!((log_sum_exp(&[-1000.0, f64::NEG_INFINITY]) + 1000.0).abs() < 1e-12);
        assert_eq!(log_sum_exp(&[f64::NEG_INFINITY; 2]), f64::NEG_INFINITY);
    }

    #[test]
    fn seeded_fit_is_deterministic_and_warm_start_stays_put() {
        let data = sample(&[0, 1, 2], &COUNTS, 7);
        let (mut a, mut b) = (Gmm::new(3, 5), Gmm::new(3, 5));
        a.update(data.as_ref(), 20).unwrap();
        b.update(data.as_ref(), 20).unwrap();
        assert!(a.means().zip(b.means()).all(|(ma, mb)| ma == mb));
        let before: Vec<Col<f64>> = a.means().map(|m| m.to_owned()).collect();
        let report = a.update(data.as_ref(), EM_MAX_ITERATIONS).unwrap();
        assert!(!report.initialised && report.converged);
        assert!(
            a.means()
                .zip(&before)
                .all(|(m, m0)| (m - m0).norm_max() < 1e-3)
        );
    }
}
