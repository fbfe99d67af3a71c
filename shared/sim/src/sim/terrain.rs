//! Ground models. Every kind is the plane z = 0 plus fixed boxes, listed by [`ground_boxes`] (one
//! definition for the simulator's colliders and for renderers):
//!
//! - `flat`: the plane alone;
//! - `rough` ([`rough_blocks`]): seeded random-height blocks on a square grid;
//! - `steps` ([`step_platforms`]): platforms across the heading, alternating with gaps;
//! - `rubble` ([`rubble_boxes`]): scattered seeded boxes of random size, height and yaw;
//! - `slope` ([`slope_ramp`]): one rotated slab whose top face rises along +x.
//!
//! All but `flat` keep the square |x|, |y| < [`START_PATCH_HALF_M`] flat, so that every start
//! state settles on the same footing (rough ground, as it always did, only leaves out the blocks
//! centred inside it: those on its edge reach a quarter block in). [`ground_height_m`] gives the
//! height of the top surface.

use crate::params::{TerrainKind, TerrainParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

pub use crate::params::START_PATCH_HALF_M;

/// Half thickness of the slope's slab (m): thick enough that no rod reaches under it.
const SLAB_HALF_THICKNESS_M: f64 = 0.5;

/// One fixed box of the ground.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct GroundBox {
    /// Centre (m, world frame).
    pub centre_m: [f64; 3],
    /// Half extents along the box's own x, y, z axes (m).
    pub half_extents_m: [f64; 3],
    /// Orientation, box frame → world, as a unit quaternion [w, x, y, z].
    pub rotation_wxyz: [f64; 4],
}

const IDENTITY: [f64; 4] = [1.0, 0.0, 0.0, 0.0];

impl GroundBox {
    fn axis_aligned(centre_m: [f64; 3], half_extents_m: [f64; 3]) -> Self {
        Self {
            centre_m,
            half_extents_m,
            rotation_wxyz: IDENTITY,
        }
    }

    /// `v` (box frame) rotated into the world frame.
    fn rotate(&self, v: [f64; 3]) -> [f64; 3] {
        let [w, x, y, z] = self.rotation_wxyz;
        // v + 2w (q × v) + 2 q × (q × v), q = (x, y, z).
        let c = |a: [f64; 3], b: [f64; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let q = [x, y, z];
        let t = c(q, v);
        let u = c(q, t);
        [0, 1, 2].map(|i| v[i] + 2.0 * (w * t[i] + u[i]))
    }

    /// Height (m) of the box's top face above the point (x, y), if the vertical line through it
    /// meets that face (a face whose normal points up: yawed or pitched boxes).
    pub fn top_at(&self, x: f64, y: f64) -> Option<f64> {
        let axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]].map(|a| self.rotate(a));
        let (n, h, c) = (axes[2], self.half_extents_m, self.centre_m);
        if n[2] <= 1e-9 {
            return None;
        }
        let z = c[2] + (h[2] - n[0] * (x - c[0]) - n[1] * (y - c[1])) / n[2];
        let d = [x - c[0], y - c[1], z - c[2]];
        let local = |a: [f64; 3]| a[0] * d[0] + a[1] * d[1] + a[2] * d[2];
        let inside = local(axes[0]).abs() <= h[0] && local(axes[1]).abs() <= h[1];
        inside.then_some(z)
    }
}

/// Height (m) of the ground's top surface at (x, y): the highest box top there, or 0.
pub fn ground_height_m(boxes: &[GroundBox], x: f64, y: f64) -> f64 {
    boxes
        .iter()
        .filter_map(|b| b.top_at(x, y))
        .fold(0.0, f64::max)
}

/// The boxes of `terrain` on top of the plane z = 0, in the order they are inserted.
pub fn ground_boxes(terrain: &TerrainParams) -> Vec<GroundBox> {
    match terrain.kind {
        TerrainKind::Flat => Vec::new(),
        TerrainKind::Rough => rough_blocks(terrain),
        TerrainKind::Steps => step_platforms(terrain),
        TerrainKind::Rubble => rubble_boxes(terrain),
        TerrainKind::Slope => vec![slope_ramp(terrain)],
    }
}

fn on_start_patch(x: f64, y: f64, margin_m: f64) -> bool {
    x.abs() < START_PATCH_HALF_M + margin_m && y.abs() < START_PATCH_HALF_M + margin_m
}

/// Rough ground: `extent_m / block_size_m` blocks per side, heights uniform in
/// [0, `block_height_m`]; blocks lower than 0.1 mm are left out.
pub fn rough_blocks(terrain: &TerrainParams) -> Vec<GroundBox> {
    let mut rng = ChaCha8Rng::seed_from_u64(terrain.seed);
    let n = (terrain.extent_m / terrain.block_size_m).round() as i64;
    let half = terrain.block_size_m / 2.0;
    let mut out = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let cx = (i - n / 2) as f64 * terrain.block_size_m;
            let cy = (j - n / 2) as f64 * terrain.block_size_m;
            let h = rng.random::<f64>() * terrain.block_height_m;
            if on_start_patch(cx, cy, 0.0) || h < 1e-4 {
                continue;
            }
            out.push(GroundBox::axis_aligned(
                [cx, cy, h / 2.0],
                [half, half, h / 2.0],
            ));
        }
    }
    out
}

