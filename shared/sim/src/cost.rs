//! The per-control-step cost: the negative centre-of-mass velocity along the heading (the paper's
//! cost), plus an optional quadratic action cost about the nominal rest length.
//!
//! The heading is world +x (the paper's, and every start state's belt direction) or, with
//! [`HeadingRule::Belt`], the belt's rolling direction at the rollout's first state
//! ([`StepCost::at_start`]): a robot that turned during a warm-up is then asked to keep rolling
//! the way it faces, which is all an observation without heading (the accelerometers) allows.
//!
//! The CoM velocity of six equal uniform rods is the mean of the 12 node velocities, so the cost is
//! linear in the state and its quadratic expansion is exact.

use crate::state::{ACTION_DIM, NODES, STATE_DIM, VEL_OFFSET, node_positions};
use serde::{Deserialize, Serialize};

/// Which direction a rollout's cost rewards.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeadingRule {
    /// World +x at every step of every rollout (the paper's cost; the start states' heading).
    #[default]
    WorldX,
    /// The default belt's rolling direction at the rollout's first state, held for the rollout
    /// ([`crate::geometry::belt_heading`]); +x at every settled start.
    Belt,
}

/// Weights of the per-step cost l(x, u) = −w_v (v_com · h) + w_u ‖u − u_nom‖².
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CostParams {
    /// Weight on the CoM velocity along the heading (cost per m/s).
    pub velocity_weight: f64,
    /// Weight on the squared deviation of the motor targets from nominal (cost per m²).
    pub action_weight: f64,
    /// The heading h of a rollout.
    pub heading: HeadingRule,
}

impl Default for CostParams {
    fn default() -> Self {
        Self {
            velocity_weight: 1.0,
            action_weight: 0.0,
            heading: HeadingRule::WorldX,
        }
    }
}

/// The cost of one condition: weights, heading (unit vector, world frame) and nominal action.
#[derive(Clone, Debug)]
pub struct StepCost {
    pub params: CostParams,
    /// Unit heading in the world frame (the belt's rolling direction).
    pub heading: [f64; 3],
    /// Nominal motor rest length (m) that the action cost pulls toward.
    pub u_nominal: f64,
}

/// First and second derivatives of l at one (x, u); lxx is zero for this cost and omitted,
/// luu is `2 w_u I`, lux is zero.
#[derive(Clone, Debug)]
pub struct CostDerivatives {
    pub lx: [f64; STATE_DIM],
    pub lu: [f64; ACTION_DIM],
    /// The diagonal value of luu (luu = luu_diag · I).
    pub luu_diag: f64,
}

impl StepCost {
    /// CoM velocity (m/s) from a state vector.
    pub fn com_velocity(x: &[f64]) -> [f64; 3] {
        let mut v = [0.0; 3];
        for i in 0..NODES {
            for (d, vd) in v.iter_mut().enumerate() {
                *vd += x[VEL_OFFSET + 3 * i + d];
            }
        }
        v.map(|c| c / NODES as f64)
    }

    /// The cost of a rollout whose first state is `x0`: the same cost, its heading the belt's at
    /// `x0` under [`HeadingRule::Belt`]. Worker and learner both call it on the trajectory's first
    /// row, so both see the same heading.
    pub fn at_start(&self, x0: &[f64]) -> StepCost {
        let mut cost = self.clone();
        if self.params.heading == HeadingRule::Belt {
            cost.heading = crate::geometry::belt_heading(&node_positions(x0));
        }
        cost
    }

    /// Cost of one control step.
    pub fn value(&self, x: &[f64], u: &[f64]) -> f64 {
        let v = Self::com_velocity(x);
        let along = v[0] * self.heading[0] + v[1] * self.heading[1] + v[2] * self.heading[2];
        let action: f64 = u.iter().map(|ui| (ui - self.u_nominal).powi(2)).sum();
        -self.params.velocity_weight * along + self.params.action_weight * action
    }

