//! The training cost: the paper's per-step cost plus the terms that shape a deployable gait —
//! straight rolling (lateral velocity, yaw, spin) and a speed limit.

use super::{LocalCost, PointDerivatives};
use tt4_shared::config::TrainConfig;
use tt4_shared::cost::StepCost;
use tt4_shared::geometry::{
    BELT_AXIS_FACE, FACES_NODES, RODS_NODES, belt_heading, dot, face_normal, face_plane_normal,
};
use tt4_shared::sampling::step_cost;
use tt4_shared::state::{NODES, POS_OFFSET, VEL_OFFSET, node_positions};

/// The training cost: the paper's [`StepCost`] plus `lateral_velocity_weight`·(v_com · ŝ)², a
/// penalty on CoM velocity across the heading (ŝ = ẑ × h: world y for the paper's heading) that
/// favours straight rolling: the global policy cannot observe its heading, so it can only keep
/// it by not turning. Under [`tt4_shared::cost::HeadingRule::Belt`] h is each sample's own.
///
/// Optionally `yaw_weight`·(a(x) · h₀)², a the belt axis (the outward normal of
/// [`BELT_AXIS_FACE`]) and h₀ the belt's heading at the sample's first state, which is
/// perpendicular to the axis there: the turn the robot has made since its start. Unlike a
/// velocity, it accumulates, so a slow drift that the rolling zig-zag hides from the lateral
/// velocity still grows along the rollout. h₀ is the sample's own start under either heading
/// rule: the term asks the robot not to turn, which a policy without heading can do, rather
/// than to face +x again after a warm-up that turned it. Expanded to second order in
/// Gauss–Newton form (lxx = 2w JJᵀ), J by central differences over the axis face's three nodes.
///
/// Optionally `spin_weight`·ω_z², ω_z = L_z / I_zz ([`spin_about_vertical`]): the robot turns
/// by spinning about the vertical as it tips and lands, and tipping over a ground edge does
/// not spin it (its axis is horizontal), so the term charges the turn where it is made without
/// charging the rolling, as the belt axis's wobble over each tip charges the yaw term.
#[derive(Clone, Debug)]
pub struct TrainingCost {
    pub step: StepCost,
    /// Weight of the squared lateral CoM velocity (cost per (m/s)²).
    pub lateral_weight: f64,
    /// Weight of the squared turn of the belt axis since the first state.
    pub yaw_weight: f64,
    /// Weight of the squared spin about the vertical (cost per (rad/s)²).
    pub spin_weight: f64,
    /// The speed limit along the heading (m/s; 0: off) and the weight of the squared excess
    /// over it (cost per (m/s)²).
    pub speed_limit_m_s: f64,
    pub speed_limit_weight: f64,
}

impl TrainingCost {
    pub fn new(config: &TrainConfig) -> Self {
        Self {
            step: step_cost(config),
            lateral_weight: config.lateral_velocity_weight,
            yaw_weight: config.yaw_weight,
            spin_weight: config.spin_weight,
            speed_limit_m_s: config.speed_limit_m_s,
            speed_limit_weight: config.speed_limit_weight,
        }
    }
}

impl TrainingCost {
    /// The cost with heading h = `step.heading` at (x, u), for a sample whose first state is
    /// `x0` (none: a settled start, heading +x).
    fn expand_along(
        &self,
        step: &StepCost,
        x0: Option<&[f64]>,
        x: &[f64],
        u: &[f64],
        d: &mut PointDerivatives,
    ) -> f64 {
        let l = step.expand_at(0, x, u, d)
            + self.add_yaw(x0, x, d)
            + self.add_spin(x, d)
            + self.add_speed_limit(step.heading, x, d);
        // v_s = v_com · ŝ, ŝ = ẑ × h.
        let h = step.heading;
        let side = [-h[1], h[0], 0.0];
        l + add_squared_velocity(self.lateral_weight, side, 0.0, false, x, d)
    }
}

