//! Ground models: a flat plane, or discontinuous rough ground made of seeded random blocks.

use crate::params::{TerrainKind, TerrainParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

/// Inserts the ground colliders (fixed, friction `friction`, no restitution) into `colliders`.
/// Rough ground keeps a flat 2 m × 2 m patch around the origin so that every start state settles on
/// the same footing.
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
    if terrain.kind == TerrainKind::Flat {
        return;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(terrain.seed);
    let n = (terrain.extent_m / terrain.block_size_m).round() as i64;
    let half = terrain.block_size_m / 2.0;
    for i in 0..n {
        for j in 0..n {
            let cx = (i - n / 2) as f64 * terrain.block_size_m;
            let cy = (j - n / 2) as f64 * terrain.block_size_m;
            let h = rng.random::<f64>() * terrain.block_height_m;
            if cx.abs() < 1.0 && cy.abs() < 1.0 || h < 1e-4 {
                continue;
            }
            let block = ColliderBuilder::cuboid(half as f32, half as f32, (h / 2.0) as f32)
                .translation(Vector::new(cx as f32, cy as f32, (h / 2.0) as f32));
            colliders.insert(ground(block));
        }
    }
}
