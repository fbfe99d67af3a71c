//! Observation spaces: what the global policy sees, selectable by name — their names, blocks,
//! sizes and which sensor reads each entry. The readings themselves come from the simulator
//! (`tt4_shared::obs::Observe`) or, on the robot, from the gateway's frames.
//!
//! Accelerometers sit at rod centres and measure specific force f = a − g (so a robot at rest reads
//! −g, i.e. +9.81 m/s² up), averaged over the last control step (a 10 Hz box filter). Each rod has two
//! sensing axes: its own axis (b → a of [`crate::geometry::RODS_NODES`]), and the radial axis — the
//! direction from the robot's centre to the rod's centre, made orthogonal to the rod. The radial axis
//! stands for an IMU that cannot spin about the rod (on the TT-4 the cables hold the end caps; in the
//! model the anchors are on the axis, so the capsule's own spin is a modelling artefact we ignore).
//!
//! | name | dim | content |
//! |---|---|---|
//! | `acc12` | 12 | both axes of every rod |
//! | `acc6` | 6 | the rod axis of every rod (the hardware's six 1-D sensors) |
//! | `acc3` | 3 | the rod axis of rods 0, 2, 4 (one per orthogonal pair: mutually non-parallel) |
//! | `acc12-nograv`, `acc6-nograv`, `acc3-nograv` | 12, 6, 3 | the same with gravity removed (a, not a − g) |
//! | `gravity` | 12 | −g on both axes of every rod (orientation only) |
//! | `rods` | 18 | rod vectors a − b (m) in the world frame |
//! | `motors` | 24 | motor rest lengths (m) |
//! | `command` | 24 | the previous control step's motor command (m, window-clamped) |
//! | `acc6-prev` | 6 | the `acc6` readings of the previous control step |
//!
//! Spaces combine with `+`, e.g. `rods+motors` (42-d), in the order written.

use crate::params::ParamError;
use crate::state::{CABLES, RODS};

/// One elementary observation block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObsBlock {
    Acc12 {
        gravity: bool,
    },
    Acc6 {
        gravity: bool,
    },
    Acc3 {
        gravity: bool,
    },
    Gravity,
    Rods,
    Motors,
    /// The last motor command (24-d, m): what the motors head to once the control delay has
    /// passed. With latency the encoders lag it; the gateway knows it without a sensor.
    Command,
    /// The `acc6` readings of the previous control step (6-d, m/s²): with the current ones, the
    /// rods' rate of tilt, which a delayed command needs to act ahead. The current readings at a
    /// rollout's start (the robot is at rest). Simulation only: measured and not adopted
    /// (docs/results/sim-to-real.md, "Levers on the latency"), so the gateway does not build it.
    Acc6Previous,
    /// The goal direction (world +x) along each rod's axis (6-d): what a rod-axis magnetometer
    /// reads when its field is calibrated to point at the goal. Simulation only: the TT-4's
    /// gateway does not read magnetometers.
    Compass,
}

/// What reads an observation channel, for the sensor model's bias and noise: the motor
/// encoders (m), or any other sensor (the IMUs, in m/s²; the simulation-only blocks in theirs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sensed {
    Encoder,
    Other,
}

/// The rods of `acc3` (one per orthogonal pair: mutually non-parallel).
pub const ACC3_RODS: [usize; 3] = [0, 2, 4];

impl ObsBlock {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "acc12" => Self::Acc12 { gravity: true },
            "acc6" => Self::Acc6 { gravity: true },
            "acc3" => Self::Acc3 { gravity: true },
            "acc12-nograv" => Self::Acc12 { gravity: false },
            "acc6-nograv" => Self::Acc6 { gravity: false },
            "acc3-nograv" => Self::Acc3 { gravity: false },
            "gravity" => Self::Gravity,
            "rods" => Self::Rods,
            "motors" => Self::Motors,
            "command" => Self::Command,
            "acc6-prev" => Self::Acc6Previous,
            "compass" => Self::Compass,
            _ => return None,
        })
    }

    /// Dimension of the block.
    pub fn dim(self) -> usize {
        match self {
            Self::Acc12 { .. } | Self::Gravity => 2 * RODS,
            Self::Acc6 { .. } | Self::Acc6Previous | Self::Compass => RODS,
            Self::Acc3 { .. } => 3,
            Self::Rods => 3 * RODS,
            Self::Motors | Self::Command => CABLES,
        }
    }
}

