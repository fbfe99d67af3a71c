//! Linear-Gaussian dynamics x_{t+1} ~ N(F_t [x_t; u_t] + f_t, Σ_t), fitted per condition.

use faer::{Col, Mat};

/// Fitted time-varying linear-Gaussian dynamics of one condition.
///
/// `fm[t]` is F_t (dX × (dX+dU)), `fv[t]` is f_t (dX), `dyn_covar[t]` is Σ_t (dX × dX), for
/// t in 0..T-1 (the transition from step t to t+1; entry T-1 is unused and zero). `x0_mean`, `x0_cov`
/// are the initial-state distribution.
#[derive(Clone, Debug)]
pub struct LinearDynamics {
    pub dim_x: usize,
    pub dim_u: usize,
    pub fm: Vec<Mat<f64>>,
    pub fv: Vec<Col<f64>>,
    pub dyn_covar: Vec<Mat<f64>>,
    pub x0_mean: Col<f64>,
    pub x0_cov: Mat<f64>,
}
