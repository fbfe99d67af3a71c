//! Linear-Gaussian dynamics x_{t+1} ~ N(F_t [x_t; u_t] + f_t, Σ_t), fitted per condition from its
//! samples with a normal-inverse-Wishart prior from a GMM over [x_t, u_t, x_{t+1}] of the recent
//! samples of all conditions (Algorithm 1, line 3), plus the initial-state distribution.
//!
//! Follows `dynamics_lr_prior.py`, `dynamics_prior_gmm.py` and `gauss_fit_joint_prior` of
//! cbfinn/gps (docs/algorithm.md, "Dynamics fit"). Quirk decisions:
//! - **One prior for all conditions**: the reference keeps one GMM per condition; here one GMM
//!   covers the recent samples of every condition, so each condition's fit borrows the transitions
//!   seen from the other bases. `max_samples` therefore counts trajectories *per condition*, and
//!   the [`SampleWindow`] keeps `max_samples` of them (the reference keeps `max_samples − 1`, an
//!   off-by-one).
//! - **Regularisation**: the reference assigns the scalar to the whole (dX+dU)² block, a rank-one
//!   all-ones matrix; we add `regularisation · I` to the [x; u] block, the ridge it was meant to be.
//! - **Conditioning mean**: kept. f_t is conditioned on the empirical mean, not the NIW posterior
//!   mean (they differ by m/(N+m)·(μ̂ − μ0)).
//! - **Initial state**: the reference adds Φ = dX·strength·diag(var of stored x_0) undivided, which
//!   inflates x0_cov about dX-fold. We use the NIW posterior
//!   (N·S + Φ + N·m/(N+m)·(μ̂ − μ0)(μ̂ − μ0)ᵀ)/(N + n0) with S = diag(max(var(x_0), 1e-6)),
//!   the same floor on the stored variance, and x_0's of this condition only.
//! - **Batched inference**: the GMM inference for all T − 1 steps is one E-step over all points.
//! - **Ill-posed fits**: as in the reference a fit needs N ≥ 2 samples; a conditioning block whose
//!   squared Cholesky pivots span more than 1e13 (numerically singular: too few samples and no
//!   prior or ridge) is an error instead of a fit from round-off.

use crate::gmm::{
    EM_MAX_ITERATIONS, EmReport, Gmm, GmmError, GroupedInference, NiwPrior,
    cholesky_lower_in_place, symmetrise,
};
use faer::linalg::matmul::matmul;
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::{Accum, Col, ColMut, Mat, MatRef, Par};
use rayon::prelude::*;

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

/// Floor on the per-dimension initial-state variance (the reference's `initial_state_var`).
pub const INITIAL_STATE_VAR: f64 = 1e-6;

// Settings of the dynamics prior; defined with the configuration (its `[dynamics.prior]`
// table), where each field's meaning and the reference defaults (`DYN_PRIOR_GMM`) are documented.
pub use tt4_shared::config::PriorParams as DynamicsPriorConfig;

mod conditional;
mod window;
pub use conditional::{ConditionalFit, MIN_RELATIVE_PIVOT, NotPositiveDefinite};
pub use window::SampleWindow;

/// The samples of one condition, for [`fit_dynamics_conditions`].
#[derive(Clone, Copy, Debug)]
pub struct ConditionSamples<'a> {
    pub x: &'a [MatRef<'a, f64>],
    pub u: &'a [MatRef<'a, f64>],
}

/// Failures of the dynamics prior and fit.
#[derive(Debug, thiserror::Error)]
pub enum DynamicsError {
    #[error("a fit needs at least 2 samples, got {0}")]
    TooFewSamples(usize),
    #[error("inconsistent sample shapes: {0}")]
    Shape(String),
    #[error(
        "joint covariance at t = {t} is not positive definite (needs a prior or regularisation)"
    )]
    NotPositiveDefinite { t: usize },
    #[error(transparent)]
    Gmm(#[from] GmmError),
}

