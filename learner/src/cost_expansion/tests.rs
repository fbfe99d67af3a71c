//! Tests of the cost expansion and the training cost.

use super::*;
use crate::kl::tests::{
    joint, rand_col, randn, random_controller, random_dynamics, random_spd, stack,
};
use crate::lqg::forward;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tt4_shared::config::TrainConfig;
use tt4_shared::cost::{CostParams, HeadingRule};
use tt4_shared::state::{ACTION_DIM, STATE_DIM, VEL_OFFSET};

/// A non-quadratic cost, to check the expansion formula itself: l = x0² x1 + u0 x0 + sin(u1).
struct Cubic;
impl LocalCost for Cubic {
    fn expand_at(&self, _t: usize, x: &[f64], u: &[f64], d: &mut PointDerivatives) -> f64 {
        d.lx[0] = 2.0 * x[0] * x[1] + u[0];
        d.lx[1] = x[0] * x[0];
        d.lu[0] = x[0];
        d.lu[1] = u[1].cos();
        d.lxx.fill(0.0);
        d.lxx[(0, 0)] = 2.0 * x[1];
        d.lxx[(0, 1)] = 2.0 * x[0];
        d.lxx[(1, 0)] = 2.0 * x[0];
        d.lux.fill(0.0);
        d.lux[(0, 0)] = 1.0;
        d.luu.fill(0.0);
        d.luu[(1, 1)] = -u[1].sin();
        x[0] * x[0] * x[1] + u[0] * x[0] + u[1].sin()
    }
}

#[test]
fn single_sample_expansion_is_the_taylor_model_at_the_sample() {
    let x = [0.7, -0.3];
    let u = [0.2, 1.1];
    let s = Samples::new(1, 1, 2, 2, &x, &u);
    let (q, costs) = expand_cost(&Cubic, &s);
    let exact = |x: &[f64], u: &[f64]| x[0] * x[0] * x[1] + u[0] * x[0] + u[1].sin();
    assert!((q.value(0, &x, &u) - exact(&x, &u)).abs() < 1e-14);
    assert!((costs[0] - exact(&x, &u)).abs() < 1e-14);
    // Second-order accurate: the error of a step h shrinks like h³.
    let err = |h: f64| {
        let xp = [x[0] + h, x[1] - h];
        let up = [u[0] + h, u[1] + h];
        (q.value(0, &xp, &up) - exact(&xp, &up)).abs()
    };
    let ratio = err(1e-2) / err(5e-3);
    assert!((6.0..10.0).contains(&ratio), "error ratio {ratio}");
}

#[test]
fn expansion_is_averaged_over_samples() {
    let x = [0.7, -0.3, 0.1, 0.4];
    let u = [0.2, 1.1, -0.5, 0.3];
    let both = Samples::new(2, 1, 2, 2, &x, &u);
    let (q, _) = expand_cost(&Cubic, &both);
    let (q0, _) = expand_cost(&Cubic, &Samples::new(1, 1, 2, 2, &x[..2], &u[..2]));
    let (q1, _) = expand_cost(&Cubic, &Samples::new(1, 1, 2, 2, &x[2..], &u[2..]));
    let probe = ([0.3, 0.9], [-0.4, 0.25]);
    let mean = 0.5 * (q0.value(0, &probe.0, &probe.1) + q1.value(0, &probe.0, &probe.1));
    assert!((q.value(0, &probe.0, &probe.1) - mean).abs() < 1e-14);
    assert!((q.lxx[0][(0, 0)] - (2.0 * -0.3 + 2.0 * 0.4) / 2.0).abs() < 1e-15);
}