impl TrainingCost {
    /// Adds the yaw term's derivatives to `d` and returns its value.
    fn add_yaw(&self, x0: Option<&[f64]>, x: &[f64], d: &mut PointDerivatives) -> f64 {
        if self.yaw_weight == 0.0 {
            return 0.0;
        }
        let h0 = x0.map_or([1.0, 0.0, 0.0], |x0| belt_heading(&node_positions(x0)));
        let mut nodes = node_positions(x);
        // The plane's normal with the outward sign of the unperturbed robot, so that a
        // difference step never flips it.
        let plane = |n: &[[f64; 3]; NODES]| face_plane_normal(n, BELT_AXIS_FACE);
        let sign = dot(plane(&nodes), face_normal(&nodes, BELT_AXIS_FACE)).signum();
        let turn = |n: &[[f64; 3]; NODES]| sign * dot(plane(n), h0);
        let r = turn(&nodes);
        // The axis depends on its face's three nodes (the others only orient it).
        const STEP_M: f64 = 1e-6;
        let mut jac = [(0usize, 0.0f64); 9];
        for (j, &node) in FACES_NODES[BELT_AXIS_FACE].iter().enumerate() {
            for k in 0..3 {
                let p = nodes[node][k];
                nodes[node][k] = p + STEP_M;
                let up = turn(&nodes);
                nodes[node][k] = p - STEP_M;
                let down = turn(&nodes);
                nodes[node][k] = p;
                jac[3 * j + k] = (POS_OFFSET + 3 * node + k, (up - down) / (2.0 * STEP_M));
            }
        }
        let w = self.yaw_weight;
        for &(a, ja) in &jac {
            d.lx[a] += 2.0 * w * r * ja;
            for &(b, jb) in &jac {
                d.lxx[(a, b)] += 2.0 * w * ja * jb;
            }
        }
        w * r * r
    }
}

impl TrainingCost {
    /// Adds the spin term's derivatives to `d` (Gauss–Newton: lxx = 2w JJᵀ, J exact) and returns
    /// its value.
    fn add_spin(&self, x: &[f64], d: &mut PointDerivatives) -> f64 {
        if self.spin_weight == 0.0 {
            return 0.0;
        }
        let (w, mut jac) = (self.spin_weight, [0.0; 2 * 3 * NODES]);
        let s = spin_about_vertical(x, &mut jac);
        // jac holds the position block, then the velocity block.
        let at = |i: usize| match i < 3 * NODES {
            true => POS_OFFSET + i,
            false => VEL_OFFSET + i - 3 * NODES,
        };
        for (i, &ja) in jac.iter().enumerate() {
            d.lx[at(i)] += 2.0 * w * s * ja;
            for (j, &jb) in jac.iter().enumerate() {
                d.lxx[(at(i), at(j))] += 2.0 * w * ja * jb;
            }
        }
        w * s * s
    }
}

