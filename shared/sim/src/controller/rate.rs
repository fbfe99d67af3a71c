//! The deployment's limit on how fast motor targets move ([`crate::mlp::DeploymentConfig`]): each
//! target at most `step_m` from the one before, inside the rest-length window. One piece of code
//! for both places a policy runs as on the robot: [`RateLimited`] wraps a controller in the
//! simulator (the certificate, the validation set, the studies) and the gateway's pilot chain
//! holds a [`TargetRate`] of its own, so both send the robot the same commands.

use super::Controller;
use crate::mlp::DeploymentConfig;
use crate::params::SimConfig;
use crate::state::REST_OFFSET;

/// The previous targets and the limit on the next ones.
#[derive(Clone, Debug, PartialEq)]
pub struct TargetRate {
    step_m: f64,
    min_m: f64,
    max_m: f64,
    /// The targets last given (m); empty until the first command, which starts from the
    /// encoders (kept allocated across resets).
    previous: Vec<f64>,
}

impl TargetRate {
    /// At most `step_m` (m) per command, in the window [`min_m`, `max_m`].
    pub fn new(step_m: f64, min_m: f64, max_m: f64) -> Self {
        Self {
            step_m,
            min_m,
            max_m,
            previous: Vec::new(),
        }
    }

    /// The limit `deployment` puts on a policy commanding `sim`'s robot, if it puts one.
    pub fn of(deployment: &DeploymentConfig, sim: &SimConfig) -> Option<Self> {
        let r = &sim.robot;
        deployment
            .target_step_m(sim)
            .map(|step| Self::new(step, r.rest_length_min_m, r.rest_length_max_m))
    }

    /// The limit (m per command).
    pub fn step_m(&self) -> f64 {
        self.step_m
    }

    /// Forgets the previous targets: the next command starts from the encoders again.
    pub fn reset(&mut self) {
        self.previous.clear();
    }

    /// Limits `u` in place: within `step_m` of the previous targets (of `encoders_m`, the
    /// motors' positions, for the first command), then inside the window. A non-finite target
    /// stays as it is (the robot's own rule for it applies, and the previous target stands).
    pub fn limit(&mut self, encoders_m: impl Fn(usize) -> f64, u: &mut [f64]) {
        if self.previous.is_empty() {
            self.previous.extend((0..u.len()).map(encoders_m));
        }
        for (uj, pj) in u.iter_mut().zip(self.previous.iter_mut()) {
            if uj.is_finite() {
                *uj = uj
                    .clamp(*pj - self.step_m, *pj + self.step_m)
                    .clamp(self.min_m, self.max_m);
                *pj = *uj;
            }
        }
    }
}

/// A controller whose targets move at most a [`TargetRate`]'s step per control step.
pub struct RateLimited<C> {
    inner: C,
    rate: TargetRate,
}

impl<C: Controller> RateLimited<C> {
    pub fn new(inner: C, rate: TargetRate) -> Self {
        Self { inner, rate }
    }
}

impl<C: Controller> Controller for RateLimited<C> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn reset(&mut self) {
        self.inner.reset();
        self.rate.reset();
    }
    fn act(&mut self, t: usize, x: &[f64], o: &[f64], noise: &[f64], u: &mut [f64]) {
        self.inner.act(t, x, o, noise, u);
        self.rate.limit(|j| x[REST_OFFSET + j], u);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_move_at_most_one_step_from_the_last_and_start_from_the_encoders() {
        let mut rate = TargetRate::new(0.01, 0.5, 0.66);
        let encoders = [0.6, 0.6, 0.6];
        let mut u = [0.66, 0.55, f64::NAN];
        rate.limit(|j| encoders[j], &mut u);
        assert!((u[0] - 0.61).abs() < 1e-12 && (u[1] - 0.59).abs() < 1e-12);
        assert!(u[2].is_nan(), "a non-finite target is left to the robot");
        let mut u = [0.66, 0.4, 0.7];
        rate.limit(
            |_| unreachable!("the encoders start only the first command"),
            &mut u,
        );
        assert!((u[0] - 0.62).abs() < 1e-12, "{u:?}");
        assert!((u[1] - 0.58).abs() < 1e-12, "{u:?}");
        assert!(
            (u[2] - 0.61).abs() < 1e-12,
            "from 0.6, the last finite: {u:?}"
        );
        // Near the window's edge the window wins.
        let mut edge = TargetRate::new(0.05, 0.5, 0.66);
        let mut u = [0.0];
        edge.limit(|_| 0.52, &mut u);
        assert_eq!(u, [0.5]);
        rate.reset();
        let mut u = [0.5, 0.5, 0.5];
        rate.limit(|_| 0.55, &mut u);
        assert!(u.iter().all(|&v| (v - 0.54).abs() < 1e-12), "{u:?}");
    }

    #[test]
    fn a_deployment_with_a_target_rate_limits_the_policy_it_runs() {
        use crate::evaluation::Deployment;
        use crate::state::STATE_DIM;
        let sim = SimConfig::tt4_hardware();
        let policy = crate::mlp::MlpPolicy::new(crate::obs::ObservationSpace::acc6(), &[8], 24, 3);
        let mut x = vec![0.0; STATE_DIM];
        x[REST_OFFSET..REST_OFFSET + 24].fill(0.58);
        let (o, noise) = ([9.81 / 2.0; 6], [0.0; 24]);
        let step = DeploymentConfig::default().target_step_m(&sim).unwrap();
        let limited = Deployment {
            target_rate: TargetRate::of(&DeploymentConfig::default(), &sim),
            ..Deployment::default()
        };
        let (mut c, mut u, mut before) = (limited.controller(&policy), [0.0; 24], [0.58; 24]);
        for t in 0..3 {
            c.act(t, &x, &o, &noise, &mut u);
            for (a, b) in u.iter().zip(&before) {
                assert!((a - b).abs() <= step + 1e-12, "step {t}: {a} after {b}");
            }
            before = u;
        }
        let mut free = Deployment::default().controller(&policy);
        free.act(0, &x, &o, &noise, &mut u);
        assert!(
            u.iter().any(|v| (v - 0.58).abs() > step),
            "an untrained policy asks for more than one step: {u:?}"
        );
    }
}