/// Steps: platforms `step_height_m` high, `step_run_m` long along +x and `extent_m` wide, the
/// first at the edge of the start patch, each followed by a ground-level gap of the same run, up
/// to x = `extent_m` / 2. Every run the robot meets a vertical edge, up or down.
pub fn step_platforms(terrain: &TerrainParams) -> Vec<GroundBox> {
    let (run, h) = (terrain.step_run_m, terrain.step_height_m);
    let mut out = Vec::new();
    let mut x0 = START_PATCH_HALF_M;
    while x0 + run <= terrain.extent_m / 2.0 {
        out.push(GroundBox::axis_aligned(
            [x0 + run / 2.0, 0.0, h / 2.0],
            [run / 2.0, terrain.extent_m / 2.0, h / 2.0],
        ));
        x0 += 2.0 * run;
    }
    out
}

/// Rubble: [`TerrainParams::rubble_draws`] boxes with centres uniform over the extent, footprint
/// sides uniform in [`rubble_min_size_m`, `rubble_max_size_m`], heights uniform in
/// [`rubble_min_height_m`, `rubble_max_height_m`] and yaw uniform in [0, π), seeded by `seed`;
/// boxes that could reach into the start patch are dropped (their draws still consumed, so the
/// rest of the field does not depend on the patch).
///
/// [`rubble_min_size_m`]: TerrainParams::rubble_min_size_m
/// [`rubble_max_size_m`]: TerrainParams::rubble_max_size_m
/// [`rubble_min_height_m`]: TerrainParams::rubble_min_height_m
/// [`rubble_max_height_m`]: TerrainParams::rubble_max_height_m
pub fn rubble_boxes(terrain: &TerrainParams) -> Vec<GroundBox> {
    let t = terrain;
    let mut rng = ChaCha8Rng::seed_from_u64(t.seed);
    let mut uniform = |lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
    let half_extent = t.extent_m / 2.0;
    let mut out = Vec::new();
    for _ in 0..t.rubble_draws() {
        let (cx, cy) = (
            uniform(-half_extent, half_extent),
            uniform(-half_extent, half_extent),
        );
        let (sx, sy) = (
            uniform(t.rubble_min_size_m, t.rubble_max_size_m),
            uniform(t.rubble_min_size_m, t.rubble_max_size_m),
        );
        let h = uniform(t.rubble_min_height_m, t.rubble_max_height_m);
        let yaw = uniform(0.0, std::f64::consts::PI);
        if on_start_patch(cx, cy, sx.hypot(sy) / 2.0) {
            continue;
        }
        let (s, c) = (yaw / 2.0).sin_cos();
        out.push(GroundBox {
            centre_m: [cx, cy, h / 2.0],
            half_extents_m: [sx / 2.0, sy / 2.0, h / 2.0],
            rotation_wxyz: [c, 0.0, 0.0, s],
        });
    }
    out
}

/// Slope: a slab pitched by `slope_deg` whose top face starts on the ground at the edge of the
/// start patch (x = [`START_PATCH_HALF_M`], z = 0) and rises along +x up to x = `extent_m` / 2,
/// `extent_m` wide. Its end face there lies below the plane, so the only discontinuity is the
/// kink in the surface.
pub fn slope_ramp(terrain: &TerrainParams) -> GroundBox {
    let theta = terrain.slope_deg.to_radians();
    let run = terrain.extent_m / 2.0 - START_PATCH_HALF_M;
    let half_len = run / 2.0 / theta.cos();
    // The top face's normal (−sin θ, 0, cos θ); the slab's centre lies half a thickness below the
    // middle of that face.
    let t = SLAB_HALF_THICKNESS_M;
    let top_mid = [START_PATCH_HALF_M + run / 2.0, 0.0, run / 2.0 * theta.tan()];
    let (s, c) = (-theta / 2.0).sin_cos();
    GroundBox {
        centre_m: [
            top_mid[0] + t * theta.sin(),
            0.0,
            top_mid[2] - t * theta.cos(),
        ],
        half_extents_m: [half_len, terrain.extent_m / 2.0, t],
        rotation_wxyz: [c, 0.0, s, 0.0],
    }
}

/// Inserts the ground colliders (fixed, friction `friction`, no restitution) into `colliders`:
/// the plane z = 0, then [`ground_boxes`].
pub fn insert_ground(colliders: &mut ColliderSet, terrain: &TerrainParams, friction: f64) {
    let ground = |b: ColliderBuilder| {
        b.friction(friction as f32)
            .friction_combine_rule(CoefficientCombineRule::Average)
            .restitution(0.0)
            .restitution_combine_rule(CoefficientCombineRule::Min)
    };
    colliders.insert(ground(ColliderBuilder::halfspace(
        rapier3d::na::Unit::new_unchecked(Vector::Z),
    )));
    for b in ground_boxes(terrain) {
        let [hx, hy, hz] = b.half_extents_m.map(|v| v as f32);
        let [cx, cy, cz] = b.centre_m.map(|v| v as f32);
        let mut block = ColliderBuilder::cuboid(hx, hy, hz);
        // Axis-aligned blocks are placed by translation alone, as rough ground always was.
        block = if b.rotation_wxyz == IDENTITY {
            block.translation(Vector::new(cx, cy, cz))
        } else {
            let [w, x, y, z] = b.rotation_wxyz.map(|v| v as f32);
            let rotation = Rotation::from_xyzw(x, y, z, w).normalize();
            block.position(Pose::from_parts(Vector::new(cx, cy, cz), rotation))
        };
        colliders.insert(ground(block));
    }
}
