//! The steps of [`super::Mdgps::iterate`] that prepare data for and call the kernels; the
//! iteration itself reads in mdgps.rs.

use super::Mdgps;
use crate::cost_expansion::{QuadraticCost, expand_cost};
use crate::dynamics::{ConditionSamples, DynamicsPrior};
use crate::dynamics::{LinearDynamics, fit_dynamics_conditions};
use crate::policy_fit::{PolicyPrior, fit_policy_linearisation};
use crate::samples::SampleStore;
use crate::sstep::{self, SStepReport};
use anyhow::{Context, Result, bail};
use faer::{Mat, MatRef};
use rayon::prelude::*;
use tt4_shared::linear_gaussian::LinearGaussian;
use tt4_shared::mlp::MlpScratch;
use tt4_shared::state::ACTION_DIM as DU;

/// Seed domains, so that e.g. the S-step shuffle never equals a GMM seed.
pub(super) const SEED_POLICY_INIT: u64 = 0x5eed_0001;
pub(super) const SEED_DYNAMICS_PRIOR: u64 = 0x5eed_0002;
pub(super) const SEED_POLICY_PRIOR: u64 = 0x5eed_0003;
pub(super) const SEED_S_STEP: u64 = 0x5eed_0004;

/// Whether a GMM fitted to `rows` points of dimension `dim` gives a usable NIW prior for fits on
/// `n` samples: its pseudo-count n0 = strength·(rows − 2 − dim)/rows (docs/algorithm.md, "GMM and
/// NIW prior") is negative below dim + 2 rows, and the posterior covariance
/// (N·S + Φ + …)/(N + n0) is only meaningful while N + n0 is worth at least one sample. Otherwise
/// the fits use the samples and ridge alone.
pub(super) fn prior_is_proper(rows: usize, dim: usize, n: usize, strength: f64) -> bool {
    let n0 = strength * (rows as f64 - 2.0 - dim as f64) / rows.max(1) as f64;
    n as f64 + n0 >= 1.0
}

/// One condition's PI² update of the policy (PIGPS): the S-step targets are `mean + delta`.
pub(super) struct PolicyShift {
    /// π(o) at the condition's sample rows (n·T × dU), by the policy that drew them.
    pub(super) mean: Mat<f64>,
    /// Δ_t (T × dU), see [`Mdgps::pi2_shift`].
    pub(super) delta: Mat<f64>,
}

/// One condition's samples, borrowed from its store, with their cost model.
pub(super) struct ConditionBatch<'a> {
    pub(super) samples: &'a SampleStore,
    pub(super) quadratic: QuadraticCost,
    /// True per-step costs, `cs[n·T + t]`.
    pub(super) cs: Vec<f64>,
    /// Mean over samples of Σ_t l_t.
    pub(super) mc_cost: f64,
}

impl ConditionBatch<'_> {
    /// Number of samples.
    pub(super) fn n(&self) -> usize {
        self.samples.len()
    }
}

