//! The controller interface that rollouts, workers and the gateway drive at the control rate, and
//! the deterministic baseline controllers.
//!
//! Submodules: [`hand`] (the hand-engineered punctuated-rolling gait and its lookup table),
//! [`policy`] (the global MLP policy and local linear-Gaussian controllers as controllers),
//! [`rate`] (the deployment's limit on how fast targets move).

pub mod hand;
pub mod policy;
pub mod rate;

/// A controller: motor targets from the state, the observation and a noise draw.
pub trait Controller {
    /// A short name for reports.
    fn name(&self) -> &str;

    /// Forgets any internal state (called at the start of every rollout).
    fn reset(&mut self) {}

    /// Writes the 24 motor targets u (rest lengths, m) for control step `t`, given the 96-d state
    /// `x`, the observation `o`, and `noise`, a standard-normal vector of dimension 24 drawn by the
    /// rollout from its own seeded stream (deterministic controllers ignore it).
    fn act(&mut self, t: usize, x: &[f64], o: &[f64], noise: &[f64], u: &mut [f64]);
}

/// Holds every motor at one rest length (m).
#[derive(Clone, Debug)]
pub struct Constant {
    pub rest_length_m: f64,
}

impl Controller for Constant {
    fn name(&self) -> &str {
        "constant"
    }
    fn act(&mut self, _t: usize, _x: &[f64], _o: &[f64], _noise: &[f64], u: &mut [f64]) {
        u.fill(self.rest_length_m);
    }
}

/// A boxed controller is a controller (so wrappers can take either).
impl<C: Controller + ?Sized> Controller for Box<C> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn reset(&mut self) {
        (**self).reset()
    }
    fn act(&mut self, t: usize, x: &[f64], o: &[f64], noise: &[f64], u: &mut [f64]) {
        (**self).act(t, x, o, noise, u)
    }
}