/// GMM prior over [x_t, u_t, x_{t+1}] of the recent samples of all conditions.
#[derive(Clone, Debug)]
pub struct DynamicsPrior {
    pub config: DynamicsPriorConfig,
    gmm: Gmm,
    dims: Option<(usize, usize)>,
    /// Per condition, the mean and floored variance of x_0 over its trajectories in the window
    /// of the last update; None for a condition without any.
    x0_moments: Vec<Option<(Col<f64>, Col<f64>)>>,
}

impl DynamicsPrior {
    pub fn new(config: DynamicsPriorConfig, seed: u64) -> Self {
        Self {
            config,
            gmm: Gmm::new(2, seed),
            dims: None,
            x0_moments: Vec::new(),
        }
    }

    pub fn is_fitted(&self) -> bool {
        self.gmm.is_fitted()
    }

    pub fn gmm(&self) -> &Gmm {
        &self.gmm
    }

    /// Refits the GMM (warm start unless the cluster count changes) to the transitions of every
    /// trajectory in `window`, and takes each condition's initial-state moments from it. The
    /// window is read in place; the prior keeps none of it. Clusters are fitted in parallel.
    pub fn update(&mut self, window: &SampleWindow) -> Result<EmReport, DynamicsError> {
        let dims = self
            .dims
            .or(window.all().next().map(|(x, u)| (x.ncols(), u.ncols())));
        for (x, u) in window.all() {
            let (dx, du) = dims.expect("the window is not empty");
            if x.ncols() != dx || u.ncols() != du || x.nrows() != u.nrows() || x.nrows() < 2 {
                let (x, u) = (x.shape(), u.shape());
                let msg = format!("sample x {x:?}, u {u:?}; prior has dX = {dx}, dU = {du}, T ≥ 2");
                return Err(DynamicsError::Shape(msg));
            }
        }
        self.dims = dims;
        let (dx, du) = self.dims.ok_or(DynamicsError::TooFewSamples(0))?;
        self.x0_moments = (0..window.conditions())
            .map(|m| {
                let x0: Vec<_> = window.trajectories(m).map(|(x, _)| x.as_ref()).collect();
                (!x0.is_empty()).then(|| initial_moments(&x0))
            })
            .collect();
        let rows: usize = window.all().map(|(x, _)| x.nrows() - 1).sum();
        let mut data = Mat::<f64>::zeros(rows, 2 * dx + du);
        let mut r = 0;
        for (x, u) in window.all() {
            for t in 0..x.nrows() - 1 {
                write_transition(x, u, t, data.as_mut().row_mut(r).transpose_mut());
                r += 1;
            }
        }
        let k = (rows / self.config.min_samples_per_cluster.max(1))
            .clamp(2, self.config.max_clusters.max(2));
        self.gmm.set_num_clusters(k);
        Ok(self.gmm.update(data.as_ref(), EM_MAX_ITERATIONS)?)
    }

    /// The NIW prior for the points `pts` (rows [x_t, u_t, x_{t+1}]), scaled by `strength`.
    pub fn eval(&self, pts: MatRef<'_, f64>) -> Result<NiwPrior, DynamicsError> {
        let mut prior = self.gmm.inference(pts)?;
        scale_prior(&mut prior, self.config.strength);
        Ok(prior)
    }

    /// The NIW prior on x_0 of `condition` from its trajectories in the window of the last
    /// update: μ0 = their mean x_0, Φ = n0·diag(max(var, 1e-6)), m = n0 = dX·strength. None
    /// if the window held none.
    pub fn initial_state(&self, condition: usize) -> Option<NiwPrior> {
        let (mu0, var) = self.x0_moments.get(condition)?.as_ref()?;
        let n0 = var.nrows() as f64 * self.config.strength;
        let phi = Mat::from_fn(var.nrows(), var.nrows(), |i, j| {
            if i == j { n0 * var[i] } else { 0.0 }
        });
        Some(NiwPrior {
            mu0: mu0.clone(),
            phi,
            m: n0,
            n0,
        })
    }
}

