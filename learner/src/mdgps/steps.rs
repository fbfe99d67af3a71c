//! The steps of [`super::Mdgps::iterate`] that prepare data for and call the kernels; the
//! iteration itself reads in mdgps.rs.

use super::Mdgps;
use crate::cost_expansion::{QuadraticCost, Samples, expand_cost};
use crate::dynamics::{ConditionSamples, DynamicsPrior};
use crate::dynamics::{LinearDynamics, fit_dynamics_conditions};
use crate::policy_fit::{PolicyPrior, fit_policy_linearisation};
use crate::sstep::{self, SStepReport};
use anyhow::{Context, Result, bail};
use faer::{Mat, MatRef};
use rayon::prelude::*;
use tt4_shared::linear_gaussian::LinearGaussian;
use tt4_shared::mlp::MlpScratch;
use tt4_shared::rollout::TrajectoryView;
use tt4_shared::state::{ACTION_DIM as DU, STATE_DIM as DX};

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

/// One condition's samples as contiguous row-major copies (row n·T + t), with the cost model.
pub(super) struct ConditionBatch {
    pub(super) n: usize,
    pub(super) x: Vec<f64>,
    pub(super) u: Vec<f64>,
    pub(super) o: Vec<f64>,
    pub(super) quadratic: QuadraticCost,
    /// True per-step costs, `cs[n·T + t]`.
    pub(super) cs: Vec<f64>,
    /// Mean over samples of Σ_t l_t.
    pub(super) mc_cost: f64,
}

impl ConditionBatch {
    pub(super) fn samples(&self, t_: usize) -> Samples<'_> {
        Samples::new(self.n, t_, DX, DU, &self.x, &self.u)
    }
    pub(super) fn x_refs(&self, t_: usize) -> Vec<MatRef<'_, f64>> {
        self.x
            .chunks_exact(t_ * DX)
            .map(|c| MatRef::from_row_major_slice(c, t_, DX))
            .collect()
    }
    pub(super) fn u_refs(&self, t_: usize) -> Vec<MatRef<'_, f64>> {
        self.u
            .chunks_exact(t_ * DU)
            .map(|c| MatRef::from_row_major_slice(c, t_, DU))
            .collect()
    }
}

impl Mdgps {
    /// Step 1: contiguous copies, the sample-averaged quadratic cost model and the true costs.
    pub(super) fn evaluate_cost(
        &self,
        samples: &[Vec<&dyn TrajectoryView>],
    ) -> Result<Vec<ConditionBatch>> {
        let (t_, d_o) = (self.config.horizon, self.obs.dim());
        if samples.len() != self.config.conditions.len() {
            bail!(
                "{} sample lists for {} conditions",
                samples.len(),
                self.config.conditions.len()
            );
        }
        let need = self.min_valid_samples();
        // Trajectory views need not be Sync (shared-memory samples): copy sequentially.
        let mut batch = Vec::with_capacity(samples.len());
        for (m, list) in samples.iter().enumerate() {
            if list.len() < need {
                bail!(
                    "condition {m} has {} valid samples; at least {need} needed",
                    list.len()
                );
            }
            let mut b = ConditionBatch {
                n: list.len(),
                x: Vec::with_capacity(list.len() * t_ * DX),
                u: Vec::with_capacity(list.len() * t_ * DU),
                o: Vec::with_capacity(list.len() * t_ * d_o),
                quadratic: QuadraticCost::zeros(0, DX, DU),
                cs: Vec::new(),
                mc_cost: 0.0,
            };
            for (i, s) in list.iter().enumerate() {
                let lens = (s.x().len(), s.u().len(), s.o().len());
                if lens != (t_ * DX, t_ * DU, t_ * d_o) {
                    bail!(
                        "condition {m} sample {i}: (x, u, o) lengths {lens:?} do not match \
                         T = {t_}, dO = {d_o}"
                    );
                }
                b.x.extend_from_slice(s.x());
                b.u.extend_from_slice(s.u());
                b.o.extend_from_slice(s.o());
            }
            batch.push(b);
        }
        batch.par_iter_mut().for_each(|b| {
            (b.quadratic, b.cs) = expand_cost(&self.cost, &b.samples(t_));
            b.mc_cost = b.cs.iter().sum::<f64>() / b.n as f64;
        });
        Ok(batch)
    }

