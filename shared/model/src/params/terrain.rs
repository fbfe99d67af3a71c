//! Terrain parameters (`[sim.terrain]`): the kind of ground and the sizes of each kind. The ground
//! itself is built in `tt4_shared::sim::terrain`.

use super::bounds::at_most;
use super::{ParamError, non_negative, positive};
use serde::{Deserialize, Serialize};

/// Half side of the flat square around the origin on which the start states settle (m): every
/// terrain but `flat` keeps it flat.
pub const START_PATCH_HALF_M: f64 = 1.0;

/// Terrain kinds. Every kind but `flat` keeps a flat 2 m × 2 m patch around the start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TerrainKind {
    /// A flat plane at z = 0.
    Flat,
    /// Discontinuous ground: seeded random blocks (steps) on a square grid.
    Rough,
    /// A staircase across the heading: platforms `step_height_m` high and `step_run_m` long along
    /// +x, alternating with ground-level gaps of the same run (up, down, up, …).
    Steps,
    /// Scattered seeded boxes of random footprint, height and yaw, with bare ground between.
    Rubble,
    /// A ramp rising along +x at `slope_deg`, from the edge of the start patch.
    Slope,
}

impl TerrainKind {
    /// Every kind, in the order of the documentation.
    pub const ALL: [TerrainKind; 5] = [
        Self::Flat,
        Self::Rough,
        Self::Steps,
        Self::Rubble,
        Self::Slope,
    ];

    /// The name used in TOML and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Flat => "flat",
            Self::Rough => "rough",
            Self::Steps => "steps",
            Self::Rubble => "rubble",
            Self::Slope => "slope",
        }
    }
}

impl std::fmt::Display for TerrainKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for TerrainKind {
    type Err = ParamError;
    fn from_str(s: &str) -> Result<Self, ParamError> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                ParamError::new(
                    "terrain",
                    s,
                    "known terrains: flat, rough, steps, rubble, slope",
                )
            })
    }
}

/// Terrain parameters; each kind reads only its own fields (and `extent_m`, `seed`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TerrainParams {
    pub kind: TerrainKind,
    /// Rough: maximum block height (m); heights are uniform in [0, this].
    pub block_height_m: f64,
    /// Rough: side of one square block (m).
    pub block_size_m: f64,
    /// Side of the square of ground features, centred on the start (m).
    pub extent_m: f64,
    /// Seed of the random ground (rough block heights, rubble boxes).
    pub seed: u64,
    /// Steps: height of each platform above the ground (m).
    pub step_height_m: f64,
    /// Steps: length along +x of each platform and of each gap between platforms (m).
    pub step_run_m: f64,
    /// Rubble: box heights are uniform in [`rubble_min_height_m`, `rubble_max_height_m`] (m).
    ///
    /// [`rubble_min_height_m`]: Self::rubble_min_height_m
    /// [`rubble_max_height_m`]: Self::rubble_max_height_m
    pub rubble_min_height_m: f64,
    /// Rubble: the largest box height (m).
    pub rubble_max_height_m: f64,
    /// Rubble: each side of a box footprint is uniform in [this, `rubble_max_size_m`] (m).
    pub rubble_min_size_m: f64,
    /// Rubble: the largest side of a box footprint (m).
    pub rubble_max_size_m: f64,
    /// Rubble: footprint area of the drawn boxes per ground area (dimensionless, (0, 1]; overlaps
    /// and the boxes dropped from the start patch make the covered fraction a little smaller).
    pub rubble_fill: f64,
    /// Slope: inclination of the ramp (degrees, uphill along +x).
    pub slope_deg: f64,
}

impl Default for TerrainParams {
    fn default() -> Self {
        Self {
            kind: TerrainKind::Flat,
            block_height_m: 0.05,
            block_size_m: 0.5,
            extent_m: 30.0,
            seed: 0,
            step_height_m: 0.10,
            step_run_m: 0.6,
            rubble_min_height_m: 0.03,
            rubble_max_height_m: 0.12,
            rubble_min_size_m: 0.1,
            rubble_max_size_m: 0.4,
            rubble_fill: 0.25,
            slope_deg: 10.0,
        }
    }
}

/// `extent_m` (m; 30 m by default): a 60-s rollout of the TT-4 travels about 25 m.
pub const MAX_EXTENT_M: f64 = 1000.0;
/// `block_height_m`, `step_height_m`, `rubble_max_height_m` (m; 0.05, 0.10, 0.12 m by default):
/// twice the TT-4's rod length, past which a feature is a wall.
pub const MAX_FEATURE_HEIGHT_M: f64 = 2.0;
/// `block_size_m`, `step_run_m`, `rubble_max_size_m` (m; 0.5, 0.6, 0.4 m by default).
pub const MAX_FEATURE_SIZE_M: f64 = 100.0;

/// Most ground boxes a terrain may have: the broad phase stays cheap and a typo (1 mm blocks)
/// fails at once instead of after minutes of building colliders.
const MAX_BOXES: f64 = 160_000.0;