    /// Exact derivatives of [`StepCost::value`] at (x, u).
    pub fn derivatives(&self, _x: &[f64], u: &[f64]) -> CostDerivatives {
        let mut lx = [0.0; STATE_DIM];
        for i in 0..NODES {
            for d in 0..3 {
                lx[VEL_OFFSET + 3 * i + d] =
                    -self.params.velocity_weight * self.heading[d] / NODES as f64;
            }
        }
        let mut lu = [0.0; ACTION_DIM];
        for (j, luj) in lu.iter_mut().enumerate() {
            *luj = 2.0 * self.params.action_weight * (u[j] - self.u_nominal);
        }
        CostDerivatives {
            lx,
            lu,
            luu_diag: 2.0 * self.params.action_weight,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_match_finite_differences() {
        let cost = StepCost {
            params: CostParams {
                velocity_weight: 2.0,
                action_weight: 0.5,
                ..CostParams::default()
            },
            heading: [0.6, 0.8, 0.0],
            u_nominal: 0.6,
        };
        let x: Vec<f64> = (0..STATE_DIM).map(|i| (i as f64 * 0.37).sin()).collect();
        let u: Vec<f64> = (0..ACTION_DIM).map(|i| 0.5 + 0.01 * i as f64).collect();
        let d = cost.derivatives(&x, &u);
        let h = 1e-6;
        for i in 0..STATE_DIM {
            let mut xp = x.clone();
            xp[i] += h;
            let fd = (cost.value(&xp, &u) - cost.value(&x, &u)) / h;
            assert!((fd - d.lx[i]).abs() < 1e-5, "lx[{i}]: {fd} vs {}", d.lx[i]);
        }
        for j in 0..ACTION_DIM {
            let mut up = u.clone();
            up[j] += h;
            let fd = (cost.value(&x, &up) - cost.value(&x, &u)) / h;
            assert!((fd - d.lu[j]).abs() < 1e-5, "lu[{j}]: {fd} vs {}", d.lu[j]);
        }
    }

    #[test]
    fn moving_along_heading_is_rewarded() {
        let cost = StepCost {
            params: CostParams::default(),
            heading: [1.0, 0.0, 0.0],
            u_nominal: 0.6,
        };
        let mut x = vec![0.0; STATE_DIM];
        for i in 0..NODES {
            x[VEL_OFFSET + 3 * i] = 0.5;
        }
        assert!((cost.value(&x, &[0.6; ACTION_DIM]) + 0.5).abs() < 1e-12);
    }

    /// Under the belt rule every settled start keeps +x, and a robot turned by ψ about the
    /// vertical is asked to roll along the turned heading.
    #[test]
    fn the_belt_heading_is_plus_x_at_every_start_and_turns_with_the_robot() {
        use crate::geometry::BELT;
        use crate::params::SimConfig;
        use crate::sim::Simulator;
        let cost = StepCost {
            params: CostParams {
                heading: HeadingRule::Belt,
                ..CostParams::default()
            },
            heading: [0.0, 1.0, 0.0],
            u_nominal: 0.6,
        };
        let mut x = [0.0; STATE_DIM];
        for base in BELT {
            Simulator::settled_on(&SimConfig::default(), base)
                .unwrap()
                .write_state(&mut x);
            let h = cost.at_start(&x).heading;
            assert!(h[0] > 0.99 && h[2] == 0.0, "base {base}: {h:?}");
            let psi = 0.7f64;
            let mut turned = x;
            for i in 0..NODES {
                let (a, b) = (x[3 * i], x[3 * i + 1]);
                turned[3 * i] = psi.cos() * a - psi.sin() * b;
                turned[3 * i + 1] = psi.sin() * a + psi.cos() * b;
            }
            let g = cost.at_start(&turned).heading;
            let want = [
                psi.cos() * h[0] - psi.sin() * h[1],
                psi.sin() * h[0] + psi.cos() * h[1],
            ];
            assert!(
                (g[0] - want[0]).abs() < 1e-12 && (g[1] - want[1]).abs() < 1e-12,
                "{g:?}"
            );
        }
        // The paper's rule keeps the heading it was given.
        let world = StepCost {
            params: CostParams::default(),
            ..cost
        };
        assert_eq!(world.at_start(&x).heading, [0.0, 1.0, 0.0]);
    }
}
