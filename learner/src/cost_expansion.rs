//! Quadratic expansion of the per-step cost around the samples, averaged over samples
//! (cbfinn/gps `Algorithm._eval_cost`; docs/algorithm.md, "Cost expansion").
//!
//! For each sample n and step t the cost is expanded at ŷ = [x; u] with gradient g and Hessian H,
//! then re-expressed about the origin: C = H, c = g − Hŷ, c0 = l − gᵀŷ + ½ŷᵀHŷ. The model the LQG
//! consumes is the mean over samples, so for a cost that is exactly quadratic (like
//! [`StepCost`]) it reproduces l(x, u) everywhere.

use crate::lqg::TrajectoryMarginals;
use faer::linalg::matmul::matmul;
use faer::{Accum, Col, ColRef, Mat, Par, unzip, zip};
use tt4_shared::cost::StepCost;

/// A borrowed batch of N sampled trajectories of T steps.
///
/// `x[(n·T + t)·dX + i]` is state component i of sample n at step t; `u` likewise with dU.
#[derive(Clone, Copy, Debug)]
pub struct Samples<'a> {
    pub count: usize,
    pub horizon: usize,
    pub dim_x: usize,
    pub dim_u: usize,
    pub x: &'a [f64],
    pub u: &'a [f64],
}

impl<'a> Samples<'a> {
    /// Wraps flat state and action arrays; panics if their lengths do not match the dimensions.
    pub fn new(
        count: usize,
        horizon: usize,
        dim_x: usize,
        dim_u: usize,
        x: &'a [f64],
        u: &'a [f64],
    ) -> Self {
        assert_eq!(x.len(), count * horizon * dim_x, "state array length");
        assert_eq!(u.len(), count * horizon * dim_u, "action array length");
        Self {
            count,
            horizon,
            dim_x,
            dim_u,
            x,
            u,
        }
    }

    /// State of sample n at step t.
    pub fn state(&self, n: usize, t: usize) -> &'a [f64] {
        let o = (n * self.horizon + t) * self.dim_x;
        &self.x[o..o + self.dim_x]
    }

    /// Action of sample n at step t.
    pub fn action(&self, n: usize, t: usize) -> &'a [f64] {
        let o = (n * self.horizon + t) * self.dim_u;
        &self.u[o..o + self.dim_u]
    }
}

/// A time-varying quadratic cost model
/// l_t(x, u) ≈ l0_t + lx_tᵀx + lu_tᵀu + ½xᵀ lxx_t x + uᵀ lux_t x + ½uᵀ luu_t u,
/// expressed about the origin (not about a nominal trajectory), for t in 0..T.
///
/// The LQG consumes any value of this type; it does not need to come from [`expand_cost`].
#[derive(Clone, Debug)]
pub struct QuadraticCost {
    pub horizon: usize,
    pub dim_x: usize,
    pub dim_u: usize,
    /// dX × dX, symmetric (the LQG reads only its lower triangle).
    pub lxx: Vec<Mat<f64>>,
    /// dU × dX.
    pub lux: Vec<Mat<f64>>,
    /// dU × dU, symmetric (the LQG reads only its lower triangle).
    pub luu: Vec<Mat<f64>>,
    pub lx: Vec<Col<f64>>,
    pub lu: Vec<Col<f64>>,
    pub l0: Vec<f64>,
}

impl QuadraticCost {
    /// The zero cost.
    pub fn zeros(horizon: usize, dim_x: usize, dim_u: usize) -> Self {
        Self {
            horizon,
            dim_x,
            dim_u,
            lxx: vec![Mat::zeros(dim_x, dim_x); horizon],
            lux: vec![Mat::zeros(dim_u, dim_x); horizon],
            luu: vec![Mat::zeros(dim_u, dim_u); horizon],
            lx: vec![Col::zeros(dim_x); horizon],
            lu: vec![Col::zeros(dim_u); horizon],
            l0: vec![0.0; horizon],
        }
    }

    /// The same cost on a state extended to `dim_x` components that it does not depend on (the
    /// planning state of `dynamics.previous_command`): zero rows and columns appended.
    pub fn extended_to(mut self, dim_x: usize) -> Self {
        assert!(dim_x >= self.dim_x, "a cost's state can only grow");
        if dim_x == self.dim_x {
            return self;
        }
        let (old, du) = (self.dim_x, self.dim_u);
        let grow = |m: &Mat<f64>, rows: usize| {
            Mat::from_fn(rows, dim_x, |i, j| {
                if j < old && i < m.nrows() {
                    m[(i, j)]
                } else {
                    0.0
                }
            })
        };
        for t in 0..self.horizon {
            self.lxx[t] = grow(&self.lxx[t], dim_x);
            self.lux[t] = grow(&self.lux[t], du);
            self.lx[t] = Col::from_fn(dim_x, |i| if i < old { self.lx[t][i] } else { 0.0 });
        }
        self.dim_x = dim_x;
        self
    }

