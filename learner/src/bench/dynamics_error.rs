//! `tt4-cluster bench dynamics-error`: how well MDGPS's fitted dynamics predict the simulator one
//! step ahead on each terrain — the model the LQG C-step trusts, and that the paper's PIGPS
//! (Fig. 8) avoids on contact-rich, discontinuous ground.
//!
//! Per terrain, as in the first MDGPS iteration: the conditions' start states and initial local
//! controllers, `samples` rollouts per condition from those controllers ([`Sampler`]), then the
//! GMM prior and per-condition linear-Gaussian fits x_{t+1} ~ N(F_t [x_t; u_t] + f_t, Σ_t)
//! ([`Mdgps::fit_dynamics_to`]). A second set of rollouts of the same controllers with another run
//! seed is held out; the headline figure is the **held-out relative one-step error**
//!
//! e = √( Σ ‖x_{t+1} − F_t [x_t; u_t] − f_t‖² / Σ ‖x_{t+1} − x_t‖² ),
//!
//! summed over every held-out rollout and step t < T − 1: 0 is a perfect model, 1 predicts no
//! better than "nothing changes". The same ratio on the fitted rollouts (in-sample) and on the
//! node-velocity block x[36..72] alone (where contact impulses show) is reported too.

use crate::dynamics::LinearDynamics;
use crate::inprocess::Sampler;
use crate::mdgps::Mdgps;
use crate::samples::SampleStore;
use anyhow::{Result, ensure};
use serde::Serialize;
use std::time::Instant;
use tt4_shared::config::TrainConfig;
use tt4_shared::params::TerrainKind;
use tt4_shared::state::{ACTION_DIM as DU, REST_OFFSET, STATE_DIM as DX, VEL_OFFSET};

/// XOR-ed into the run seed for the held-out rollouts.
pub const HELD_OUT_SEED: u64 = 0x0004_e1d0;

/// One terrain's figures.
#[derive(Clone, Debug, Serialize)]
pub struct TerrainDynamicsError {
    pub terrain: TerrainKind,
    pub samples_per_condition: usize,
    /// Valid rollouts fitted and held out (over all conditions), and the invalid ones dropped.
    pub fitted_rollouts: usize,
    pub held_out_rollouts: usize,
    pub rejected_rollouts: usize,
    /// The headline: held-out relative one-step error e (see the module doc).
    pub held_out_relative_error: f64,
    /// e on the node velocities x[36..72] alone, held out.
    pub held_out_velocity_relative_error: f64,
    /// e on the fitted rollouts themselves.
    pub in_sample_relative_error: f64,
    /// Held-out e per condition.
    pub held_out_relative_error_per_condition: Vec<f64>,
    /// Mean CoM displacement along +x of the fitted rollouts (m): how far they got into the terrain.
    pub mean_distance_m: f64,
    pub wall_s: f64,
}

/// Sums of squares of one-step residuals and of one-step changes, whole state and velocities.
#[derive(Clone, Copy, Default)]
struct Sums {
    residual: f64,
    change: f64,
    velocity_residual: f64,
    velocity_change: f64,
}

impl Sums {
    fn add(&mut self, o: Sums) {
        self.residual += o.residual;
        self.change += o.change;
        self.velocity_residual += o.velocity_residual;
        self.velocity_change += o.velocity_change;
    }
    fn relative(&self) -> f64 {
        (self.residual / self.change).sqrt()
    }
    fn velocity_relative(&self) -> f64 {
        (self.velocity_residual / self.velocity_change).sqrt()
    }
}

/// The one-step residuals of `dynamics` on the trajectories of `store`.
fn residual_sums(dynamics: &LinearDynamics, store: &SampleStore) -> Sums {
    let mut s = Sums::default();
    for i in 0..store.len() {
        let (xs, us) = (store.x_of(i), store.u_of(i));
        for t in 0..store.horizon() - 1 {
            let (x, u) = (&xs[t * DX..(t + 1) * DX], &us[t * DU..(t + 1) * DU]);
            let next = &xs[(t + 1) * DX..(t + 2) * DX];
            let (fm, fv) = (&dynamics.fm[t], &dynamics.fv[t]);
            for i in 0..DX {
                let mut pred = fv[i];
                for (j, xj) in x.iter().enumerate() {
                    pred += fm[(i, j)] * xj;
                }
                for (j, uj) in u.iter().enumerate() {
                    pred += fm[(i, DX + j)] * uj;
                }
                let (r2, d2) = ((next[i] - pred).powi(2), (next[i] - x[i]).powi(2));
                s.residual += r2;
                s.change += d2;
                if (VEL_OFFSET..REST_OFFSET).contains(&i) {
                    s.velocity_residual += r2;
                    s.velocity_change += d2;
                }
            }
        }
    }
    s
}

