//! Time-varying linear-Gaussian controllers u_t ~ N(K_t x_t + k_t, Σ_t): the local policies of
//! guided policy search, one per condition (base face).
//!
//! Convention: `chol_cov[t]` is the **lower** Cholesky factor L_t with Σ_t = L_t L_tᵀ, so an action
//! is u = K_t x + k_t + L_t ε with ε ~ N(0, I). (cbfinn/gps stores the upper factor R = Lᵀ and
//! computes u = Rᵀε: the same action for the same ε.)
//!
//! Flat layout (what the IPC layer publishes as one `[f64]` slice): no header; for each t in
//! 0..T, one block of `dU·dX + dU + dU·dU` values:
//! `K_t` row-major (entry (i, j) at `i·dX + j`), then `k_t`, then `Σ_t` row-major.
//! The Cholesky factor and inverse are not shipped: [`LinearGaussian::from_flat`] recomputes them,
//! which costs T·dU³/3 flops (≈ 0.2 MFLOP for T = 50, dU = 24) and keeps one source of truth.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::cholesky_in_place;
use faer::linalg::matmul::matmul;
use faer::linalg::triangular_inverse::invert_lower_triangular;
use faer::{Accum, Col, Mat, Par};

/// A time-varying linear-Gaussian controller over a horizon of `horizon` control steps.
///
/// `gain[t]` is K_t (dU × dX) and `bias[t]` is k_t (dU), free to change; Σ_t (dU × dU), its lower
/// Cholesky factor and its inverse are private and change together: through the constructors,
/// [`Self::set_cov`], or [`Self::step_mut`] for producers that compute all three at once.
#[derive(Clone, Debug)]
pub struct LinearGaussian {
    pub horizon: usize,
    pub dim_x: usize,
    pub dim_u: usize,
    pub gain: Vec<Mat<f64>>,
    pub bias: Vec<Col<f64>>,
    cov: Vec<Mat<f64>>,
    chol_cov: Vec<Mat<f64>>,
    inv_cov: Vec<Mat<f64>>,
}

/// One time step of a controller, for a producer that computes Σ_t, its lower Cholesky factor and
/// its inverse together (the LQG backward pass gets Σ_t⁻¹ = Q_uu for free) and writes them in
/// place without allocating. It must write all three, consistently.
pub struct StepMut<'a> {
    pub gain: &'a mut Mat<f64>,
    pub bias: &'a mut Col<f64>,
    pub cov: &'a mut Mat<f64>,
    pub chol_cov: &'a mut Mat<f64>,
    pub inv_cov: &'a mut Mat<f64>,
}

/// Why a linear-Gaussian controller could not be built or decoded.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LinearGaussianError {
    #[error("covariance at t = {t} is not positive definite")]
    NotPositiveDefinite { t: usize },
    #[error("flat controller has {got} values, expected {expected}")]
    FlatLength { expected: usize, got: usize },
    #[error("non-finite value in the controller at t = {t}")]
    NonFinite { t: usize },
    #[error("inconsistent dimensions: {0}")]
    Dimensions(String),
}

/// Lower Cholesky factor and inverse of one SPD matrix, written into `chol` and `inv`.
/// Only the lower triangle of `cov` is read; `chol`'s strict upper triangle is zeroed.
fn factor_into(
    cov: &Mat<f64>,
    chol: &mut Mat<f64>,
    inv: &mut Mat<f64>,
    linv: &mut Mat<f64>,
    stack: &mut MemStack,
) -> bool {
    let n = cov.nrows();
    chol.copy_from(cov);
    if cholesky_in_place(
        chol.as_mut(),
        Default::default(),
        Par::Seq,
        stack,
        Default::default(),
    )
    .is_err()
    {
        return false;
    }
    for j in 0..n {
        for i in 0..j {
            chol[(i, j)] = 0.0;
        }
    }
    invert_lower_triangular(linv.as_mut(), chol.as_ref(), Par::Seq);
    // Σ⁻¹ = L⁻ᵀ L⁻¹, formed in full so consumers can read any entry.
    matmul(
        inv.as_mut(),
        Accum::Replace,
        linv.transpose(),
        linv.as_ref(),
        1.0,
        Par::Seq,
    );
    for j in 0..n {
        for i in 0..j {
            let s = 0.5 * (inv[(i, j)] + inv[(j, i)]);
            inv[(i, j)] = s;
            inv[(j, i)] = s;
        }
    }
    true
}