    /// The model's value at (x, u) and step t.
    pub fn value(&self, t: usize, x: &[f64], u: &[f64]) -> f64 {
        let (x, u) = (ColRef::from_slice(x), ColRef::from_slice(u));
        let linear = self.lx[t].transpose() * x + self.lu[t].transpose() * u;
        let quad = 0.5 * (x.transpose() * &self.lxx[t] * x)
            + u.transpose() * &self.lux[t] * x
            + 0.5 * (u.transpose() * &self.luu[t] * u);
        self.l0[t] + linear + quad
    }
}

impl QuadraticCost {
    /// Lower triangle of s·C_t + e·M_t into `q` ((dX+dU)²), where C_t = [[lxx, luxᵀ], [lux, luu]]
    /// and M_t is an optional extra term (the LQG's KL penalty). Column by column, so the inner
    /// loops run over contiguous memory; the strict upper triangle of `q` is left stale.
    pub(crate) fn joint_lower_into(
        &self,
        t: usize,
        s: f64,
        pen: Option<(&Mat<f64>, f64)>,
        q: &mut Mat<f64>,
    ) {
        let (cost, nx, nz) = (self, self.dim_x, self.dim_x + self.dim_u);
        for j in 0..nz {
            let qc = &mut q.col_as_slice_mut(j)[j..];
            // The C_t column from the diagonal down: [lxx; lux] for j < dX, luu for j ≥ dX.
            let (head, tail): (&[f64], &[f64]) = if j < nx {
                (
                    &cost.lxx[t].col_as_slice(j)[j..],
                    cost.lux[t].col_as_slice(j),
                )
            } else {
                (&cost.luu[t].col_as_slice(j - nx)[j - nx..], &[])
            };
            let (qh, qt) = qc.split_at_mut(head.len());
            match pen {
                Some((m, e)) => {
                    let (mh, mt) = m.col_as_slice(j)[j..].split_at(head.len());
                    axpby(qh, head, s, mh, e);
                    axpby(qt, tail, s, mt, e);
                }
                None => {
                    qh.iter_mut().zip(head).for_each(|(qi, ci)| *qi = s * ci);
                    qt.iter_mut().zip(tail).for_each(|(qi, ci)| *qi = s * ci);
                }
            }
        }
    }

    /// The Laplace (expected-cost) estimate E\[l_t\] = l0 + ½tr(Σ_t C_t) + ½μ_tᵀC_tμ_t + μ_tᵀc_t
    /// per step under state-action marginals, exact for this quadratic model (docs/algorithm.md,
    /// "Expected cost").
    pub fn expected_per_step(&self, marginals: &TrajectoryMarginals) -> Vec<f64> {
        let (nx, nu) = (self.dim_x, self.dim_u);
        (0..self.horizon)
            .map(|t| {
                let (mu, s) = (&marginals.mu[t], &marginals.sigma[t]);
                let (lxx, lux, luu) = (&self.lxx[t], &self.lux[t], &self.luu[t]);
                // E[z_i z_j] = Σ_ij + μ_i μ_j, block by block (lux enters twice, as lux and luxᵀ).
                let second = |i: usize, j: usize| s[(i, j)] + mu[i] * mu[j];
                let mut v = self.l0[t];
                for j in 0..nx {
                    v += self.lx[t][j] * mu[j];
                    for i in 0..nx {
                        v += 0.5 * lxx[(i, j)] * second(i, j);
                    }
                    for a in 0..nu {
                        v += lux[(a, j)] * second(nx + a, j);
                    }
                }
                for b in 0..nu {
                    v += self.lu[t][b] * mu[nx + b];
                    for a in 0..nu {
                        v += 0.5 * luu[(a, b)] * second(nx + a, nx + b);
                    }
                }
                v
            })
            .collect()
    }
}

/// q = s·c + e·m, elementwise over equal-length slices.
fn axpby(q: &mut [f64], c: &[f64], s: f64, m: &[f64], e: f64) {
    for ((qi, ci), mi) in q.iter_mut().zip(c).zip(m) {
        *qi = s * ci + e * mi;
    }
}

/// Derivatives of a step cost at one point; every field is overwritten by
/// [`LocalCost::expand_at`].
#[derive(Clone, Debug)]
pub struct PointDerivatives {
    pub lx: Col<f64>,
    pub lu: Col<f64>,
    pub lxx: Mat<f64>,
    pub lux: Mat<f64>,
    pub luu: Mat<f64>,
}

