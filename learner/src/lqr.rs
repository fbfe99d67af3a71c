//! The LQR baseline controller for the TT-4: one linearisation of the simulator about the settled
//! rest pose on a base face, and the infinite-horizon discounted LQR of the paper's cost on it.
//!
//! Linearisation. The 96 state coordinates of a rigid-rod model are redundant (fixed rod
//! lengths, CoM-relative positions), so they cannot be perturbed one at a time. Instead (A, B, c)
//! of δx_{t+1} = A δx_t + B δu_t + c, δx = x − x_rest, δu = u − u_nom, is fitted by ridge least
//! squares to short rollouts of small random motor targets from the rest state (fixed seeds). The
//! ridge is scale-free (λ times each regressor's sum of squares) and shrinks unseen directions.
//!
//! Cost. The paper's cost −w v_com·h (h = world +x) is linear and has no minimum, so ½ δxᵀQδx +
//! ½ δuᵀRδu (diagonal) is added, and the cost-to-go is discounted by γ, which also keeps the
//! Riccati equation well posed on the neutral modes of a robot on the ground (yaw, drift). The
//! gains u = u_nom + K δx + k are stationary; actions are clamped to the rest-length window.
//!
//! It is weak by design: tipping onto the next face is a contact discontinuity that a model
//! fitted at rest cannot see. With the default weights it saturates about a third of the motors,
//! half-tips onto the open face ahead within 1 s and then creeps forward under its own feedback.

use anyhow::{Context, Result, anyhow, bail, ensure};
use faer::linalg::solvers::{DenseSolveCore, Solve};
use faer::{Col, Mat, Scale, Side};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};
use tt4_shared::controller::Controller;
use tt4_shared::cost::{CostParams, StepCost};
use tt4_shared::params::SimConfig;
use tt4_shared::sim::Simulator;
use tt4_shared::sim::start::HEADING;
use tt4_shared::state::{ACTION_DIM, REST_OFFSET, STATE_DIM, VEL_OFFSET};

/// How the linear model is fitted.
#[derive(Clone, Debug, PartialEq)]
pub struct FitOptions {
    /// Random-action rollouts from the rest state.
    pub rollouts: usize,
    /// Control steps per rollout.
    pub steps: usize,
    /// Standard deviation of the motor-target perturbation (m), i.i.d. per motor and step.
    pub action_std_m: f64,
    /// Ridge weight relative to each regressor's sum of squares.
    pub ridge: f64,
    /// Seed of the perturbations (the base is mixed in).
    pub seed: u64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            rollouts: 12,
            steps: 40,
            // 0.3 mm: the one-step residual grows in proportion to the perturbation (second-order
            // terms: 0.2 % at 0.3 mm, 4 % at 1.5 mm, 16 % at 6 mm), and the LQR of the cleaner fit
            // walks further (60 s means at γ 0.7: 0.96 m, 0.89 m, 0.5–0.65 m).
            action_std_m: 0.0003,
            ridge: 1e-4,
            seed: 0x4c51_5200,
        }
    }
}

/// Weights of the LQR cost −w_v v_com·h + ½ δxᵀQδx + ½ δuᵀRδu and its discount.
#[derive(Clone, Debug, PartialEq)]
pub struct LqrWeights {
    /// Reward per m/s of CoM velocity along the heading (the paper's cost).
    pub velocity_reward: f64,
    /// Q on the CoM-relative node positions (per m²).
    pub position: f64,
    /// Q on the node velocities (per (m/s)²).
    pub velocity: f64,
    /// Q on the motor rest lengths (per m²).
    pub rest_length: f64,
    /// R on the motor targets (per m²).
    pub action: f64,
    /// Discount γ of the cost-to-go per control step.
    pub discount: f64,
}