/// `lo` and `hi` are finite and > 0 with lo ≤ hi, else an error naming the field at fault;
/// `pattern` names both fields, "{}" standing for "min" and "max".
fn positive_range(pattern: &str, lo: f64, hi: f64) -> Result<(), ParamError> {
    let field = |end: &str| format!("sim.terrain.{}", pattern.replace("{}", end));
    let (min, max) = (field("min"), field("max"));
    positive(&min, lo)?;
    positive(&max, hi)?;
    if lo > hi {
        let why = format!("must not exceed {max}");
        return Err(ParamError::new(&min, format!("{lo} (max {hi})"), &why));
    }
    Ok(())
}

impl TerrainParams {
    /// Checks the terrain fields (called by [`super::SimConfig::validate`]).
    pub fn validate(&self) -> Result<(), ParamError> {
        non_negative("sim.terrain.block_height_m", self.block_height_m)?;
        positive("sim.terrain.block_size_m", self.block_size_m)?;
        positive("sim.terrain.extent_m", self.extent_m)?;
        if self.kind == TerrainKind::Rough && self.extent_m / self.block_size_m > 400.0 {
            return Err(ParamError::new(
                "sim.terrain.block_size_m",
                self.block_size_m,
                "too small for the extent: at most 400 blocks per side",
            ));
        }
        positive("sim.terrain.step_height_m", self.step_height_m)?;
        positive("sim.terrain.step_run_m", self.step_run_m)?;
        let (h, size) = ("rubble_{}_height_m", "rubble_{}_size_m");
        positive_range(h, self.rubble_min_height_m, self.rubble_max_height_m)?;
        positive_range(size, self.rubble_min_size_m, self.rubble_max_size_m)?;
        if !(self.rubble_fill > 0.0 && self.rubble_fill <= 1.0) {
            return Err(ParamError::new(
                "sim.terrain.rubble_fill",
                self.rubble_fill,
                "must be a fraction in (0, 1]",
            ));
        }
        if !(self.slope_deg > 0.0 && self.slope_deg <= 45.0) {
            return Err(ParamError::new(
                "sim.terrain.slope_deg",
                self.slope_deg,
                "must be in (0, 45] degrees (uphill along +x; a downhill ramp would lie under \
                 the z = 0 ground, a steeper one is a wall)",
            ));
        }
        self.validate_bounds()?;
        self.validate_sizes()
    }

    /// The upper bounds above (the lower ones are [`Self::validate`]'s).
    fn validate_bounds(&self) -> Result<(), ParamError> {
        let field = |name: &str| format!("sim.terrain.{name}");
        at_most(&field("extent_m"), self.extent_m, MAX_EXTENT_M, "m")?;
        let heights = [
            ("block_height_m", self.block_height_m),
            ("step_height_m", self.step_height_m),
            ("rubble_max_height_m", self.rubble_max_height_m),
        ];
        for (name, h) in heights {
            at_most(&field(name), h, MAX_FEATURE_HEIGHT_M, "m")?;
        }
        let sizes = [
            ("block_size_m", self.block_size_m),
            ("step_run_m", self.step_run_m),
            ("rubble_max_size_m", self.rubble_max_size_m),
        ];
        for (name, size) in sizes {
            at_most(&field(name), size, MAX_FEATURE_SIZE_M, "m")?;
        }
        Ok(())
    }

    /// Rubble: boxes drawn over the extent, `rubble_fill` × area / mean footprint (the mean side
    /// squared: the two sides are independent), before those on the start patch are dropped.
    pub fn rubble_draws(&self) -> usize {
        let side = (self.rubble_min_size_m + self.rubble_max_size_m) / 2.0;
        (self.rubble_fill * self.extent_m.powi(2) / side.powi(2)).round() as usize
    }

    /// The checks that depend on the kind: features must fit beside the start patch, and their
    /// count stays bounded.
    fn validate_sizes(&self) -> Result<(), ParamError> {
        let beyond_patch_m = self.extent_m / 2.0 - START_PATCH_HALF_M;
        let needs_room = matches!(
            self.kind,
            TerrainKind::Steps | TerrainKind::Rubble | TerrainKind::Slope
        );
        if needs_room && beyond_patch_m <= 0.0 {
            return Err(ParamError::new(
                "sim.terrain.extent_m",
                self.extent_m,
                "must exceed the 2 m flat start patch",
            ));
        }
        if self.kind == TerrainKind::Steps && beyond_patch_m / (2.0 * self.step_run_m) > MAX_BOXES {
            return Err(ParamError::new(
                "sim.terrain.step_run_m",
                self.step_run_m,
                "too small for the extent: too many steps",
            ));
        }
        if self.kind == TerrainKind::Rubble && self.rubble_draws() as f64 > MAX_BOXES {
            return Err(ParamError::new(
                "sim.terrain.rubble_max_size_m",
                self.rubble_max_size_m,
                "too small for the extent and fill: more than 160 000 boxes",
            ));
        }
        Ok(())
    }
}