/// Applies the prior strength as the reference does: m, n0 and Φ times `strength`.
pub fn scale_prior(prior: &mut NiwPrior, strength: f64) {
    prior.m *= strength;
    prior.n0 *= strength;
    prior.phi *= faer::Scale(prior.m);
}

/// Groups whose priors [`ScaledPriors`] builds together (one pass over the GMM's moments).
const PRIOR_CHUNK: usize = 8;

/// The NIW priors of each run of `group_len` rows of `pts` under a GMM, scaled by `strength`;
/// none while the GMM is unfitted. Built `PRIOR_CHUNK` groups at a time into reused buffers,
/// so consecutive groups should be asked for in order.
pub struct ScaledPriors<'a> {
    batch: Option<GroupedInference<'a>>,
    strength: f64,
    bufs: Vec<NiwPrior>,
    /// First group held in `bufs`.
    start: Option<usize>,
}

impl<'a> ScaledPriors<'a> {
    pub fn new(
        gmm: &'a Gmm,
        pts: MatRef<'_, f64>,
        group_len: usize,
        strength: f64,
    ) -> Result<Self, GmmError> {
        let batch = if gmm.is_fitted() {
            Some(gmm.inference_grouped(pts, group_len)?)
        } else {
            None
        };
        let chunk = batch
            .as_ref()
            .map_or(0, |b| b.num_groups().min(PRIOR_CHUNK));
        let bufs = (0..chunk).map(|_| NiwPrior::zeros(gmm.dim())).collect();
        Ok(Self {
            batch,
            strength,
            bufs,
            start: None,
        })
    }

    /// The prior of group `g`, or None without a fitted GMM.
    pub fn get(&mut self, g: usize) -> Option<&NiwPrior> {
        let batch = self.batch.as_ref()?;
        let chunk = self.bufs.len();
        if self.start.is_none_or(|s| g < s || g >= s + chunk) {
            let start = (g / chunk) * chunk;
            let len = chunk.min(batch.num_groups() - start);
            batch.priors_into(start, &mut self.bufs[..len]);
            self.bufs[..len]
                .iter_mut()
                .for_each(|p| scale_prior(p, self.strength));
            self.start = Some(start);
        }
        Some(&self.bufs[g - self.start.expect("chunk computed")])
    }
}

/// Writes [x_t, u_t, x_{t+1}] into `out`.
fn write_transition(x: MatRef<'_, f64>, u: MatRef<'_, f64>, t: usize, mut out: ColMut<'_, f64>) {
    let (dx, du) = (x.ncols(), u.ncols());
    for j in 0..dx {
        out[j] = x[(t, j)];
        out[dx + du + j] = x[(t + 1, j)];
    }
    for j in 0..du {
        out[dx + j] = u[(t, j)];
    }
}