/// Measures one terrain: `base` with `[sim.sim.terrain] kind = terrain` and `samples` rollouts
/// per condition (fitted, and as many held out).
pub fn measure(
    base: &TrainConfig,
    terrain: TerrainKind,
    samples: usize,
) -> Result<TerrainDynamicsError> {
    let start = Instant::now();
    let mut config = base.clone();
    config.sim.sim.terrain.kind = terrain;
    config.samples_per_condition = samples;
    let mut learner = Mdgps::new(&config)?;
    let held_config = TrainConfig {
        seed: config.seed ^ HELD_OUT_SEED,
        ..config.clone()
    };
    let held_learner = Mdgps::new(&held_config)?;
    for m in 0..config.conditions.len() {
        let (a, b) = (
            learner.local_controller(m),
            held_learner.local_controller(m),
        );
        ensure!(
            a.bias == b.bias && a.cov() == b.cov(),
            "the initial controller of condition {m} depends on the run seed: the held-out \
             rollouts would not come from the fitted controllers"
        );
    }
    let mut sampler = Sampler::new(&config)?;
    let fitted = sampler.sample(&learner)?;
    let held = sampler.sample(&held_learner)?;
    let dynamics = learner.fit_dynamics_to(&fitted.valid)?;
    let (mut in_sample, mut held_out) = (Sums::default(), Sums::default());
    let mut per_condition = Vec::new();
    for (m, d) in dynamics.iter().enumerate() {
        in_sample.add(residual_sums(d, &fitted.valid[m]));
        let h = residual_sums(d, &held.valid[m]);
        per_condition.push(h.relative());
        held_out.add(h);
    }
    let count = |v: &[SampleStore]| v.iter().map(SampleStore::len).sum::<usize>();
    let distance: f64 = fitted
        .distance_m
        .iter()
        .zip(&fitted.valid)
        .map(|(d, v)| d * v.len() as f64)
        .sum();
    Ok(TerrainDynamicsError {
        terrain,
        samples_per_condition: samples,
        fitted_rollouts: count(&fitted.valid),
        held_out_rollouts: count(&held.valid),
        rejected_rollouts: fitted.rejected + held.rejected,
        held_out_relative_error: held_out.relative(),
        held_out_velocity_relative_error: held_out.velocity_relative(),
        in_sample_relative_error: in_sample.relative(),
        held_out_relative_error_per_condition: per_condition,
        mean_distance_m: distance / count(&fitted.valid).max(1) as f64,
        wall_s: start.elapsed().as_secs_f64(),
    })
}

/// [`measure`] on each of `terrains`, in order.
pub fn run(
    base: &TrainConfig,
    terrains: &[TerrainKind],
    samples: usize,
) -> Result<Vec<TerrainDynamicsError>> {
    terrains
        .iter()
        .map(|&k| measure(base, k, samples))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inprocess::tests::small_config;

    #[test]
    fn held_out_dynamics_error_is_finite_on_flat_and_steps() {
        let config = small_config();
        let errors = run(&config, &[TerrainKind::Flat, TerrainKind::Steps], 4).unwrap();
        for e in &errors {
            let all = [
                e.held_out_relative_error,
                e.held_out_velocity_relative_error,
                e.in_sample_relative_error,
            ];
            assert!(all.iter().all(|v| v.is_finite() && *v > 0.0), "{e:?}");
            assert_eq!(e.held_out_relative_error_per_condition.len(), 2);
            // At least the two valid rollouts per condition that the MDGPS sampler insists on.
            assert!(e.fitted_rollouts >= 4 && e.held_out_rollouts >= 4, "{e:?}");
        }
        serde_json::to_string(&errors).unwrap();
    }
}
