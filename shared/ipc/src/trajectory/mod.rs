//! The trajectory channels: workers → learner, and the gateway's robot rollouts
//! ([`TrajectoryStream`]). A worker loans a sample, the rollout writes X
//! (T × 96), U (T × 24), O (T × dO) and the per-step cost (T) straight into it, and `send()`
//! hands the chunk to the learner, which reads the same memory in place — once, into the
//! condition's sample store — and releases it: no serialisation and no intermediate buffer.
//!
//! Payload: one `[f64]` of [`TrajectoryLayout::len`] values holding four consecutive blocks,
//! X, U, O (each row-major, one row per control step) and cost. Metadata lives in the
//! [`TrajectoryHeader`] (iceoryx2 user header).
//!
//! Submodules: `publisher` (the worker's end) and `subscriber` (the learner's end).

mod publisher;
mod subscriber;

pub use publisher::{TrajectoryLoan, TrajectoryPublisher};
pub use subscriber::{TrajectorySample, TrajectorySubscriber};

use crate::names;
use crate::{IpcError, IpcNode, IpcService, RunDomain, iox};
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use std::ops::Range;
use std::time::Duration;
use tt4_model::state::{ACTION_DIM, STATE_DIM};
use tt4_model::trajectory::{Invalid, TrajectoryView};

/// Smallest and largest observation dimension dO.
pub const DIM_O_RANGE: std::ops::RangeInclusive<usize> = 3..=60;

/// Which trajectory channel a port is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrajectoryStream {
    /// Training rollouts, workers → learner ([`names::TRAJECTORY`]).
    Training,
    /// Rollouts recorded on the robot by the gateway ([`names::HARDWARE_TRAJECTORY`]).
    Hardware,
}

impl TrajectoryStream {
    /// The service (and event) name of the channel.
    pub const fn service(self) -> &'static str {
        match self {
            Self::Training => names::TRAJECTORY,
            Self::Hardware => names::HARDWARE_TRAJECTORY,
        }
    }

    /// Opens (or creates) the channel's service with the run's trajectory QoS.
    pub(crate) fn open(
        self,
        node: &IpcNode,
        domain: &RunDomain,
    ) -> Result<PortFactory<IpcService, [f64], TrajectoryHeader>, IpcError> {
        domain
            .ipc()
            .trajectory_qos()
            .apply(
                node.service_builder(&names::service_name(self.service())?)
                    .publish_subscribe::<[f64]>()
                    .user_header::<TrajectoryHeader>(),
            )
            .open_or_create()
            .map_err(iox("opening trajectory service"))
    }
}

/// Metadata of one trajectory sample. `#[repr(C)]`, 88 bytes, no padding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("tt4::ipc::TrajectoryHeader")]
pub struct TrajectoryHeader {
    /// Run this sample belongs to (set by the publisher from its domain).
    pub run_id: u64,
    /// Version of the global policy the worker had when it sampled.
    pub policy_version: u64,
    /// Wall-clock time (ns since the Unix epoch) of the loan (set by the publisher).
    pub loaned_unix_ns: u64,
    /// Wall time (ns) the worker spent building start states (a base's settle, a warm-up)
    /// since the sample it sent before; the iteration's time budget sums it.
    pub warmup_ns: u64,
    /// Wall time (ns) of re-settling this sample's drawn robot.
    pub settle_ns: u64,
    /// Wall time (ns) of this sample's rollout.
    pub rollout_ns: u64,
    /// GPS iteration k.
    pub iteration: u32,
    /// Condition m (initial base face).
    pub condition: u32,
    /// Sample index within (iteration, condition).
    pub sample: u32,
    /// Id of the worker that produced it.
    pub worker_id: u32,
    /// Horizon T (control steps).
    pub horizon: u32,
    /// State dimension dX (set by the publisher: 96).
    pub dim_x: u32,
    /// Action dimension dU (set by the publisher: 24).
    pub dim_u: u32,
    /// Observation dimension dO (set by the publisher).
    pub dim_o: u32,
    /// 1 if the rollout is valid, 0 otherwise; kept in step with `reason` by `set_validity`.
    pub valid: u32,
    /// 0 for a valid rollout, else the [`Invalid`] code of why not.
    pub reason: u32,
}