/// Mean and per-dimension variance (ddof 0, floored at 1e-6) of the first rows of `x`.
fn initial_moments(x: &[MatRef<'_, f64>]) -> (Col<f64>, Col<f64>) {
    let (n, dx) = (x.len() as f64, x[0].ncols());
    let mean = Col::from_fn(dx, |j| x.iter().map(|xi| xi[(0, j)]).sum::<f64>() / n);
    let var = Col::from_fn(dx, |j| {
        let v = x
            .iter()
            .map(|xi| (xi[(0, j)] - mean[j]).powi(2))
            .sum::<f64>()
            / n;
        v.max(INITIAL_STATE_VAR)
    });
    (mean, var)
}

/// Fits the dynamics of one condition from its N ≥ 2 samples (x: T × dX, u: T × dU each), with
/// the prior's GMM when it is fitted. `regularisation` is the ridge on the [x; u] block.
/// Runs sequentially (callers parallelise over conditions).
pub fn fit_dynamics(
    x: &[MatRef<'_, f64>],
    u: &[MatRef<'_, f64>],
    prior: &DynamicsPrior,
    condition: usize,
    regularisation: f64,
) -> Result<LinearDynamics, DynamicsError> {
    let n = x.len();
    if n < 2 {
        return Err(DynamicsError::TooFewSamples(n));
    }
    let (horizon, dx, du) = (
        x[0].nrows(),
        x[0].ncols(),
        u.first().map_or(0, |u| u.ncols()),
    );
    let bad = |xi: &MatRef<'_, f64>, ui: &MatRef<'_, f64>| {
        xi.nrows() != horizon || ui.nrows() != horizon || xi.ncols() != dx || ui.ncols() != du
    };
    if u.len() != n || horizon < 2 || x.iter().zip(u).any(|(xi, ui)| bad(xi, ui)) {
        return Err(DynamicsError::Shape(format!(
            "{n} x and {} u samples must all be T × dX, T × dU, T ≥ 2",
            u.len()
        )));
    }
    if prior.is_fitted() && prior.dims != Some((dx, du)) {
        return Err(DynamicsError::Shape(format!(
            "samples have dX = {dx}, dU = {du}, prior {:?}",
            prior.dims
        )));
    }
    let (dz, d) = (dx + du, 2 * dx + du);
    // Rows grouped by time step: row t·N + i is [x_t, u_t, x_{t+1}] of sample i.
    let mut pts = Mat::<f64>::zeros(n * (horizon - 1), d);
    for t in 0..horizon - 1 {
        for i in 0..n {
            write_transition(
                x[i],
                u[i],
                t,
                pts.as_mut().row_mut(t * n + i).transpose_mut(),
            );
        }
    }
    let mut priors = ScaledPriors::new(&prior.gmm, pts.as_ref(), n, prior.config.strength)?;
    let mut fit = ConditionalFit::new(n, d, dz);
    let mut fm = vec![Mat::zeros(dx, dz); horizon];
    let mut fv = vec![Col::zeros(dx); horizon];
    let mut dyn_covar = vec![Mat::zeros(dx, dx); horizon];
    for t in 0..horizon - 1 {
        let y = pts.as_ref().subrows(t * n, n);
        fit.fit(y, priors.get(t), regularisation)
            .map_err(|_| DynamicsError::NotPositiveDefinite { t })?;
        fm[t].copy_from(&fit.gain);
        fv[t].copy_from(&fit.bias);
        dyn_covar[t].copy_from(&fit.cov);
    }
    let (x0_mean, var) = initial_moments(x);
    let mut x0_cov = Mat::from_fn(dx, dx, |i, j| if i == j { var[i] } else { 0.0 });
    if let Some(p) = prior.initial_state(condition) {
        let nf = n as f64;
        let w = nf * p.m / (nf + p.m);
        x0_cov = Mat::from_fn(dx, dx, |i, j| {
            let dd = (x0_mean[i] - p.mu0[i]) * (x0_mean[j] - p.mu0[j]);
            (nf * x0_cov[(i, j)] + p.phi[(i, j)] + w * dd) / (nf + p.n0)
        });
    }
    Ok(LinearDynamics {
        dim_x: dx,
        dim_u: du,
        fm,
        fv,
        dyn_covar,
        x0_mean,
        x0_cov,
    })
}

/// [`fit_dynamics`] for every condition (index = position), conditions in parallel with rayon.
pub fn fit_dynamics_conditions(
    conditions: &[ConditionSamples<'_>],
    prior: &DynamicsPrior,
    regularisation: f64,
) -> Result<Vec<LinearDynamics>, DynamicsError> {
    conditions
        .par_iter()
        .enumerate()
        .map(|(m, c)| fit_dynamics(c.x, c.u, prior, m, regularisation))
        .collect()
}

#[cfg(test)]
mod tests;
