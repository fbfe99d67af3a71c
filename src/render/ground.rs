//! The ground as `render` draws it: the plane z = 0 plus boxes.
//!
//! The boxes are read from the simulator's own ground colliders (built by
//! [`tt4_shared::sim::terrain::insert_ground`] into a scratch set), so whatever blocks a terrain kind
//! adds are drawn where the robot meets them, with no second copy of the terrain generator here.
//! Each collider is drawn as its bounding box: exact for the axis-aligned blocks of rough ground, an
//! outline for anything else.

use rapier3d::prelude::ColliderSet;
use tt4_shared::params::TerrainParams;

/// An axis-aligned box of ground (m, world).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// Larger than any real ground feature (m): what is bigger is the half-space or a plane.
const MAX_FEATURE_M: f64 = 1.0e3;

/// The boxes standing on the ground plane of `terrain` (none for flat ground).
pub fn ground_boxes(terrain: &TerrainParams) -> Vec<GroundBox> {
    let mut colliders = ColliderSet::new();
    // Friction does not change the geometry.
    tt4_shared::sim::terrain::insert_ground(&mut colliders, terrain, 1.0);
    colliders
        .iter()
        .filter(|(_, c)| c.shape().as_halfspace().is_none())
        .map(|(_, c)| {
            let aabb = c.compute_aabb();
            let v = |p: rapier3d::prelude::Vector| [f64::from(p.x), f64::from(p.y), f64::from(p.z)];
            GroundBox {
                min: v(aabb.mins),
                max: v(aabb.maxs),
            }
        })
        .filter(|b| {
            (0..3).all(|k| {
                b.min[k].is_finite() && b.max[k].is_finite() && b.max[k] - b.min[k] < MAX_FEATURE_M
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tt4_shared::params::TerrainKind;

    #[test]
    fn flat_ground_has_no_boxes_and_rough_ground_has_its_blocks() {
        let mut t = TerrainParams::default();
        assert!(ground_boxes(&t).is_empty());
        t.kind = TerrainKind::Rough;
        let boxes = ground_boxes(&t);
        assert!(boxes.len() > 100, "{}", boxes.len());
        for b in &boxes {
            assert!(b.min[2].abs() < 1e-6, "blocks stand on z = 0: {b:?}");
            assert!(b.max[2] <= t.block_height_m + 1e-6);
            assert!((b.max[0] - b.min[0] - t.block_size_m).abs() < 1e-4);
        }
        // The flat patch around the start is kept.
        assert!(boxes.iter().all(|b| b.max[0] <= -0.74
            || b.min[0] >= 0.74
            || b.max[1] <= -0.74
            || b.min[1] >= 0.74));
    }
}