impl LinearGaussian {
    /// A controller with K_t = 0, k_t = `k` and Σ_t = `variance`·I at every step
    /// (`variance` in the action's squared unit, m² for motor rest lengths).
    ///
    /// Panics if `k.len() != dim_u` or `variance` is not positive and finite.
    pub fn constant(horizon: usize, dim_x: usize, dim_u: usize, k: &[f64], variance: f64) -> Self {
        assert_eq!(k.len(), dim_u, "bias length must equal dim_u");
        assert!(
            variance > 0.0 && variance.is_finite(),
            "variance must be positive"
        );
        let std = variance.sqrt();
        Self {
            horizon,
            dim_x,
            dim_u,
            gain: vec![Mat::zeros(dim_u, dim_x); horizon],
            bias: vec![Col::from_fn(dim_u, |i| k[i]); horizon],
            cov: vec![
                Mat::from_fn(dim_u, dim_u, |i, j| if i == j { variance } else { 0.0 });
                horizon
            ],
            chol_cov: vec![
                Mat::from_fn(dim_u, dim_u, |i, j| if i == j { std } else { 0.0 });
                horizon
            ],
            inv_cov: vec![
                Mat::from_fn(dim_u, dim_u, |i, j| if i == j {
                    1.0 / variance
                } else {
                    0.0
                });
                horizon
            ],
        }
    }

    /// Σ_t for every t.
    pub fn cov(&self) -> &[Mat<f64>] {
        &self.cov
    }
    /// The lower Cholesky factor L_t of Σ_t = L_t L_tᵀ for every t.
    pub fn chol_cov(&self) -> &[Mat<f64>] {
        &self.chol_cov
    }
    /// Σ_t⁻¹ for every t.
    pub fn inv_cov(&self) -> &[Mat<f64>] {
        &self.inv_cov
    }

    /// Replaces Σ_t and recomputes its factors.
    pub fn set_cov(&mut self, t: usize, cov: Mat<f64>) -> Result<(), LinearGaussianError> {
        let n = self.dim_u;
        let mut linv = Mat::zeros(n, n);
        let mut mem = MemBuffer::new(
            faer::linalg::cholesky::llt::factor::cholesky_in_place_scratch::<f64>(
                n,
                Par::Seq,
                Default::default(),
            ),
        );
        let stack = MemStack::new(&mut mem);
        let (mut chol, mut inv) = (Mat::zeros(n, n), Mat::zeros(n, n));
        if !factor_into(&cov, &mut chol, &mut inv, &mut linv, stack) {
            return Err(LinearGaussianError::NotPositiveDefinite { t });
        }
        (self.cov[t], self.chol_cov[t], self.inv_cov[t]) = (cov, chol, inv);
        Ok(())
    }

