//! One mixture component and the E- and M-step numerics behind it: [`Cluster`] (mean, covariance,
//! log mass and its whitening: a cached dense Cholesky factor or, for a covariance ZZᵀ + εI of few
//! weighted points, the Woodbury low-rank form), the per-thread [`Scratch`] buffers, the blocked
//! E-step densities ([`log_obs`]) and the weighted moments a cluster is refitted from. Split from
//! `gmm.rs` so that the EM driver there reads as the algorithm while the speed-critical linear
//! algebra (the module doc's "Speed" note) lives here; it is all `pub(super)`, for `gmm` only.

use super::GmmError;
use super::cholesky_lower_in_place;
use faer::linalg::cholesky::llt::factor::LltError;
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{self as tri, BlockStructure};
use faer::linalg::triangular_solve::solve_lower_triangular_in_place;
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Accum, Col, ColRef, Mat, MatMut, MatRef, Par};
use rayon::prelude::*;

const SCATTER_WEIGHT_FLOOR: f64 = 1e-16;
/// Points per block in the E- and M-steps: a D × block scratch stays in cache.
const BLOCK: usize = 256;
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// How a cluster whitens v = x − μ for its Mahalanobis distance vᵀΣ⁻¹v.
#[derive(Clone, Debug)]
pub(super) enum Whitening {
    /// The lower Cholesky factor L of Σ: ‖L⁻¹v‖².
    Dense(Mat<f64>),
    /// Σ = ZZᵀ + εI with r < D/2 columns (a cluster's weighted scatter plus jitter):
    /// M = L_r⁻¹Zᵀ (r × D) with L_r = chol(εI + ZᵀZ), and by Woodbury (‖v‖² − ‖Mv‖²)/ε.
    LowRank { m: Mat<f64>, eps: f64 },
}

#[derive(Clone, Debug)]
pub(super) struct Cluster {
    pub(super) mean: Col<f64>,
    pub(super) cov: Mat<f64>,
    pub(super) whitening: Whitening,
    /// ½ log det cov.
    pub(super) half_log_det: f64,
    pub(super) log_mass: f64,
    /// An earlier cluster with the same mean and covariance (rebooted ones): the E-step reuses
    /// its densities.
    pub(super) same_as: Option<usize>,
}

/// Per-thread buffers of the E- and M-steps: z is D × block, y is D/2 × block.
pub(super) struct Scratch {
    z: Mat<f64>,
    y: Mat<f64>,
}

impl Scratch {
    pub(super) fn new(d: usize, n: usize) -> Self {
        let block = BLOCK.min(n);
        Self {
            z: Mat::zeros(d, block),
            y: Mat::zeros(d / 2, block),
        }
    }
}

impl Cluster {
    pub(super) fn empty(d: usize, log_mass: f64) -> Self {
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
    pub(super) fn dense(
        mean: Col<f64>,
        cov: Mat<f64>,
        log_mass: f64,
        index: usize,
    ) -> Result<Self, GmmError> {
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
    pub(super) fn fit(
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
    pub(super) fn log_density_into(
        &self,
        xt: &Mat<f64>,
        start: usize,
        s: &mut Scratch,
        out: &mut [f64],
    ) {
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

/// log(mass_k · N(x_n | k)) into `logobs` (N × K). Blocks of points are the outer loop, so a block
/// stays in cache while every cluster visits it; blocks run in parallel when `parallel`.
pub(super) fn log_obs(
    clusters: &[Cluster],
    xt: &Mat<f64>,
    mut logobs: MatMut<'_, f64>,
    parallel: bool,
) {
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

/// Σ v_i², with eight partial sums so that it vectorises.
fn sum_of_squares(v: &[f64]) -> f64 {
    let (mut acc, chunks) = ([0.0; 8], v.chunks_exact(8));
    let tail: f64 = chunks.remainder().iter().map(|x| x * x).sum();
    for ch in chunks {
        acc.iter_mut().zip(ch).for_each(|(a, x)| *a += x * x);
    }
    acc.iter().sum::<f64>() + tail
}

pub(super) fn as_slice(c: ColRef<'_, f64>) -> &[f64] {
    c.try_as_col_major().expect("contiguous column").as_slice()
}

pub(super) fn as_slice_mut(c: faer::ColMut<'_, f64>) -> &mut [f64] {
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