/// The defaults are the best of a sweep of 60 s evaluations from the six belt bases (Q 0–1,
/// R 0.1–100, γ 0.5–0.99): the regularisation on x only keeps P definite, R = 1 per m² is the
/// peak (0.7 → 0.76 m, 1 → 1.0 m, 1.5 → 0.83 m mean), and a short horizon (γ 0.5–0.7, 2–3
/// steps) does best because the model is only trusted near rest; γ ≥ 0.9 trusts the model's
/// long-range predictions and moves half as far or blows up.
impl Default for LqrWeights {
    fn default() -> Self {
        Self {
            velocity_reward: CostParams::default().velocity_weight,
            position: 1e-4,
            velocity: 1e-4,
            rest_length: 1e-4,
            action: 1.0,
            discount: 0.6,
        }
    }
}

/// δx_{t+1} = A δx_t + B δu_t + c about (x_rest, u_nom), with its one-step fit residual.
#[derive(Clone, Debug)]
pub struct LinearModel {
    pub a: Mat<f64>,
    pub b: Mat<f64>,
    pub c: Col<f64>,
    pub x_rest: Vec<f64>,
    /// Nominal motor target (m).
    pub u_nominal_m: f64,
    /// RMS one-step prediction error over the fit data, relative to the RMS of δx_{t+1}.
    pub relative_residual: f64,
}

/// Fits the linear model of the simulator about the rest pose on `base`.
pub fn fit_linear_model(config: &SimConfig, base: usize, opts: &FitOptions) -> Result<LinearModel> {
    let rest = Simulator::settled_on(config, base)?;
    let u_nom = config.robot.nominal_rest_length_m();
    let mut x_rest = vec![0.0; STATE_DIM];
    rest.write_state(&mut x_rest);
    let (dx, du, dz) = (STATE_DIM, ACTION_DIM, STATE_DIM + ACTION_DIM + 1);
    let n = opts.rollouts * opts.steps;
    let (mut z, mut y) = (Mat::zeros(n, dz), Mat::zeros(n, dx));
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ (base as u64).wrapping_mul(0x9e37_79b9));
    let normal = Normal::new(0.0, opts.action_std_m).context("action_std_m")?;
    let (mut x, mut u, mut row) = (vec![0.0; dx], vec![0.0; du], 0);
    for _ in 0..opts.rollouts {
        let mut sim = rest.clone();
        sim.write_state(&mut x);
        for _ in 0..opts.steps {
            for ui in &mut u {
                *ui = u_nom + normal.sample(&mut rng);
            }
            let dxs = x.iter().zip(&x_rest).map(|(xi, ri)| xi - ri);
            let regressors = dxs.chain(u.iter().map(|uj| uj - u_nom)).chain([1.0]);
            regressors.enumerate().for_each(|(i, v)| z[(row, i)] = v);
            if let Some(why) = sim.step_control(&u) {
                bail!("base {base}: the fit rollout blew up: {}", why.describe());
            }
            sim.write_state(&mut x);
            (0..dx).for_each(|i| y[(row, i)] = x[i] - x_rest[i]);
            row += 1;
        }
    }
    let mut gram = z.transpose() * &z;
    for i in 0..dz - 1 {
        gram[(i, i)] += opts.ridge * gram[(i, i)] + f64::MIN_POSITIVE;
    }
    let llt = gram
        .llt(Side::Lower)
        .map_err(|e| anyhow!("ridge normal equations: {e:?}"))?;
    let w = llt.solve(z.transpose() * &y);
    let resid = &y - &z * &w;
    let relative_residual = resid.norm_l2() / y.norm_l2().max(f64::MIN_POSITIVE);
    Ok(LinearModel {
        a: w.subrows(0, dx).transpose().to_owned(),
        b: w.subrows(dx, du).transpose().to_owned(),
        c: w.row(dz - 1).transpose().to_owned(),
        x_rest,
        u_nominal_m: u_nom,
        relative_residual,
    })
}

