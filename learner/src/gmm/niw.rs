//! The normal-inverse-Wishart prior a fitted [`Gmm`] induces for a batch of points: [`NiwPrior`],
//! [`Gmm::inference`] / [`Gmm::inference_grouped`] (one E-step over all the batch's points) and
//! [`GroupedInference`], which mixes the clusters' moments by each group's mean responsibility.
//! Kept apart from the EM fit in `gmm.rs` because it only reads a fitted mixture: this is what the
//! dynamics and policy priors call every iteration.

use super::cluster::log_obs;
use super::{Gmm, GmmError, row_log_sum_exp};
use faer::linalg::matmul::matmul;
use faer::{Accum, Col, Mat, MatRef, Par};

const MOMENT_WEIGHT_FLOOR: f64 = 1e-12;
/// Columns of Φ accumulated together from every cluster (a cache-sized tile).
const MOMENT_TILE_COLS: usize = 16;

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

impl Gmm {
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
}