#[test]
fn step_cost_model_is_exact_everywhere() {
    let cost = StepCost {
        params: CostParams {
            velocity_weight: 1.5,
            action_weight: 0.3,
            ..CostParams::default()
        },
        heading: [0.0, 1.0, 0.0],
        u_nominal: 0.55,
    };
    let (n, horizon) = (3, 2);
    let x: Vec<f64> = (0..n * horizon * STATE_DIM)
        .map(|i| (i as f64 * 0.13).cos())
        .collect();
    let u: Vec<f64> = (0..n * horizon * ACTION_DIM)
        .map(|i| 0.5 + (i as f64 * 0.7).sin() * 0.1)
        .collect();
    let s = Samples::new(n, horizon, STATE_DIM, ACTION_DIM, &x, &u);
    let (q, costs) = expand_cost(&cost, &s);
    for t in 0..horizon {
        let xp: Vec<f64> = (0..STATE_DIM).map(|i| (i as f64).sqrt() - 3.0).collect();
        let up: Vec<f64> = (0..ACTION_DIM).map(|j| 0.4 + 0.01 * j as f64).collect();
        assert!((q.value(t, &xp, &up) - cost.value(&xp, &up)).abs() < 1e-10);
        for k in 0..n {
            let want = cost.value(s.state(k, t), s.action(k, t));
            assert!((costs[k * horizon + t] - want).abs() < 1e-14);
        }
    }
}

#[test]
fn expected_cost_matches_the_joint_quadratic_form() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let (nx, nu, horizon) = (3, 2, 4);
    let dynamics = random_dynamics(&mut rng, horizon, nx, nu);
    let lg = random_controller(&mut rng, horizon, nx, nu);
    let mut cost = QuadraticCost::zeros(horizon, nx, nu);
    cost.lxx = (0..horizon)
        .map(|_| random_spd(&mut rng, nx, 0.1))
        .collect();
    cost.luu = (0..horizon)
        .map(|_| random_spd(&mut rng, nu, 0.1))
        .collect();
    cost.lux = (0..horizon).map(|_| randn(&mut rng, nu, nx, 0.5)).collect();
    cost.lx = (0..horizon).map(|_| rand_col(&mut rng, nx, 1.0)).collect();
    cost.lu = (0..horizon).map(|_| rand_col(&mut rng, nu, 1.0)).collect();
    cost.l0 = vec![0.7; horizon];
    let marg = forward(&lg, &dynamics);
    let got = cost.expected_per_step(&marg);
    for (t, got_t) in got.iter().enumerate() {
        let c = joint(&cost.lxx[t], &cost.lux[t], &cost.luu[t]);
        let cv = stack(&cost.lx[t], &cost.lu[t]);
        let mu = &marg.mu[t];
        let want = 0.7
            + 0.5 * (&marg.sigma[t] * &c).diagonal().column_vector().sum()
            + 0.5 * (mu.transpose() * &c * mu)
            + mu.transpose() * &cv;
        assert!((got_t - want).abs() < 1e-10, "{got_t} vs {want}");
    }
}

#[test]
fn training_cost_derivatives_match_finite_differences() {
    use tt4_shared::state::{ACTION_DIM as DU, STATE_DIM as DX};
    let x: Vec<f64> = (0..DX).map(|i| (i as f64 * 0.37).sin()).collect();
    let u: Vec<f64> = (0..DU).map(|i| 0.5 + 0.01 * i as f64).collect();
    // The sample's first state: under the belt rule its heading is oblique to both axes.
    let x0: Vec<f64> = (0..DX).map(|i| (i as f64 * 1.3).cos()).collect();
    for rule in [HeadingRule::WorldX, HeadingRule::Belt] {
        let mut config = crate::inprocess::tests::tiny_config();
        config.lateral_velocity_weight = 3.0;
        config.cost.action_weight = 0.5;
        config.cost.heading = rule;
        let cost = TrainingCost::new(&config);
        if rule == HeadingRule::Belt {
            let h = cost.step.at_start(&x0).heading;
            assert!(h[0].abs() > 0.05 && h[1].abs() > 0.05, "{h:?}");
        }
        let mut d = PointDerivatives::zeros(DX, DU);
        let l = cost.expand_sample_at(&x0, 0, &x, &u, &mut d);
        let h = 1e-6;
        for i in 0..DX {
            let mut xp = x.clone();
            xp[i] += h;
            let mut dp = PointDerivatives::zeros(DX, DU);
            let fd = (cost.expand_sample_at(&x0, 0, &xp, &u, &mut dp) - l) / h;
            assert!(
                (fd - d.lx[i]).abs() < 1e-4,
                "{rule:?} lx[{i}]: {fd} vs {}",
                d.lx[i]
            );
            for j in 0..DX {
                let fd2 = (dp.lx[j] - d.lx[j]) / h;
                assert!((fd2 - d.lxx[(j, i)]).abs() < 1e-4, "{rule:?} lxx[{j},{i}]");
            }
        }
    }
}