impl Mdgps {
    /// Step 1: the sample-averaged quadratic cost model and the true costs of each condition's
    /// samples, read in place from its store.
    pub(super) fn evaluate_cost<'a>(
        &self,
        stores: &'a [SampleStore],
    ) -> Result<Vec<ConditionBatch<'a>>> {
        let (t_, d_o) = (self.config.horizon, self.observation_space().dim());
        if stores.len() != self.config.conditions.len() {
            bail!(
                "{} sample stores for {} conditions",
                stores.len(),
                self.config.conditions.len()
            );
        }
        let need = self.min_valid_samples();
        for (m, s) in stores.iter().enumerate() {
            if (s.horizon(), s.dim_o()) != (t_, d_o) {
                bail!(
                    "condition {m}: samples of T = {}, dO = {} for T = {t_}, dO = {d_o}",
                    s.horizon(),
                    s.dim_o()
                );
            }
            if s.plan_dim() != self.plan_dim() {
                bail!(
                    "condition {m}: samples of planning state {} for {} (dynamics.previous_command)",
                    s.plan_dim(),
                    self.plan_dim()
                );
            }
            if s.len() < need {
                bail!(
                    "condition {m} has {} valid samples; at least {need} needed",
                    s.len()
                );
            }
        }
        Ok(stores
            .par_iter()
            .map(|s| {
                let (quadratic, cs) = expand_cost(&self.cost, &s.xu());
                let quadratic = quadratic.extended_to(s.plan_dim());
                let mc_cost = cs.iter().sum::<f64>() / s.len() as f64;
                ConditionBatch {
                    samples: s,
                    quadratic,
                    cs,
                    mc_cost,
                }
            })
            .collect())
    }

    /// Step 1, risk-averse (`c_step.worst_fraction` < 1): each condition's costliest samples,
    /// the share `worst_fraction` of them rounded up and at least [`Self::min_valid_samples`],
    /// for steps 2–6 to plan for; None when that is every sample. Ties keep the earlier sample,
    /// so the choice depends on the samples alone.
    pub(super) fn worst_samples(&self, batch: &[ConditionBatch]) -> Option<Vec<SampleStore>> {
        let f = self.config.c_step.worst_fraction;
        if f >= 1.0 {
            return None;
        }
        let t_ = self.config.horizon;
        Some(
            batch
                .iter()
                .map(|b| {
                    let n = b.n();
                    let k = ((f * n as f64).ceil() as usize).clamp(self.min_valid_samples(), n);
                    let totals: Vec<f64> = b.cs.chunks(t_).map(|c| c.iter().sum()).collect();
                    let mut order: Vec<usize> = (0..n).collect();
                    order.sort_by(|&i, &j| totals[j].total_cmp(&totals[i]).then(i.cmp(&j)));
                    let mut keep = vec![false; n];
                    order[..k].iter().for_each(|&i| keep[i] = true);
                    let mut worst = b.samples.clone();
                    worst.retain(|i| keep[i]);
                    worst
                })
                .collect(),
        )
    }

    /// Step 2: the batch joins the window, the dynamics prior is refitted on the window, then
    /// each condition's dynamics are fitted to its batch.
    pub(super) fn fit_dynamics(&mut self, batch: &[ConditionBatch]) -> Result<Vec<LinearDynamics>> {
        let (t_, dp) = (self.config.horizon, self.plan_dim());
        for (m, b) in batch.iter().enumerate() {
            for (x, u) in b.samples.x_plan_refs().into_iter().zip(b.samples.u_refs()) {
                self.window.push(m, x.to_owned(), u.to_owned());
            }
        }
        let seed = self.seed(SEED_DYNAMICS_PRIOR, 0);
        let mut prior = DynamicsPrior::new(self.config.dynamics.prior, seed);
        let rows = self.window.all().count() * (t_ - 1);
        let fewest = batch.iter().map(ConditionBatch::n).min().unwrap_or(0);
        let strength = self.config.dynamics.prior.strength;
        if prior_is_proper(rows, 2 * dp + DU, fewest, strength) {
            prior
                .update(&self.window)
                .context("dynamics prior (GMM) update")?;
        }
        let xs: Vec<Vec<MatRef<'_, f64>>> = batch.iter().map(|b| b.samples.x_plan_refs()).collect();
        let us: Vec<Vec<MatRef<'_, f64>>> = batch.iter().map(|b| b.samples.u_refs()).collect();
        let conds: Vec<ConditionSamples> = xs
            .iter()
            .zip(&us)
            .map(|(x, u)| ConditionSamples { x, u })
            .collect();
        fit_dynamics_conditions(&conds, &prior, self.config.dynamics.regularisation)
            .context("dynamics fit")
    }

    /// Step 4: π̄_m = the policy linearised around condition m's samples.
    pub(super) fn linearise_policy(&self, batch: &[ConditionBatch]) -> Result<Vec<LinearGaussian>> {
        let t_ = self.config.horizon;
        let var = self.policy.variance();
        let pol_cov = Mat::from_fn(DU, DU, |i, j| if i == j { var[i] as f64 } else { 0.0 });
        let means: Vec<Mat<f64>> = batch.par_iter().map(|b| self.policy_means(b)).collect();
        let mus: Vec<Vec<MatRef<'_, f64>>> = batch
            .iter()
            .zip(&means)
            .map(|(b, mu)| {
                (0..b.n())
                    .map(|i| mu.as_ref().subrows(i * t_, t_))
                    .collect()
            })
            .collect();
        let xs: Vec<Vec<MatRef<'_, f64>>> = batch.iter().map(|b| b.samples.x_plan_refs()).collect();
        let config = self.config.policy_prior;
        let seed = self.seed(SEED_POLICY_PRIOR, 0);
        let mut prior = PolicyPrior::new(config, seed);
        let (all_x, all_mu) = (xs.concat(), mus.concat());
        let kept = all_x.len().min(config.max_samples);
        let fewest = batch.iter().map(ConditionBatch::n).min().unwrap_or(0);
        if prior_is_proper(kept * t_, self.plan_dim() + DU, fewest, config.strength) {
            prior
                .update(&all_x, &all_mu)
                .context("policy prior (GMM) update")?;
        }
        (0..batch.len())
            .into_par_iter()
            .map(|m| {
                fit_policy_linearisation(&xs[m], &mus[m], pol_cov.as_ref(), &prior)
                    .with_context(|| format!("policy linearisation of condition {m}"))
            })
            .collect()
    }

    /// π(o) of every sample row of a batch (rows n·T + t).
    pub(super) fn policy_means(&self, b: &ConditionBatch) -> Mat<f64> {
        let (t_, d_o) = (self.config.horizon, self.observation_space().dim());
        let rows = b.n() * t_;
        let obs = MatRef::from_row_major_slice(b.samples.o(), rows, d_o);
        let mut out = Mat::<f64>::zeros(rows, DU);
        let mut scratch = MlpScratch::new(&self.policy, rows);
        self.policy.forward_batch(obs, &mut scratch, out.as_mut());
        out
    }

    /// The PI² update of the policy's mean at each step (T × dU): Δ_t = Σ_j p_jt (u_jt − π(o_jt)),
    /// the exploration noise of the samples weighted by the softmax of their cost-to-go at the
    /// temperatures PI² chose — exactly PI²'s feed-forward update, with no linearisation error.
    pub(super) fn pi2_shift(&self, b: &ConditionBatch, temperatures: &[f64]) -> PolicyShift {
        let t_ = self.config.horizon;
        let pi = self.policy_means(b);
        let ctg = crate::pi2::cost_to_go(&b.cs, b.n(), t_);
        let (mut s, mut w) = (vec![0.0; b.n()], vec![0.0; b.n()]);
        let mut shift = Mat::<f64>::zeros(t_, DU);
        for t in 0..t_ {
            for n in 0..b.n() {
                s[n] = ctg[n * t_ + t];
            }
            crate::pi2::softmax_weights(&s, temperatures[t], &mut w);
            for n in 0..b.n() {
                let row = n * t_ + t;
                for j in 0..DU {
                    shift[(t, j)] += w[n] * (b.samples.u()[row * DU + j] - pi[(row, j)]);
                }
            }
        }
        PolicyShift {
            mean: pi,
            delta: shift,
        }
    }

    /// Step 7 (and 3): fit the policy to targets μ at every sample state with precision Σ_t⁻¹ of
    /// `controllers`: μ = K_t x + k_t of the controllers, or with `shift` (PIGPS) the policy's
    /// own mean moved by the PI² shift, μ = π(o) + Δ_t. `pass` separates the seeds of the two
    /// S-steps of iteration 0.
    pub(super) fn s_step(
        &mut self,
        batch: &[ConditionBatch],
        controllers: &[LinearGaussian],
        shift: Option<&[PolicyShift]>,
        pass: u64,
    ) -> SStepReport {
        let (t_, d_o, dp) = (
            self.config.horizon,
            self.observation_space().dim(),
            self.plan_dim(),
        );
        let total: usize = batch.iter().map(|b| b.n() * t_).sum();
        let mut obs = Mat::<f64>::zeros(total, d_o);
        let mut mean = Mat::<f64>::zeros(total, DU);
        let mut precision = Vec::with_capacity(total);
        let (zeros, mut u) = ([0.0; DU], [0.0; DU]);
        let mut r = 0;
        for (m, (b, lg)) in batch.iter().zip(controllers).enumerate() {
            for i in 0..b.n() {
                for t in 0..t_ {
                    let row = i * t_ + t;
                    match shift.map(|s| &s[m]) {
                        Some(PolicyShift { mean: pi, delta }) => {
                            for j in 0..DU {
                                mean[(r, j)] = pi[(row, j)] + delta[(t, j)];
                            }
                        }
                        None => {
                            let x = &b.samples.x_plan()[row * dp..(row + 1) * dp];
                            lg.act(t, x, &zeros, &mut u);
                            for j in 0..DU {
                                mean[(r, j)] = u[j];
                            }
                        }
                    }
                    for j in 0..d_o {
                        obs[(r, j)] = b.samples.o()[row * d_o + j];
                    }
                    precision.push(lg.inv_cov()[t].as_ref());
                    r += 1;
                }
            }
        }
        let seed = self.seed(SEED_S_STEP, pass);
        sstep::s_step(
            &mut self.policy,
            obs.as_ref(),
            mean.as_ref(),
            &precision,
            &self.config.s_step,
            seed,
        )
    }
}
