//! A trajectory's data, beneath the simulator, the rollouts and the channels that carry them: the
//! buffers a rollout writes (X: T × 96, U: T × 24, O: T × dO, cost: T), an owned trajectory, read
//! access wherever one lives, and why a rollout is invalid.

use crate::state::{ACTION_DIM, STATE_DIM};

/// Where a rollout writes its trajectory; every slice is row-major with `steps` rows.
pub struct TrajectoryBuffers<'a> {
    pub x: &'a mut [f64],
    pub u: &'a mut [f64],
    pub o: &'a mut [f64],
    pub cost: &'a mut [f64],
}

/// An owned trajectory (tests, evaluation and the in-process paths).
#[derive(Clone, Debug, Default)]
pub struct Trajectory {
    pub x: Vec<f64>,
    pub u: Vec<f64>,
    pub o: Vec<f64>,
    pub cost: Vec<f64>,
}

impl Trajectory {
    pub fn zeros(steps: usize, dim_o: usize) -> Self {
        Self {
            x: vec![0.0; steps * STATE_DIM],
            u: vec![0.0; steps * ACTION_DIM],
            o: vec![0.0; steps * dim_o],
            cost: vec![0.0; steps],
        }
    }

    pub fn buffers(&mut self) -> TrajectoryBuffers<'_> {
        TrajectoryBuffers {
            x: &mut self.x,
            u: &mut self.u,
            o: &mut self.o,
            cost: &mut self.cost,
        }
    }
}

/// Read access to one sampled trajectory, wherever it lives (an owned [`Trajectory`], or an
/// iceoryx2 sample read in place in shared memory). Slices are row-major, `steps` rows each.
pub trait TrajectoryView {
    fn x(&self) -> &[f64];
    fn u(&self) -> &[f64];
    fn o(&self) -> &[f64];
    fn cost(&self) -> &[f64];
}

impl TrajectoryView for Trajectory {
    fn x(&self) -> &[f64] {
        &self.x
    }
    fn u(&self) -> &[f64] {
        &self.u
    }
    fn o(&self) -> &[f64] {
        &self.o
    }
    fn cost(&self) -> &[f64] {
        &self.cost
    }
}

/// Why a rollout is invalid. The one validity type of the project; the discriminants are
/// stable: they travel over IPC (the trajectory header's `reason`), where 0 means valid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[repr(u32)]
pub enum Invalid {
    /// A position, velocity or force became NaN or infinite.
    NonFinite = 1,
    /// rapier quarantined a body (it went non-finite inside the solver).
    Quarantine = 2,
    /// A node moved faster than `sim.max_node_speed_m_per_s`.
    NodeTooFast = 3,
    /// A cable was stretched beyond `sim.max_cable_strain` of its build length.
    CableOverstrained = 4,
    /// The rollout was cut short (a robot rollout ended by a lost link or a stop).
    Aborted = 5,
}

impl Invalid {
    pub fn code(self) -> u32 {
        self as u32
    }
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::NonFinite),
            2 => Some(Self::Quarantine),
            3 => Some(Self::NodeTooFast),
            4 => Some(Self::CableOverstrained),
            5 => Some(Self::Aborted),
            _ => None,
        }
    }
    pub fn describe(self) -> &'static str {
        match self {
            Self::NonFinite => "non-finite state",
            Self::Quarantine => "rapier quarantined a body",
            Self::NodeTooFast => "node faster than the speed limit",
            Self::CableOverstrained => "cable overstretched",
            Self::Aborted => "cut short",
        }
    }
}
