//! The per-control-step cost: the negative centre-of-mass velocity along the heading (the paper's
//! cost), plus an optional quadratic action cost about the nominal rest length.
//!
//! The CoM velocity of six equal uniform rods is the mean of the 12 node velocities, so the cost is
//! linear in the state and its quadratic expansion is exact.

use crate::state::{ACTION_DIM, NODES, STATE_DIM, VEL_OFFSET};
use serde::{Deserialize, Serialize};

/// Weights of the per-step cost l(x, u) = −w_v (v_com · h) + w_u ‖u − u_nom‖².
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CostParams {
    /// Weight on the CoM velocity along the heading (cost per m/s).
    pub velocity_weight: f64,
    /// Weight on the squared deviation of the motor targets from nominal (cost per m²).
    pub action_weight: f64,
}

impl Default for CostParams {
    fn default() -> Self {
        Self {
            velocity_weight: 1.0,
            action_weight: 0.0,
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
}