#[test]
fn the_yaw_term_is_zero_at_the_start_grows_with_the_turn_and_has_exact_gradients() {
    use tt4_shared::geometry::{BELT_AXIS_FACE, face_normal};
    use tt4_shared::state::{ACTION_DIM as DU, NODES, STATE_DIM as DX};
    let mut config = crate::inprocess::tests::tiny_config();
    config.lateral_velocity_weight = 0.0;
    config.yaw_weight = 4.0;
    let cost = TrainingCost::new(&config);
    let mut plain = config.clone();
    plain.yaw_weight = 0.0;
    let plain = TrainingCost::new(&plain);
    let u: Vec<f64> = (0..DU).map(|i| 0.5 + 0.01 * i as f64).collect();
    let x0: Vec<f64> = (0..DX).map(|i| (i as f64 * 1.3).cos()).collect();
    let yaw = |x: &[f64]| {
        let mut d = PointDerivatives::zeros(DX, DU);
        let mut e = PointDerivatives::zeros(DX, DU);
        cost.expand_sample_at(&x0, 0, x, &u, &mut d) - plain.expand_sample_at(&x0, 0, x, &u, &mut e)
    };
    assert!(yaw(&x0).abs() < 1e-20, "no turn at the first state");
    // The whole robot turned by θ about the vertical: w (|a_h| sin θ)².
    let theta: f64 = 0.2;
    let (c, s) = (theta.cos(), theta.sin());
    let mut turned = x0.clone();
    for i in 0..NODES {
        let (px, py) = (x0[3 * i], x0[3 * i + 1]);
        turned[3 * i] = c * px - s * py;
        turned[3 * i + 1] = s * px + c * py;
    }
    let nodes: [[f64; 3]; NODES] = std::array::from_fn(|i| std::array::from_fn(|k| x0[3 * i + k]));
    let a0 = face_normal(&nodes, BELT_AXIS_FACE);
    let want = 4.0 * (a0[0].hypot(a0[1]) * s).powi(2);
    assert!(
        (yaw(&turned) - want).abs() < 1e-9,
        "{} vs {want}",
        yaw(&turned)
    );
    // Gradient: exact (finite differences); at the start, where the residual is 0, the
    // Gauss–Newton Hessian is the Hessian.
    for (x, check_hessian) in [(&turned, false), (&x0, true)] {
        let mut d = PointDerivatives::zeros(DX, DU);
        cost.expand_sample_at(&x0, 0, x, &u, &mut d);
        let h = 1e-6;
        for i in 0..DX {
            let mut xp = x.clone();
            xp[i] += h;
            let mut dp = PointDerivatives::zeros(DX, DU);
            let mut xm = x.clone();
            xm[i] -= h;
            let mut dm = PointDerivatives::zeros(DX, DU);
            let fd = (cost.expand_sample_at(&x0, 0, &xp, &u, &mut dp)
                - cost.expand_sample_at(&x0, 0, &xm, &u, &mut dm))
                / (2.0 * h);
            assert!((fd - d.lx[i]).abs() < 1e-5, "lx[{i}]: {fd} vs {}", d.lx[i]);
            if check_hessian {
                for j in 0..DX {
                    let fd2 = (dp.lx[j] - dm.lx[j]) / (2.0 * h);
                    assert!(
                        (fd2 - d.lxx[(j, i)]).abs() < 1e-3,
                        "lxx[{j},{i}]: {fd2} vs {}",
                        d.lxx[(j, i)]
                    );
                }
            }
        }
    }
}