/// A discounted affine LQR problem: minimise Σ_t γ^t (½ xᵀQx + qᵀx + ½ uᵀRu) subject to
/// x_{t+1} = A x_t + B u_t + c.
#[derive(Clone, Debug)]
pub struct LqrProblem {
    pub a: Mat<f64>,
    pub b: Mat<f64>,
    pub c: Col<f64>,
    pub q: Mat<f64>,
    pub r: Mat<f64>,
    pub q_linear: Col<f64>,
    pub discount: f64,
}

/// Its solution: P of the Riccati equation, p of the value's linear term, the policy u = K x + k.
#[derive(Clone, Debug)]
pub struct LqrSolution {
    pub p: Mat<f64>,
    pub p_linear: Col<f64>,
    pub gain: Mat<f64>,
    pub feedforward: Col<f64>,
    /// Doubling iterations to convergence.
    pub iterations: usize,
}

impl LqrProblem {
    /// The TT-4 problem on `model` with the cost of `w` in δx = x − x_rest, δu = u − u_nom.
    pub fn tt4(model: &LinearModel, w: &LqrWeights) -> Self {
        let q = Mat::from_fn(STATE_DIM, STATE_DIM, |i, j| match i {
            _ if i != j => 0.0,
            _ if i < VEL_OFFSET => w.position,
            _ if i < REST_OFFSET => w.velocity,
            _ => w.rest_length,
        });
        let r = Mat::<f64>::identity(ACTION_DIM, ACTION_DIM) * Scale(w.action);
        let u_nominal = model.u_nominal_m;
        let step = StepCost {
            params: CostParams {
                velocity_weight: w.velocity_reward,
                ..CostParams::default()
            },
            heading: HEADING,
            u_nominal,
        };
        let d = step.derivatives(&[0.0; STATE_DIM], &[u_nominal; ACTION_DIM]);
        let (a, b, c) = (model.a.clone(), model.b.clone(), model.c.clone());
        let q_linear = Col::from_fn(STATE_DIM, |i| d.lx[i]);
        Self {
            a,
            b,
            c,
            q,
            r,
            q_linear,
            discount: w.discount,
        }
    }

    /// (√γA, √γB): the discounted problem is the undiscounted Riccati equation of these.
    fn scaled(&self) -> (Mat<f64>, Mat<f64>) {
        let s = Scale(self.discount.sqrt());
        (&self.a * s, &self.b * s)
    }

    /// P by the structured doubling algorithm (H_k = X_{2^k} of the Riccati iteration from
    /// X_0 = 0; quadratic convergence), then K = −(R + γBᵀPB)⁻¹ γBᵀPA, the value's linear term
    /// from (I − γ(A+BK)ᵀ) p = q + γ(A+BK)ᵀPc and k = −(R + γBᵀPB)⁻¹ γBᵀ(Pc + p).
    pub fn solve(&self) -> Result<LqrSolution> {
        let (n, m, gm) = (self.a.nrows(), self.b.ncols(), self.discount);
        let ok = self.a.shape() == (n, n) && self.b.nrows() == n && self.c.nrows() == n;
        let ok = ok && self.q.shape() == (n, n) && self.q_linear.nrows() == n;
        ensure!(ok && self.r.shape() == (m, m), "LQR problem shapes");
        ensure!(gm > 0.0 && gm <= 1.0, "discount {gm} must be in (0, 1]");
        let (ab, bb) = self.scaled();
        let not_pd = |what: &str| anyhow!("{what} is not positive definite");
        let r_llt = self.r.llt(Side::Lower).map_err(|_| not_pd("R"))?;
        let (mut ak, mut hk) = (ab.clone(), self.q.clone());
        let mut gk = &bb * r_llt.solve(bb.transpose());
        let eye = Mat::<f64>::identity(n, n);
        let mut iterations = 0;
        loop {
            iterations += 1;
            ensure!(iterations <= 64, "the Riccati doubling did not converge");
            let w = (&eye + &gk * &hk).partial_piv_lu();
            let (w_a, w_g) = (w.solve(&ak), w.solve(&gk));
            let h_next = symmetric(&hk + ak.transpose() * &hk * &w_a);
            gk = symmetric(&gk + &ak * &w_g * ak.transpose());
            ak = &ak * &w_a;
            let change = (&h_next - &hk).norm_max();
            hk = h_next;
            ensure!(hk.norm_max().is_finite(), "the Riccati doubling diverged");
            if change <= 1e-13 * hk.norm_max() {
                break;
            }
        }
        let p = hk;
        let huu = &self.r + bb.transpose() * &p * &bb;
        let huu_llt = huu.llt(Side::Lower).map_err(|_| not_pd("R + γBᵀPB"))?;
        let gain = -huu_llt.solve(bb.transpose() * &p * &ab);
        let closed_t = (&self.a + &self.b * &gain).transpose() * Scale(gm);
        let rhs = &self.q_linear + &closed_t * (&p * &self.c);
        let p_linear = (&eye - &closed_t).partial_piv_lu().solve(&rhs);
        let next = (&p * &self.c + &p_linear) * Scale(gm);
        let feedforward = -huu_llt.solve(self.b.transpose() * next);
        Ok(LqrSolution {
            p,
            p_linear,
            gain,
            feedforward,
            iterations,
        })
    }