/// The robot's spin about the vertical through its CoM, ω_z = L_z / I_zz (rad/s), from a state
/// whose node positions are relative to the CoM, with its gradient written to `jac` (the 36
/// position entries, then the 36 velocity entries). Each rod is uniform, of
/// equal mass (the mass cancels): with ends a, b (positions p, velocities v, horizontal parts
/// for I), L_z = ⅓(p_a × v_a + p_b × v_b)_z + ⅙(p_a × v_b + p_b × v_a)_z and
/// I_zz = ⅓(|p_a|² + |p_b|² + p_a · p_b) over the horizontal components. Absolute velocities
/// give L about the CoM because the positions sum to zero. A rigid turn at ω about the
/// vertical gives exactly ω; a rigid tip about a horizontal axis gives I_xz ω / I_zz, which the
/// near-isotropic inertia of the six-bar keeps small.
pub fn spin_about_vertical(x: &[f64], jac: &mut [f64; 2 * 3 * NODES]) -> f64 {
    let p = |n: usize, k: usize| x[POS_OFFSET + 3 * n + k];
    let v = |n: usize, k: usize| x[VEL_OFFSET + 3 * n + k];
    let cross_z = |a: usize, b: usize| p(a, 0) * v(b, 1) - p(a, 1) * v(b, 0);
    let (mut l, mut i_zz) = (0.0, 0.0);
    for &(a, b) in &RODS_NODES {
        l += (cross_z(a, a) + cross_z(b, b)) / 3.0 + (cross_z(a, b) + cross_z(b, a)) / 6.0;
        i_zz += (0..2)
            .map(|k| p(a, k) * p(a, k) + p(b, k) * p(b, k) + p(a, k) * p(b, k))
            .sum::<f64>()
            / 3.0;
    }
    let s = l / i_zz;
    // ∂s = (∂L − s ∂I) / I.
    let vel = 3 * NODES;
    for &(a, b) in &RODS_NODES {
        for (n, m) in [(a, b), (b, a)] {
            let (dl_px, dl_py) = (
                v(n, 1) / 3.0 + v(m, 1) / 6.0,
                -v(n, 0) / 3.0 - v(m, 0) / 6.0,
            );
            let (dl_vx, dl_vy) = (
                -p(n, 1) / 3.0 - p(m, 1) / 6.0,
                p(n, 0) / 3.0 + p(m, 0) / 6.0,
            );
            let di = |k: usize| (2.0 * p(n, k) + p(m, k)) / 3.0;
            jac[3 * n] = (dl_px - s * di(0)) / i_zz;
            jac[3 * n + 1] = (dl_py - s * di(1)) / i_zz;
            jac[3 * n + 2] = 0.0;
            jac[vel + 3 * n] = dl_vx / i_zz;
            jac[vel + 3 * n + 1] = dl_vy / i_zz;
            jac[vel + 3 * n + 2] = 0.0;
        }
    }
    s
}

impl TrainingCost {
    /// Adds the speed limit's derivatives to `d` and returns its value: w·max(0, v_h − v*)², v_h
    /// the CoM velocity along `heading`. v_h is linear in x, so where the limit is exceeded the
    /// term is exactly quadratic; below it the term and its derivatives are zero.
    fn add_speed_limit(&self, heading: [f64; 3], x: &[f64], d: &mut PointDerivatives) -> f64 {
        if self.speed_limit_m_s == 0.0 {
            return 0.0;
        }
        let (w, limit) = (self.speed_limit_weight, self.speed_limit_m_s);
        add_squared_velocity(w, heading, limit, true, x, d)
    }
}

/// Adds w·r² to `d` and returns it, r = v_com · `dir` − `offset`: linear in x (each node's
/// velocity weighs `dir`/12), so the term is exactly quadratic; `one_sided`: zero, with its
/// derivatives, where r ≤ 0.
fn add_squared_velocity(
    w: f64,
    dir: [f64; 3],
    offset: f64,
    one_sided: bool,
    x: &[f64],
    d: &mut PointDerivatives,
) -> f64 {
    let r = dot(StepCost::com_velocity(x), dir) - offset;
    if w == 0.0 || (one_sided && r <= 0.0) {
        return 0.0;
    }
    let e = dir.map(|c| c / NODES as f64);
    for i in 0..NODES {
        for k in 0..3 {
            let a = VEL_OFFSET + 3 * i + k;
            d.lx[a] += 2.0 * w * r * e[k];
            for j in 0..NODES {
                for m in 0..3 {
                    d.lxx[(a, VEL_OFFSET + 3 * j + m)] += 2.0 * w * e[k] * e[m];
                }
            }
        }
    }
    w * r * r
}

impl LocalCost for TrainingCost {
    fn expand_at(&self, _t: usize, x: &[f64], u: &[f64], d: &mut PointDerivatives) -> f64 {
        self.expand_along(&self.step, None, x, u, d)
    }

    fn expand_sample_at(
        &self,
        x0: &[f64],
        _t: usize,
        x: &[f64],
        u: &[f64],
        d: &mut PointDerivatives,
    ) -> f64 {
        self.expand_along(&self.step.at_start(x0), Some(x0), x, u, d)
    }
}