    /// Time step `t` for a producer that writes Σ_t with its factors ([`StepMut`]).
    pub fn step_mut(&mut self, t: usize) -> StepMut<'_> {
        StepMut {
            gain: &mut self.gain[t],
            bias: &mut self.bias[t],
            cov: &mut self.cov[t],
            chol_cov: &mut self.chol_cov[t],
            inv_cov: &mut self.inv_cov[t],
        }
    }

    /// A controller from gains, biases, covariances and their factors as a producer computed
    /// them (the policy linearisation, a checkpoint), kept bit for bit. Checks dimensions, that
    /// every value is finite, that L_t L_tᵀ = Σ_t to 1e-6 of ‖Σ_t‖ and Σ_t Σ_t⁻¹ = I to 1e-3 (an
    /// inverse is only as accurate as Σ_t is well conditioned): factors of another matrix fail.
    pub fn from_factors(
        gain: Vec<Mat<f64>>,
        bias: Vec<Col<f64>>,
        cov: Vec<Mat<f64>>,
        chol_cov: Vec<Mat<f64>>,
        inv_cov: Vec<Mat<f64>>,
    ) -> Result<Self, LinearGaussianError> {
        let lg = Self::assemble(gain, bias, [cov, chol_cov, inv_cov])?;
        let (horizon, dim_u) = (lg.horizon, lg.dim_u);
        for t in 0..horizon {
            let (c, l, p) = (&lg.cov[t], &lg.chol_cov[t], &lg.inv_cov[t]);
            if !(c.is_all_finite() && l.is_all_finite() && p.is_all_finite()) {
                return Err(LinearGaussianError::NonFinite { t });
            }
            let scale = c.norm_max().max(f64::MIN_POSITIVE);
            let eye = Mat::<f64>::identity(dim_u, dim_u);
            if (l * l.transpose() - c).norm_max() > 1e-6 * scale || (c * p - &eye).norm_max() > 1e-3
            {
                return Err(LinearGaussianError::Dimensions(format!(
                    "the factors of Σ at t = {t} do not match it"
                )));
            }
        }
        Ok(lg)
    }

    /// The same controller on a state extended to `dim_x` components it does not read (zero
    /// gain columns appended): the initial controllers on the planning state of the learner's
    /// `dynamics.previous_command`.
    pub fn extended_to(&self, dim_x: usize) -> Self {
        assert!(dim_x >= self.dim_x, "a controller's state can only grow");
        let mut lg = self.clone();
        for g in &mut lg.gain {
            *g = Mat::from_fn(self.dim_u, dim_x, |i, j| {
                if j < self.dim_x { g[(i, j)] } else { 0.0 }
            });
        }
        lg.dim_x = dim_x;
        lg
    }

    /// Builds a controller from gains, biases and covariances, computing the factors.
    pub fn from_parts(
        gain: Vec<Mat<f64>>,
        bias: Vec<Col<f64>>,
        cov: Vec<Mat<f64>>,
    ) -> Result<Self, LinearGaussianError> {
        let (t_, n) = (cov.len(), cov.first().map_or(0, |c| c.nrows()));
        let zeros = || vec![Mat::zeros(n, n); t_];
        let mut lg = Self::assemble(gain, bias, [cov, zeros(), zeros()])?;
        lg.refresh_factors()?;
        Ok(lg)
    }

    /// The controller of these parts (Σ_t with its Cholesky factor and inverse), its dimensions
    /// taken from K_0 and checked everywhere.
    fn assemble(
        gain: Vec<Mat<f64>>,
        bias: Vec<Col<f64>>,
        [cov, chol_cov, inv_cov]: [Vec<Mat<f64>>; 3],
    ) -> Result<Self, LinearGaussianError> {
        let horizon = gain.len();
        let (dim_u, dim_x) = gain.first().map_or((0, 0), |g| (g.nrows(), g.ncols()));
        let lg = Self {
            horizon,
            dim_x,
            dim_u,
            gain,
            bias,
            cov,
            chol_cov,
            inv_cov,
        };
        lg.check_dimensions()?;
        Ok(lg)
    }

    /// Checks that every vector has `horizon` entries of the declared shapes.
    pub fn check_dimensions(&self) -> Result<(), LinearGaussianError> {
        let (t_, x, u) = (self.horizon, self.dim_x, self.dim_u);
        let lens = [
            self.gain.len(),
            self.bias.len(),
            self.cov.len(),
            self.chol_cov.len(),
            self.inv_cov.len(),
        ];
        if lens.iter().any(|&l| l != t_) {
            return Err(LinearGaussianError::Dimensions(format!(
                "horizon {t_} but vector lengths {lens:?}"
            )));
        }
        for t in 0..t_ {
            let ok = self.gain[t].shape() == (u, x)
                && self.bias[t].nrows() == u
                && [&self.cov[t], &self.chol_cov[t], &self.inv_cov[t]]
                    .iter()
                    .all(|m| m.shape() == (u, u));
            if !ok {
                return Err(LinearGaussianError::Dimensions(format!(
                    "step {t} does not match dX = {x}, dU = {u}"
                )));
            }
        }
        Ok(())
    }

    /// Recomputes `chol_cov` and `inv_cov` from `cov` (its lower triangle is read).
    pub fn refresh_factors(&mut self) -> Result<(), LinearGaussianError> {
        let n = self.dim_u;
        let mut buf = MemBuffer::new(
            faer::linalg::cholesky::llt::factor::cholesky_in_place_scratch::<f64>(
                n,
                Par::Seq,
                Default::default(),
            ),
        );
        let stack = MemStack::new(&mut buf);
        let mut linv = Mat::zeros(n, n);
        for t in 0..self.horizon {
            if !factor_into(
                &self.cov[t],
                &mut self.chol_cov[t],
                &mut self.inv_cov[t],
                &mut linv,
                stack,
            ) {
                return Err(LinearGaussianError::NotPositiveDefinite { t });
            }
        }
        Ok(())
    }

    /// log det Σ_t, from the Cholesky factor.
    pub fn log_det_cov(&self, t: usize) -> f64 {
        let l = &self.chol_cov[t];
        2.0 * (0..self.dim_u).map(|i| l[(i, i)].ln()).sum::<f64>()
    }

    /// The action u = K_t x + k_t + L_t·noise at step t, written into `u_out` without allocating.
    /// `noise` is a standard-normal dU-vector (zeros give the mean action).
    pub fn act(&self, t: usize, x: &[f64], noise: &[f64], u_out: &mut [f64]) {
        let (nx, nu) = (self.dim_x, self.dim_u);
        assert!(x.len() == nx && noise.len() == nu && u_out.len() == nu);
        let (gain, bias, chol) = (&self.gain[t], &self.bias[t], &self.chol_cov[t]);
        for (i, ui) in u_out.iter_mut().enumerate() {
            *ui = bias[i];
        }
        // Column-major storage: walk columns so the inner loop is contiguous.
        for (j, &xj) in x.iter().enumerate() {
            for (ui, kij) in u_out.iter_mut().zip(gain.col_as_slice(j)) {
                *ui += kij * xj;
            }
        }
        for (j, &ej) in noise.iter().enumerate() {
            // L is lower triangular: column j only has entries in rows j..dU.
            for (ui, lij) in u_out[j..].iter_mut().zip(&chol.col_as_slice(j)[j..]) {
                *ui += lij * ej;
            }
        }
    }

    /// Number of f64 values of a controller in the flat layout (see the module doc).
    pub fn flat_len(horizon: usize, dim_x: usize, dim_u: usize) -> usize {
        horizon * (dim_u * dim_x + dim_u + dim_u * dim_u)
    }

    /// Writes the controller into `out` in the flat layout. Panics if `out` has the wrong length.
    pub fn write_flat(&self, out: &mut [f64]) {
        let (nx, nu) = (self.dim_x, self.dim_u);
        assert_eq!(
            out.len(),
            Self::flat_len(self.horizon, nx, nu),
            "flat buffer length"
        );
        let block = nu * nx + nu + nu * nu;
        for (t, chunk) in out.chunks_exact_mut(block).enumerate() {
            let (k_part, rest) = chunk.split_at_mut(nu * nx);
            let (b_part, s_part) = rest.split_at_mut(nu);
            for i in 0..nu {
                for j in 0..nx {
                    k_part[i * nx + j] = self.gain[t][(i, j)];
                }
                b_part[i] = self.bias[t][i];
                for j in 0..nu {
                    s_part[i * nu + j] = self.cov[t][(i, j)];
                }
            }
        }
    }

    /// Decodes a controller from the flat layout and recomputes its factors.
    pub fn from_flat(
        horizon: usize,
        dim_x: usize,
        dim_u: usize,
        flat: &[f64],
    ) -> Result<Self, LinearGaussianError> {
        let expected = Self::flat_len(horizon, dim_x, dim_u);
        if flat.len() != expected {
            return Err(LinearGaussianError::FlatLength {
                expected,
                got: flat.len(),
            });
        }
        let (nx, nu) = (dim_x, dim_u);
        let block = nu * nx + nu + nu * nu;
        let mut gain = Vec::with_capacity(horizon);
        let mut bias = Vec::with_capacity(horizon);
        let mut cov = Vec::with_capacity(horizon);
        for (t, chunk) in flat.chunks_exact(block).enumerate() {
            if chunk.iter().any(|v| !v.is_finite()) {
                return Err(LinearGaussianError::NonFinite { t });
            }
            let (k_part, rest) = chunk.split_at(nu * nx);
            let (b_part, s_part) = rest.split_at(nu);
            gain.push(Mat::from_fn(nu, nx, |i, j| k_part[i * nx + j]));
            bias.push(Col::from_fn(nu, |i| b_part[i]));
            // Symmetrise: a producer's rounding must not make the factorisation side-dependent.
            cov.push(Mat::from_fn(nu, nu, |i, j| {
                0.5 * (s_part[i * nu + j] + s_part[j * nu + i])
            }));
        }
        Self::from_parts(gain, bias, cov)
    }
}

#[cfg(test)]
mod tests;