#[test]
fn the_speed_limit_charges_only_the_excess_speed_along_the_heading_and_is_exactly_quadratic_there()
{
    use tt4_shared::state::{ACTION_DIM as DU, NODES, STATE_DIM as DX};
    let mut config = crate::inprocess::tests::tiny_config();
    config.lateral_velocity_weight = 0.0;
    config.speed_limit_m_s = 0.3;
    config.speed_limit_weight = 10.0;
    let cost = TrainingCost::new(&config);
    let plain = TrainingCost::new(&TrainConfig {
        speed_limit_m_s: 0.0,
        ..config.clone()
    });
    let u: Vec<f64> = (0..DU).map(|i| 0.5 + 0.01 * i as f64).collect();
    let x0: Vec<f64> = (0..DX).map(|i| (i as f64 * 1.3).cos()).collect();
    // Every node moving at v along +x (the heading) and 0.7 m/s sideways, which the limit ignores.
    let moving = |v: f64| {
        let mut x = x0.clone();
        for i in 0..NODES {
            x[VEL_OFFSET + 3 * i] = v;
            x[VEL_OFFSET + 3 * i + 1] = 0.7;
            x[VEL_OFFSET + 3 * i + 2] = -0.2;
        }
        x
    };
    let limit = |x: &[f64]| {
        let mut d = PointDerivatives::zeros(DX, DU);
        let mut e = PointDerivatives::zeros(DX, DU);
        let extra = cost.expand_sample_at(&x0, 7, x, &u, &mut d)
            - plain.expand_sample_at(&x0, 7, x, &u, &mut e);
        (
            extra,
            (&d.lx - &e.lx).norm_max(),
            (&d.lxx - &e.lxx).norm_max(),
        )
    };
    assert_eq!(
        limit(&moving(0.25)),
        (0.0, 0.0, 0.0),
        "below the limit: no term"
    );
    let (over, _, _) = limit(&moving(0.5));
    assert!((over - 10.0 * 0.2f64.powi(2)).abs() < 1e-12, "{over}");
    // Where it is active, the expansion is the function: gradient and Hessian exact.
    let x = moving(0.5);
    let mut d = PointDerivatives::zeros(DX, DU);
    cost.expand_sample_at(&x0, 7, &x, &u, &mut d);
    let h = 1e-6;
    for i in 0..DX {
        let (mut xp, mut xm) = (x.clone(), x.clone());
        xp[i] += h;
        xm[i] -= h;
        let (mut dp, mut dm) = (
            PointDerivatives::zeros(DX, DU),
            PointDerivatives::zeros(DX, DU),
        );
        let fd = (cost.expand_sample_at(&x0, 7, &xp, &u, &mut dp)
            - cost.expand_sample_at(&x0, 7, &xm, &u, &mut dm))
            / (2.0 * h);
        assert!((fd - d.lx[i]).abs() < 1e-6, "lx[{i}]: {fd} vs {}", d.lx[i]);
        for j in 0..DX {
            let fd2 = (dp.lx[j] - dm.lx[j]) / (2.0 * h);
            assert!((fd2 - d.lxx[(j, i)]).abs() < 1e-4, "lxx[{j},{i}]");
        }
    }
}

