//! Time-varying linear-Gaussian controllers u_t ~ N(K_t x_t + k_t, Σ_t): the local policies of
//! guided policy search, one per condition (base face).

use faer::{Col, Mat};

/// A time-varying linear-Gaussian controller over a horizon of `horizon` control steps.
///
/// `gain[t]` is K_t (dU × dX), `bias[t]` is k_t (dU), `cov[t]` is Σ_t (dU × dU),
/// `chol_cov[t]` its lower Cholesky factor and `inv_cov[t]` its inverse.
#[derive(Clone, Debug)]
pub struct LinearGaussian {
    pub horizon: usize,
    pub dim_x: usize,
    pub dim_u: usize,
    pub gain: Vec<Mat<f64>>,
    pub bias: Vec<Col<f64>>,
    pub cov: Vec<Mat<f64>>,
    pub chol_cov: Vec<Mat<f64>>,
    pub inv_cov: Vec<Mat<f64>>,
}