/// The names accepted by [`ObservationSpace::parse`] (each may be combined with `+`).
pub const OBS_NAMES: [&str; 12] = [
    "acc12",
    "acc6",
    "acc3",
    "acc12-nograv",
    "acc6-nograv",
    "acc3-nograv",
    "gravity",
    "rods",
    "motors",
    "command",
    "acc6-prev",
    "compass",
];

/// A named observation space, possibly a combination of blocks.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ObservationSpace {
    name: String,
    blocks: Vec<ObsBlock>,
    dim: usize,
}

impl ObservationSpace {
    /// `acc6`: the six rod-axis accelerometers, what the TT-4 measures of itself.
    pub fn acc6() -> Self {
        Self::parse("acc6").expect("acc6 is a known space")
    }

    /// `acc6+motors`: the accelerometers and the 24 encoders, the robot's whole sensor frame.
    pub fn acc6_motors() -> Self {
        Self::parse("acc6+motors").expect("acc6+motors is a known space")
    }

    /// Parses a name such as `acc3` or `rods+motors`.
    pub fn parse(name: &str) -> Result<Self, ParamError> {
        let mut blocks = Vec::new();
        for part in name.split('+') {
            let block = ObsBlock::parse(part.trim()).ok_or_else(|| {
                ParamError::new(
                    "observation space",
                    name,
                    &format!(
                        "unknown part {:?}; known: {} (combine with +)",
                        crate::quote::abridge(part),
                        OBS_NAMES.join(", ")
                    ),
                )
            })?;
            blocks.push(block);
        }
        let dim = blocks.iter().map(|b| b.dim()).sum();
        Ok(Self {
            name: name.to_string(),
            blocks,
            dim,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The entries a sensor reads, in order, and which sensor: every block but `command`, which
    /// the gateway knows exactly (sensor bias and noise apply to these only).
    pub fn sensed_channels(&self) -> Vec<(usize, Sensed)> {
        let mut channels = Vec::with_capacity(self.dim);
        let mut i = 0;
        for &b in &self.blocks {
            let kind = match b {
                ObsBlock::Command => None,
                ObsBlock::Motors => Some(Sensed::Encoder),
                _ => Some(Sensed::Other),
            };
            if let Some(kind) = kind {
                channels.extend((i..i + b.dim()).map(|c| (c, kind)));
            }
            i += b.dim();
        }
        channels
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Subtracts each rod-axis IMU's bias (m/s², rod order) from the entries of `o` that read it:
    /// the `acc6`, `acc3` and `acc6-prev` blocks and the axis entries of `acc12`.
    pub fn subtract_imu_bias(&self, bias: &[f64; RODS], o: &mut [f64]) {
        assert_eq!(o.len(), self.dim, "observation buffer of {}", self.name);
        let mut i = 0;
        for &block in &self.blocks {
            match block {
                ObsBlock::Acc6 { .. } | ObsBlock::Acc6Previous => {
                    for (v, b) in o[i..i + RODS].iter_mut().zip(bias) {
                        *v -= b;
                    }
                }
                ObsBlock::Acc3 { .. } => {
                    for (k, r) in ACC3_RODS.into_iter().enumerate() {
                        o[i + k] -= bias[r];
                    }
                }
                ObsBlock::Acc12 { .. } => {
                    for (r, b) in bias.iter().enumerate() {
                        o[i + 2 * r] -= b;
                    }
                }
                _ => {}
            }
            i += block.dim();
        }
    }

    pub fn blocks(&self) -> &[ObsBlock] {
        &self.blocks
    }
}

impl std::fmt::Display for ObservationSpace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name)
    }
}

/// Written as its name (`"acc6+motors"`), in configurations and run manifests; read back by
/// `TrainConfig`, which parses it under its own field name.
impl serde::Serialize for ObservationSpace {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.name)
    }
}

/// A field `obs_space` read from its name and parsed there (`#[serde(deserialize_with =
/// "obs_space_named")]`): an unknown part is reported under the field's own name (`obs_space =
/// sonar: unknown part …`).
pub fn obs_space_named<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<ObservationSpace, D::Error> {
    let name = <String as serde::Deserialize>::deserialize(d)?;
    ObservationSpace::parse(&name)
        .map_err(|e| serde::de::Error::custom(ParamError::new("obs_space", &name, &e.why)))
}

impl std::str::FromStr for ObservationSpace {
    type Err = ParamError;
    fn from_str(s: &str) -> Result<Self, ParamError> {
        Self::parse(s)
    }
}
