//! iceoryx2 IPC of the cluster: the per-run domain with its service names and QoS, the zero-copy
//! message types (trajectories, linear-Gaussian controller updates, the global policy, commands
//! and worker status), event-driven waiting, and the deal of (condition, sample) items over the
//! workers that commands carry ([`assignment`]). Built on `tt4-model` alone: no rapier.
//!
//! Every channel is a publish-subscribe service paired with an event service of the same name.
//! A sender notifies after `send()`; a receiver blocks in `receive_timeout` or in
//! [`EventWaiter::wait`], so no process busy-polls. Resource lifetimes are explicit in the types:
//! an endpoint struct owns its ports, a loan borrows its publisher and is consumed by `send()`,
//! and a received sample pins its chunk of shared memory until it is dropped.
//!
//! | channel | direction | payload | QoS |
//! |---|---|---|---|
//! | [`names::TRAJECTORY`] | worker → learner | [`TrajectoryHeader`] + `[f64]` (X, U, O, cost) | no overflow, bounded back-pressure |
//! | [`names::HARDWARE_TRAJECTORY`] | gateway → loggers | as above, recorded on the robot | as above |
//! | [`names::controller`]`(m)` | learner → workers | [`ControllerHeader`] + `[f64]` (K, k, chol Σ) | latest wins per condition, history 1 |
//! | [`names::POLICY`] | learner → workers | [`PolicyHeader`] + `[f32]` | latest wins, history 1 |
//! | [`names::COMMAND`] | learner → workers | [`Command`] | history 1 |
//! | [`names::STATUS`] | worker → learner | [`WorkerStatus`] (heartbeat) | safe overflow |
//! | [`names::VALIDATION`] | worker → learner | [`ValidationRun`] | deep queue (256 per worker) |
//! | [`names::MEMBERSHIP`] | host bridge → learner | [`Membership`] (joined hosts' workers) | history 1 |
//!
//! Ports of [`IpcService`] are `!Send`: create endpoints in the thread that uses them.
//!
//! Submodules: [`names`] (domain, service names, QoS), [`cleanup`] (releasing a run's resources), [`trajectory`],
//! [`controller`], [`policy`], [`control`] (commands and heartbeats), [`membership`] (joined hosts' workers),
//! [`validation`] (validation runs), [`events`] (waiting) and
//! [`mod@bench`] (`tt4-cluster bench ipc`).

pub mod assignment;
pub mod bench;
pub mod cleanup;
pub mod control;
pub mod controller;
pub mod events;
pub mod membership;
pub mod names;
pub mod policy;
pub mod trajectory;
pub mod validation;

pub use cleanup::clean_stale_nodes;
pub use control::{
    Command, CommandKind, CommandPublisher, CommandSubscriber, SamplingMode, StatusPublisher,
    StatusSubscriber, WorkerState, WorkerStatus,
};
pub use controller::{
    ControllerHeader, ControllerLoan, ControllerPublisher, ControllerSample, ControllerSubscriber,
    controller_flat_len,
};
pub use events::{EventWaiter, Wake, WakeSet, Wakeable, termination_requested};
pub use membership::{Membership, MembershipPublisher, MembershipSubscriber};
pub use names::{IpcConfig, RunDomain};
pub use policy::{PolicyHeader, PolicyLoan, PolicyPublisher, PolicySample, PolicySubscriber};
pub use trajectory::{
    TrajectoryHeader, TrajectoryLayout, TrajectoryLoan, TrajectoryPublisher, TrajectorySample,
    TrajectoryStream, TrajectorySubscriber,
};
pub use validation::{ValidationRun, ValidationRunPublisher, ValidationRunSubscriber};

use iceoryx2::port::event_id::EventId;

/// The iceoryx2 service variant of every cluster process (inter-process, ports not thread-safe).
pub type IpcService = iceoryx2::service::ipc::Service;
/// A node of [`IpcService`]; owns the ports created from it.
pub type IpcNode = iceoryx2::node::Node<IpcService>;

/// Event id a sender emits after publishing data.
pub const EVENT_DATA: EventId = EventId::new(1);
/// Event id iceoryx2 emits when a notifier's dead node has been cleaned up (a peer crashed).
pub const EVENT_NOTIFIER_DEAD: EventId = EventId::new(254);
/// Largest event id of every event service.
pub(crate) const EVENT_ID_MAX: usize = 255;

/// Failures of the IPC layer.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// An iceoryx2 call failed.
    #[error("iceoryx2: {what}: {source}")]
    Iceoryx {
        what: &'static str,
        source: Box<dyn core::error::Error + Send + Sync>,
    },
    /// A prefix, node name or service name is not a valid iceoryx2 name.
    #[error("invalid IPC name {0:?}")]
    InvalidName(String),
    /// The IPC configuration is out of range.
    #[error("invalid IPC configuration: {0}")]
    InvalidConfig(String),
    /// A message does not fit the sizes its endpoint was created for.
    #[error("{what} is {got}, allowed {allowed}")]
    OutOfRange {
        what: &'static str,
        got: usize,
        allowed: String,
    },
    /// A received message's header disagrees with its payload.
    #[error("malformed {channel} message: {detail}")]
    Malformed {
        channel: &'static str,
        detail: String,
    },
    /// A socket or thread failure (benchmark only).
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// Maps an iceoryx2 error into [`IpcError::Iceoryx`] with what was being done.
pub(crate) fn iox<E: core::error::Error + Send + Sync + 'static>(
    what: &'static str,
) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError::Iceoryx {
        what,
        source: Box::new(e),
    }
}

/// Wall-clock time in ns since the Unix epoch (CLOCK_REALTIME: comparable across processes).
pub fn now_unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Checks `got <= max`, naming the quantity in the error.
pub(crate) fn check_at_most(what: &'static str, got: usize, max: usize) -> Result<(), IpcError> {
    if got <= max {
        Ok(())
    } else {
        Err(IpcError::OutOfRange {
            what,
            got,
            allowed: format!("<= {max}"),
        })
    }
}