    /// Step 2: the batch joins the window, the dynamics prior is refitted on the window, then
    /// each condition's dynamics are fitted to its batch.
    pub(super) fn fit_dynamics(&mut self, batch: &[ConditionBatch]) -> Result<Vec<LinearDynamics>> {
        let t_ = self.config.horizon;
        for (m, b) in batch.iter().enumerate() {
            for (x, u) in b.x_refs(t_).into_iter().zip(b.u_refs(t_)) {
                self.window.push(m, x.to_owned(), u.to_owned());
            }
        }
        let seed = self.seed(SEED_DYNAMICS_PRIOR, 0);
        let mut prior = DynamicsPrior::new(self.config.dynamics.prior, seed);
        let rows = self.window.all().count() * (t_ - 1);
        let fewest = batch.iter().map(|b| b.n).min().unwrap_or(0);
        let strength = self.config.dynamics.prior.strength;
        if prior_is_proper(rows, 2 * DX + DU, fewest, strength) {
            prior
                .update(&self.window)
                .context("dynamics prior (GMM) update")?;
        }
        let xs: Vec<Vec<MatRef<'_, f64>>> = batch.iter().map(|b| b.x_refs(t_)).collect();
        let us: Vec<Vec<MatRef<'_, f64>>> = batch.iter().map(|b| b.u_refs(t_)).collect();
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
        let (t_, d_o) = (self.config.horizon, self.obs.dim());
        let var = self.policy.variance();
        let pol_cov = Mat::from_fn(DU, DU, |i, j| if i == j { var[i] as f64 } else { 0.0 });
        let means: Vec<Mat<f64>> = batch
            .par_iter()
            .map(|b| {
                let rows = b.n * t_;
                let obs = MatRef::from_row_major_slice(&b.o, rows, d_o);
                let mut mu = Mat::<f64>::zeros(rows, DU);
                let mut scratch = MlpScratch::new(&self.policy, rows);
                self.policy.forward_batch(obs, &mut scratch, mu.as_mut());
                mu
            })
            .collect();
        let mus: Vec<Vec<MatRef<'_, f64>>> = batch
            .iter()
            .zip(&means)
            .map(|(b, mu)| (0..b.n).map(|i| mu.as_ref().subrows(i * t_, t_)).collect())
            .collect();
        let xs: Vec<Vec<MatRef<'_, f64>>> = batch.iter().map(|b| b.x_refs(t_)).collect();
        let config = self.config.policy_prior;
        let seed = self.seed(SEED_POLICY_PRIOR, 0);
        let mut prior = PolicyPrior::new(config, seed);
        let (all_x, all_mu) = (xs.concat(), mus.concat());
        let kept = all_x.len().min(config.max_samples);
        let fewest = batch.iter().map(|b| b.n).min().unwrap_or(0);
        if prior_is_proper(kept * t_, DX + DU, fewest, config.strength) {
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
        let (t_, d_o) = (self.config.horizon, self.obs.dim());
        let rows = b.n * t_;
        let obs = MatRef::from_row_major_slice(&b.o, rows, d_o);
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
        let ctg = crate::pi2::cost_to_go(&b.cs, b.n, t_);
        let (mut s, mut w) = (vec![0.0; b.n], vec![0.0; b.n]);
        let mut shift = Mat::<f64>::zeros(t_, DU);
        for t in 0..t_ {
            for n in 0..b.n {
                s[n] = ctg[n * t_ + t];
            }
            crate::pi2::softmax_weights(&s, temperatures[t], &mut w);
            for n in 0..b.n {
                let row = n * t_ + t;
                for j in 0..DU {
                    shift[(t, j)] += w[n] * (b.u[row * DU + j] - pi[(row, j)]);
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
        let (t_, d_o) = (self.config.horizon, self.obs.dim());
        let total: usize = batch.iter().map(|b| b.n * t_).sum();
        let mut obs = Mat::<f64>::zeros(total, d_o);
        let mut mean = Mat::<f64>::zeros(total, DU);
        let mut precision = Vec::with_capacity(total);
        let (zeros, mut u) = ([0.0; DU], [0.0; DU]);
        let mut r = 0;
        for (m, (b, lg)) in batch.iter().zip(controllers).enumerate() {
            for i in 0..b.n {
                for t in 0..t_ {
                    let row = i * t_ + t;
                    match shift.map(|s| &s[m]) {
                        Some(PolicyShift { mean: pi, delta }) => {
                            for j in 0..DU {
                                mean[(r, j)] = pi[(row, j)] + delta[(t, j)];
                            }
                        }
                        None => {
                            lg.act(t, &b.x[row * DX..(row + 1) * DX], &zeros, &mut u);
                            for j in 0..DU {
                                mean[(r, j)] = u[j];
                            }
                        }
                    }
                    for j in 0..d_o {
                        obs[(r, j)] = b.o[row * d_o + j];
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
