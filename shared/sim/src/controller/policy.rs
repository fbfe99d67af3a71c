//! Controllers that run learned policies: the global MLP policy π_θ(u|o) = N(f_θ(o), diag σ²) and a
//! time-varying linear-Gaussian controller.

use super::Controller;
use crate::linear_gaussian::LinearGaussian;
use crate::mlp::{MlpPolicy, MlpScratch};

/// The global policy as a controller. With `noise_scale` 0 it acts with its mean (evaluation); with
/// 1 it samples N(f_θ(o), diag σ²) from the rollout's noise (on-policy sampling).
pub struct PolicyController {
    policy: MlpPolicy,
    scratch: MlpScratch,
    std: Vec<f64>,
    noise_scale: f64,
}

impl PolicyController {
    /// The deterministic (mean) controller.
    pub fn new(policy: MlpPolicy) -> Self {
        Self::with_noise(policy, 0.0)
    }

    /// A controller sampling with `noise_scale` times the policy's standard deviation.
    pub fn with_noise(policy: MlpPolicy, noise_scale: f64) -> Self {
        let scratch = MlpScratch::new(&policy, 1);
        let std = policy
            .variance()
            .iter()
            .map(|&v| (v as f64).sqrt())
            .collect();
        Self {
            policy,
            scratch,
            std,
            noise_scale,
        }
    }

    pub fn policy(&self) -> &MlpPolicy {
        &self.policy
    }
}

impl Controller for PolicyController {
    fn name(&self) -> &str {
        "policy"
    }
    fn act(&mut self, _t: usize, _x: &[f64], o: &[f64], noise: &[f64], u: &mut [f64]) {
        self.policy.forward(o, &mut self.scratch, u);
        if self.noise_scale != 0.0 {
            for ((ui, s), n) in u.iter_mut().zip(&self.std).zip(noise) {
                *ui += self.noise_scale * s * n;
            }
        }
    }
}

/// A local linear-Gaussian controller u_t ~ N(K_t x_t + k_t, Σ_t); past its horizon it holds the
/// last time step's law.
pub struct LinearGaussianController {
    pub law: LinearGaussian,
}

impl Controller for LinearGaussianController {
    fn name(&self) -> &str {
        "linear-gaussian"
    }
    fn act(&mut self, t: usize, x: &[f64], _o: &[f64], noise: &[f64], u: &mut [f64]) {
        let t = t.min(self.law.horizon - 1);
        self.law.act(t, x, noise, u);
    }
}