impl PointDerivatives {
    pub fn zeros(dim_x: usize, dim_u: usize) -> Self {
        Self {
            lx: Col::zeros(dim_x),
            lu: Col::zeros(dim_u),
            lxx: Mat::zeros(dim_x, dim_x),
            lux: Mat::zeros(dim_u, dim_x),
            luu: Mat::zeros(dim_u, dim_u),
        }
    }
}

/// A per-step cost with exact first and second derivatives.
pub trait LocalCost {
    /// Returns l_t(x, u) and overwrites every entry of `d` with its derivatives at (x, u).
    fn expand_at(&self, t: usize, x: &[f64], u: &[f64], d: &mut PointDerivatives) -> f64;

    /// [`Self::expand_at`] for a sample whose first state is `x0` (a cost that depends on where
    /// the rollout started, like the belt heading, overrides this).
    fn expand_sample_at(
        &self,
        _x0: &[f64],
        t: usize,
        x: &[f64],
        u: &[f64],
        d: &mut PointDerivatives,
    ) -> f64 {
        self.expand_at(t, x, u, d)
    }
}

impl LocalCost for StepCost {
    /// The TT-4 cost is time-invariant, linear in x, with luu = 2 w_u I and lxx = lux = 0.
    fn expand_at(&self, _t: usize, x: &[f64], u: &[f64], d: &mut PointDerivatives) -> f64 {
        let der = self.derivatives(x, u);
        assert!(
            d.lx.nrows() == der.lx.len() && d.lu.nrows() == der.lu.len(),
            "StepCost dims"
        );
        for (i, v) in der.lx.iter().enumerate() {
            d.lx[i] = *v;
        }
        for (j, v) in der.lu.iter().enumerate() {
            d.lu[j] = *v;
        }
        d.lxx.fill(0.0);
        d.lux.fill(0.0);
        d.luu.fill(0.0);
        for j in 0..d.luu.nrows() {
            d.luu[(j, j)] = der.luu_diag;
        }
        self.value(x, u)
    }
}

/// The sample-averaged quadratic model of `cost` (docs/algorithm.md, "Cost expansion"), plus the
/// true per-sample costs
/// `costs[n·T + t]` (the `cs` array PI² and the Monte-Carlo step rule use).
pub fn expand_cost<C: LocalCost + ?Sized>(
    cost: &C,
    samples: &Samples,
) -> (QuadraticCost, Vec<f64>) {
    let (nx, nu, horizon) = (samples.dim_x, samples.dim_u, samples.horizon);
    let mut q = QuadraticCost::zeros(horizon, nx, nu);
    let mut costs = vec![0.0; samples.count * horizon];
    let mut d = PointDerivatives::zeros(nx, nu);
    let (mut hx, mut hu) = (Col::<f64>::zeros(nx), Col::<f64>::zeros(nu));
    let w = 1.0 / samples.count as f64;
    let acc = |dst: &mut Mat<f64>, src: &Mat<f64>| {
        zip!(dst.as_mut(), src.as_ref()).for_each(|unzip!(a, b)| *a += w * *b);
    };
    for t in 0..horizon {
        for n in 0..samples.count {
            let (xs, us) = (samples.state(n, t), samples.action(n, t));
            let l = cost.expand_sample_at(samples.state(n, 0), t, xs, us, &mut d);
            costs[n * horizon + t] = l;
            let (x, u) = (ColRef::from_slice(xs), ColRef::from_slice(us));
            // Hŷ in blocks: hx = lxx x + luxᵀ u, hu = lux x + luu u.
            matmul(hx.as_mut(), Accum::Replace, &d.lxx, x, 1.0, Par::Seq);
            matmul(hx.as_mut(), Accum::Add, d.lux.transpose(), u, 1.0, Par::Seq);
            matmul(hu.as_mut(), Accum::Replace, &d.lux, x, 1.0, Par::Seq);
            matmul(hu.as_mut(), Accum::Add, &d.luu, u, 1.0, Par::Seq);
            let g_y = d.lx.transpose() * x + d.lu.transpose() * u;
            let y_h_y = x.transpose() * &hx + u.transpose() * &hu;
            q.l0[t] += w * (l - g_y + 0.5 * y_h_y);
            zip!(q.lx[t].as_mut(), d.lx.as_ref(), hx.as_ref())
                .for_each(|unzip!(c, g, h)| *c += w * (*g - *h));
            zip!(q.lu[t].as_mut(), d.lu.as_ref(), hu.as_ref())
                .for_each(|unzip!(c, g, h)| *c += w * (*g - *h));
            acc(&mut q.lxx[t], &d.lxx);
            acc(&mut q.lux[t], &d.lux);
            acc(&mut q.luu[t], &d.luu);
        }
    }
    (q, costs)
}

mod training;
pub use training::{TrainingCost, spin_about_vertical};

#[cfg(test)]
mod tests;