/// The spin term's rate is the angular velocity of a rigid turn about the vertical, nearly zero
/// for a rigid tip about a horizontal axis through the settled robot, and its gradient exact.
#[test]
fn the_spin_is_the_rate_of_a_rigid_turn_nearly_zero_for_a_tip_and_has_exact_gradients() {
    use super::training::spin_about_vertical;
    use tt4_shared::params::SimConfig;
    use tt4_shared::sim::Simulator;
    use tt4_shared::state::{ACTION_DIM as DU, NODES, STATE_DIM as DX, VEL_OFFSET};
    let mut x = [0.0; DX];
    Simulator::settled_on(&SimConfig::default(), 0)
        .unwrap()
        .write_state(&mut x);
    // Node velocities of a rigid rotation ω × p (the CoM at rest), for ω about each axis.
    let rotating = |omega: [f64; 3]| {
        let mut y = x;
        for i in 0..NODES {
            let p = [x[3 * i], x[3 * i + 1], x[3 * i + 2]];
            let v = [
                omega[1] * p[2] - omega[2] * p[1],
                omega[2] * p[0] - omega[0] * p[2],
                omega[0] * p[1] - omega[1] * p[0],
            ];
            y[VEL_OFFSET + 3 * i..VEL_OFFSET + 3 * i + 3].copy_from_slice(&v);
        }
        y
    };
    let mut jac = [0.0; 2 * 3 * NODES];
    let turn = spin_about_vertical(&rotating([0.0, 0.0, 0.8]), &mut jac);
    assert!(
        (turn - 0.8).abs() < 1e-12,
        "a rigid turn at 0.8 rad/s: {turn}"
    );
    for omega in [[0.8, 0.0, 0.0], [0.0, 0.8, 0.0], [0.5657, 0.5657, 0.0]] {
        let tip = spin_about_vertical(&rotating(omega), &mut jac);
        assert!(
            tip.abs() < 0.08,
            "a rigid tip at 0.8 rad/s about {omega:?}: {tip}"
        );
    }
    // The cost term: w s², its gradient by central differences at a state that spins and moves.
    let mut config = crate::inprocess::tests::tiny_config();
    config.lateral_velocity_weight = 0.0;
    config.spin_weight = 3.0;
    let cost = TrainingCost::new(&config);
    let mut plain = config.clone();
    plain.spin_weight = 0.0;
    let plain = TrainingCost::new(&plain);
    let u: Vec<f64> = (0..DU).map(|i| 0.5 + 0.01 * i as f64).collect();
    let mut y = rotating([0.3, -0.2, 0.5]);
    for (i, v) in y[VEL_OFFSET..VEL_OFFSET + 3 * NODES].iter_mut().enumerate() {
        *v += 0.1 * (i as f64 * 0.7).sin();
    }
    let spin = |x: &[f64], d: &mut PointDerivatives| {
        let mut e = PointDerivatives::zeros(DX, DU);
        cost.expand_at(0, x, &u, d) - plain.expand_at(0, x, &u, &mut e)
    };
    let mut d = PointDerivatives::zeros(DX, DU);
    let s = spin_about_vertical(&y, &mut jac);
    assert!((spin(&y, &mut d) - 3.0 * s * s).abs() < 1e-12);
    let mut e = PointDerivatives::zeros(DX, DU);
    plain.expand_at(0, &y, &u, &mut e);
    let h = 1e-6;
    for i in 0..DX {
        let (mut yp, mut ym) = (y, y);
        yp[i] += h;
        ym[i] -= h;
        let mut scratch = PointDerivatives::zeros(DX, DU);
        let fd = (spin(&yp, &mut scratch) - spin(&ym, &mut scratch)) / (2.0 * h);
        let lx = d.lx[i] - e.lx[i];
        assert!((fd - lx).abs() < 1e-6, "lx[{i}]: {fd} vs {lx}");
        // Gauss–Newton: lxx = 2w JJᵀ.
        let ji = if i < 3 * NODES {
            jac[i]
        } else if (VEL_OFFSET..VEL_OFFSET + 3 * NODES).contains(&i) {
            jac[i - VEL_OFFSET + 3 * NODES]
        } else {
            0.0
        };
        assert!(
            (d.lxx[(i, i)] - e.lxx[(i, i)] - 6.0 * ji * ji).abs() < 1e-9,
            "lxx[{i},{i}]"
        );
    }
}