    /// Relative residual max|P − (Q + ĀᵀPĀ − ĀᵀPB̄ (R + B̄ᵀPB̄)⁻¹ B̄ᵀPĀ)| / max|P|, Ā = √γA, B̄ = √γB.
    pub fn riccati_residual(&self, p: &Mat<f64>) -> f64 {
        let (ab, bb) = self.scaled();
        let huu = &self.r + bb.transpose() * p * &bb;
        let hux = bb.transpose() * p * &ab;
        let inv = huu.partial_piv_lu().inverse();
        let rhs = &self.q + ab.transpose() * p * &ab - hux.transpose() * inv * &hux;
        (p - rhs).norm_max() / p.norm_max()
    }
}

fn symmetric(m: Mat<f64>) -> Mat<f64> {
    (&m + m.transpose()) * Scale(0.5)
}

/// The gains of one base, shared by every controller built for it.
#[derive(Debug)]
pub struct LqrGains {
    pub model: LinearModel,
    pub weights: LqrWeights,
    pub solution: LqrSolution,
    /// K row-major (ACTION_DIM × STATE_DIM) and u_nom + k (m): the allocation-free control law.
    gain_rows: Vec<f64>,
    offset_m: Vec<f64>,
}

impl LqrGains {
    /// Fits the model on `base` and solves the LQR.
    pub fn build(cfg: &SimConfig, base: usize, fit: &FitOptions, w: &LqrWeights) -> Result<Self> {
        let model = fit_linear_model(cfg, base, fit)?;
        let solution = LqrProblem::tt4(&model, w)
            .solve()
            .with_context(|| format!("LQR on base {base}"))?;
        let gain = &solution.gain;
        let gain_rows = (0..ACTION_DIM * STATE_DIM).map(|e| gain[(e / STATE_DIM, e % STATE_DIM)]);
        let offset_m = (0..ACTION_DIM).map(|j| model.u_nominal_m + solution.feedforward[j]);
        let (gain_rows, offset_m) = (gain_rows.collect(), offset_m.collect());
        Ok(Self {
            model,
            weights: w.clone(),
            solution,
            gain_rows,
            offset_m,
        })
    }
}

/// The LQR baseline as a controller: u = u_nom + K (x − x_rest) + k, clamped to the window.
#[derive(Clone, Debug)]
pub struct LqrController {
    gains: Arc<LqrGains>,
    min_m: f64,
    max_m: f64,
}

type Cache = Mutex<HashMap<(String, usize), Arc<LqrGains>>>;