impl Default for TrajectoryHeader {
    /// All zero except: valid (reason 0).
    fn default() -> Self {
        Self {
            run_id: 0,
            policy_version: 0,
            loaned_unix_ns: 0,
            warmup_ns: 0,
            settle_ns: 0,
            rollout_ns: 0,
            iteration: 0,
            condition: 0,
            sample: 0,
            worker_id: 0,
            horizon: 0,
            dim_x: 0,
            dim_u: 0,
            dim_o: 0,
            valid: 1,
            reason: 0,
        }
    }
}

impl TrajectoryHeader {
    /// Sets the valid flag and reason together: `None` is a valid rollout.
    pub fn set_validity(&mut self, invalid: Option<Invalid>) {
        self.valid = u32::from(invalid.is_none());
        self.reason = invalid.map_or(0, Invalid::code);
    }

    /// Records the worker's wall time on this sample (see the `_ns` fields).
    pub fn set_work(&mut self, warmup: Duration, settle: Duration, rollout: Duration) {
        let ns = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        (self.warmup_ns, self.settle_ns, self.rollout_ns) = (ns(warmup), ns(settle), ns(rollout));
    }

    /// True only when the flag is set and no reason is given.
    pub fn is_valid(&self) -> bool {
        self.valid == 1 && self.reason == 0
    }

    /// Why the rollout is invalid (`None` if it is valid, or for a code this build does not
    /// know: [`Self::is_valid`] is what decides).
    pub fn invalid_reason(&self) -> Option<Invalid> {
        Invalid::from_code(self.reason)
    }
}

/// Where X, U, O and cost sit in a trajectory payload of horizon T and observation size dO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrajectoryLayout {
    /// T.
    pub horizon: usize,
    /// dO.
    pub dim_o: usize,
}

impl TrajectoryLayout {
    /// Values per control step: dX + dU + dO + 1.
    pub const fn step_len(&self) -> usize {
        STATE_DIM + ACTION_DIM + self.dim_o + 1
    }

    /// Payload length (f64 values).
    pub const fn len(&self) -> usize {
        self.horizon * self.step_len()
    }

    /// True for T = 0.
    pub const fn is_empty(&self) -> bool {
        self.horizon == 0
    }

    /// X, T × dX row-major.
    pub const fn x(&self) -> Range<usize> {
        0..self.horizon * STATE_DIM
    }

    /// U, T × dU row-major.
    pub const fn u(&self) -> Range<usize> {
        self.x().end..self.x().end + self.horizon * ACTION_DIM
    }

    /// O, T × dO row-major.
    pub const fn o(&self) -> Range<usize> {
        self.u().end..self.u().end + self.horizon * self.dim_o
    }

    /// Per-step cost, T.
    pub const fn cost(&self) -> Range<usize> {
        self.o().end..self.o().end + self.horizon
    }
}

/// A trajectory received over iceoryx2 is read in place, in shared memory.
impl TrajectoryView for TrajectorySample {
    fn x(&self) -> &[f64] {
        TrajectorySample::x(self)
    }
    fn u(&self) -> &[f64] {
        TrajectorySample::u(self)
    }
    fn o(&self) -> &[f64] {
        TrajectorySample::o(self)
    }
    fn cost(&self) -> &[f64] {
        TrajectorySample::cost(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_blocks_are_consecutive_and_cover_the_payload() {
        let l = TrajectoryLayout {
            horizon: 50,
            dim_o: 6,
        };
        assert_eq!(l.len(), 50 * (96 + 24 + 6 + 1));
        assert_eq!((l.x().start, l.x().end), (0, 50 * 96));
        assert_eq!((l.u().start, l.u().len()), (50 * 96, 50 * 24));
        assert_eq!((l.o().start, l.o().len()), (50 * 120, 50 * 6));
        assert_eq!((l.cost().start, l.cost().end), (50 * 126, l.len()));
    }

    #[test]
    fn validity_flag_and_reason_move_together() {
        let mut h = TrajectoryHeader::default();
        assert!(h.is_valid());
        h.set_validity(Some(Invalid::NodeTooFast));
        assert_eq!((h.valid, h.reason), (0, 3));
        assert!(!h.is_valid());
        assert_eq!(h.invalid_reason(), Some(Invalid::NodeTooFast));
        h.set_validity(None);
        assert!(h.is_valid());
        h.reason = 99;
        assert!(!h.is_valid());
        assert_eq!(h.invalid_reason(), None);
        for code in 1..6 {
            assert_eq!(Invalid::from_code(code).unwrap().code(), code);
        }
        assert_eq!(Invalid::from_code(0), None);
        assert_eq!(std::mem::size_of::<TrajectoryHeader>(), 88);
    }
}