impl LqrController {
    /// The controller for `base` with the default fit and weights, built once per (config, base)
    /// in this process and cached.
    pub fn for_base(config: &SimConfig, base: usize) -> Result<Self> {
        static CACHE: OnceLock<Cache> = OnceLock::new();
        let key = (serde_json::to_string(config)?, base);
        let cache = CACHE.get_or_init(Default::default);
        let cached = cache.lock().expect("LQR cache").get(&key).cloned();
        let gains = match cached {
            Some(g) => g,
            None => {
                // Fitted outside the lock, so that bases are built in parallel.
                let (fit, w) = (FitOptions::default(), LqrWeights::default());
                let g = Arc::new(LqrGains::build(config, base, &fit, &w)?);
                let mut map = cache.lock().expect("LQR cache");
                map.entry(key).or_insert(g).clone()
            }
        };
        Ok(Self::with_gains(config, gains))
    }

    /// A controller running `gains`.
    pub fn with_gains(config: &SimConfig, gains: Arc<LqrGains>) -> Self {
        let robot = &config.robot;
        let (min_m, max_m) = (robot.rest_length_min_m, robot.rest_length_max_m);
        Self {
            gains,
            min_m,
            max_m,
        }
    }

    pub fn gains(&self) -> &LqrGains {
        &self.gains
    }
}

impl Controller for LqrController {
    fn name(&self) -> &str {
        "lqr"
    }

    fn act(&mut self, _t: usize, x: &[f64], _o: &[f64], _noise: &[f64], u: &mut [f64]) {
        let g = &*self.gains;
        for ((uj, row), offset) in u
            .iter_mut()
            .zip(g.gain_rows.chunks_exact(STATE_DIM))
            .zip(&g.offset_m)
        {
            let kx: f64 = row
                .iter()
                .zip(x)
                .zip(&g.model.x_rest)
                .map(|((k, xi), r)| k * (xi - r))
                .sum();
            let v = offset + kx;
            *uj = if v.is_finite() {
                v.clamp(self.min_m, self.max_m)
            } else {
                g.model.u_nominal_m
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tt4_gain_solves_its_riccati_equation() {
        let config = SimConfig::default();
        let (fit, w) = (FitOptions::default(), LqrWeights::default());
        let g = LqrGains::build(&config, 0, &fit, &w).unwrap();
        let fit_residual = g.model.relative_residual;
        assert!(fit_residual < 0.01, "fit residual {fit_residual}");
        let (pb, sol) = (LqrProblem::tt4(&g.model, &w), &g.solution);
        let res = pb.riccati_residual(&sol.p);
        assert!(res < 1e-8, "Riccati residual {res:e}");
        // K and k minimise the Q-function of (P, p), and p is its own fixed point.
        let gm = Scale(w.discount);
        let huu = &pb.r + pb.b.transpose() * &sol.p * &pb.b * gm;
        let grad_k = &huu * &sol.gain + pb.b.transpose() * &sol.p * &pb.a * gm;
        assert!(grad_k.norm_max() < 1e-8 * (&sol.p * &pb.a).norm_max());
        let next = &sol.p * &pb.c + &sol.p_linear;
        let grad_ff = &huu * &sol.feedforward + pb.b.transpose() * &next * gm;
        assert!(grad_ff.norm_max() < 1e-8 * next.norm_max());
        let closed = &pb.a + &pb.b * &sol.gain;
        let fixed = &pb.q_linear + closed.transpose() * &next * gm;
        assert!((&fixed - &sol.p_linear).norm_max() < 1e-8 * sol.p_linear.norm_max());
        let ev = (&closed * Scale(w.discount.sqrt())).eigenvalues().unwrap();
        let rho = ev.iter().map(|z| z.re.hypot(z.im)).fold(0.0, f64::max);
        assert!(rho < 1.0, "unstable discounted closed loop: {rho}");
    }

    /// Discounted cost of u = K x + k on the problem from x = 0 over `steps`.
    fn discounted_cost(pb: &LqrProblem, gain: &Mat<f64>, ff: &Col<f64>, steps: usize) -> f64 {
        let (mut x, mut total, mut disc) = (Col::<f64>::zeros(pb.a.nrows()), 0.0, 1.0);
        for _ in 0..steps {
            let u = gain * &x + ff;
            let quad = x.transpose() * &pb.q * &x + u.transpose() * &pb.r * &u;
            total += disc * (0.5 * quad + pb.q_linear.transpose() * &x);
            disc *= pb.discount;
            x = &pb.a * &x + &pb.b * &u + &pb.c;
        }
        total
    }

    #[test]
    fn synthetic_velocity_reward_moves_along_x() {
        // A damped body: x = [v_x, v_y, s], a shape coordinate s leaking into v_x; u pushes along
        // x and y and deforms s. Only v_x is rewarded.
        let pb = LqrProblem {
            a: faer::mat![[0.8, 0.0, 0.1], [0.0, 0.8, 0.0], [0.0, 0.05, 0.9]],
            b: faer::mat![[0.05, 0.02], [-0.03, 0.05], [0.1, 0.0]],
            c: faer::col![0.0, 0.01, -0.02],
            q: Mat::<f64>::identity(3, 3) * Scale(0.5),
            r: Mat::<f64>::identity(2, 2) * Scale(2.0),
            q_linear: faer::col![-1.0, 0.0, 0.0],
            discount: 0.95,
        };
        let sol = pb.solve().unwrap();
        assert!(pb.riccati_residual(&sol.p) < 1e-10);
        let (dt_s, mut pos_m, mut x) = (0.1, 0.0, Col::<f64>::zeros(3));
        for _ in 0..200 {
            x = &pb.a * &x + &pb.b * (&sol.gain * &x + &sol.feedforward) + &pb.c;
            pos_m += x[0] * dt_s;
        }
        assert!(pos_m > 1.0 && x[0] > 0.05, "moved {pos_m} m");
        // Optimal among its neighbours: perturbing any entry of k or K costs more.
        let best = discounted_cost(&pb, &sol.gain, &sol.feedforward, 1500);
        for eps in [1e-3, -1e-3] {
            for j in 0..2 {
                let mut ff = sol.feedforward.clone();
                ff[j] += eps;
                let cost = discounted_cost(&pb, &sol.gain, &ff, 1500);
                assert!(cost > best, "k[{j}] {eps:+}");
                for i in 0..3 {
                    let mut gain = sol.gain.clone();
                    gain[(j, i)] += eps;
                    let cost = discounted_cost(&pb, &gain, &sol.feedforward, 1500);
                    assert!(cost > best, "K[{j},{i}] {eps:+}");
                }
            }
        }
        assert!(best < discounted_cost(&pb, &Mat::zeros(2, 3), &Col::zeros(2), 1500));
    }

    #[test]
    fn tt4_controller_runs_ten_seconds_from_base_0() {
        let config = SimConfig::default();
        let mut c = LqrController::for_base(&config, 0).unwrap();
        let again = LqrController::for_base(&config, 0).unwrap();
        assert!(Arc::ptr_eq(&c.gains, &again.gains), "not cached");
        let mut sim = Simulator::settled_on(&config, 0).unwrap();
        let start = sim.com();
        let (mut x, mut u) = ([0.0; STATE_DIM], [0.0; ACTION_DIM]);
        let window = config.robot.rest_length_min_m..=config.robot.rest_length_max_m;
        for t in 0..100 {
            sim.write_state(&mut x);
            c.act(t, &x, &[], &[], &mut u);
            assert!(u.iter().all(|v| window.contains(v)), "t {t}: u");
            assert_eq!(sim.step_control(&u), None, "blew up at t = {t}");
        }
        let moved_m = sim.com()[0] - start[0];
        assert!(moved_m > 0.05, "moved {moved_m} m in 10 s");
    }
}
