//! The trajectory channel, worker → learner. A worker loans a sample, the rollout writes X
//! (T × 96), U (T × 24), O (T × dO) and the per-step cost (T) straight into it, and `send()`
//! hands the chunk to the learner, which reads the same memory in place: no serialisation and
//! no intermediate buffer.
//!
//! Payload: one `[f64]` of [`TrajectoryLayout::len`] values, row-major per time step, in the
//! order X, U, O, cost. Metadata lives in the [`TrajectoryHeader`] (iceoryx2 user header).

use super::events::{Wakeable, receive_within};
use super::names::{TRAJECTORY, open_event, service_name};
use super::{EVENT_DATA, IpcError, IpcNode, IpcService, iox, now_unix_ns};
use crate::state::{ACTION_DIM, STATE_DIM};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::{AllocationStrategy, BackpressureStrategy, PortFactory, ZeroCopySend};
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::ops::Range;
use std::time::Duration;

/// Smallest and largest observation dimension dO.
pub const DIM_O_RANGE: std::ops::RangeInclusive<usize> = 3..=60;

/// Why a trajectory is (in)valid; `u32` codes in [`TrajectoryHeader::reason`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ValidityReason {
    /// The rollout is usable.
    Ok = 0,
    /// A state, action, observation or cost value is NaN or infinite.
    NonFinite = 1,
    /// rapier quarantined a body (it went non-finite and was rolled back).
    Quarantine = 2,
    /// A node moved faster than the blow-up threshold (m/s).
    NodeTooFast = 3,
    /// A cable was stretched beyond the strain limit.
    CableOverstrained = 4,
    /// The rollout was cut short (shutdown or a new command).
    Aborted = 5,
}

impl ValidityReason {
    /// The wire code.
    pub const fn code(self) -> u32 {
        self as u32
    }

    /// Decodes a wire code; `None` for codes this build does not know.
    pub const fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            0 => Self::Ok,
            1 => Self::NonFinite,
            2 => Self::Quarantine,
            3 => Self::NodeTooFast,
            4 => Self::CableOverstrained,
            5 => Self::Aborted,
            _ => return None,
        })
    }
}

/// Metadata of one trajectory sample. `#[repr(C)]`, 64 bytes, no padding.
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
    /// A [`ValidityReason`] code.
    pub reason: u32,
}

impl Default for TrajectoryHeader {
    /// All zero except: valid with reason [`ValidityReason::Ok`].
    fn default() -> Self {
        Self {
            run_id: 0,
            policy_version: 0,
            loaned_unix_ns: 0,
            iteration: 0,
            condition: 0,
            sample: 0,
            worker_id: 0,
            horizon: 0,
            dim_x: 0,
            dim_u: 0,
            dim_o: 0,
            valid: 1,
            reason: ValidityReason::Ok.code(),
        }
    }
}

impl TrajectoryHeader {
    /// Sets the valid flag and reason together.
    pub fn set_validity(&mut self, reason: ValidityReason) {
        self.valid = u32::from(reason == ValidityReason::Ok);
        self.reason = reason.code();
    }

    /// True only when the flag is set and the reason is [`ValidityReason::Ok`].
    pub fn is_valid(&self) -> bool {
        self.valid == 1 && self.reason == ValidityReason::Ok.code()
    }

    /// The decoded reason (`None` for unknown codes, which callers must treat as invalid).
    pub fn validity_reason(&self) -> Option<ValidityReason> {
        ValidityReason::from_code(self.reason)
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

/// Mutable views of a loaned trajectory, borrowed together so a rollout can fill all four.
#[derive(Debug)]
pub struct TrajectoryViewsMut<'a> {
    /// X, T × 96 row-major.
    pub x: &'a mut [f64],
    /// U, T × 24 row-major.
    pub u: &'a mut [f64],
    /// O, T × dO row-major.
    pub o: &'a mut [f64],
    /// Cost, T.
    pub cost: &'a mut [f64],
}

/// A worker's sending end: publisher plus the notifier that wakes the learner.
#[derive(Debug)]
pub struct TrajectoryPublisher {
    publisher: Publisher<IpcService, [f64], TrajectoryHeader>,
    notifier: Notifier<IpcService>,
    run_id: u64,
    max_horizon: usize,
    dim_o: usize,
}

impl TrajectoryPublisher {
    /// A publisher for trajectories of up to `max_horizon` steps with observation size `dim_o`
    /// (its shared memory is sized for exactly that).
    pub fn new(
        node: &IpcNode,
        domain: &super::RunDomain,
        max_horizon: usize,
        dim_o: usize,
    ) -> Result<Self, IpcError> {
        if !DIM_O_RANGE.contains(&dim_o) {
            return Err(IpcError::OutOfRange {
                what: "observation dimension",
                got: dim_o,
                allowed: format!("{DIM_O_RANGE:?}"),
            });
        }
        if max_horizon == 0 || max_horizon > u32::MAX as usize {
            return Err(IpcError::OutOfRange {
                what: "max horizon",
                got: max_horizon,
                allowed: "1..=u32::MAX".into(),
            });
        }
        let ipc = domain.ipc();
        let service = ipc
            .trajectory_qos()
            .apply(
                node.service_builder(&service_name(TRAJECTORY)?)
                    .publish_subscribe::<[f64]>()
                    .user_header::<TrajectoryHeader>(),
            )
            .open_or_create()
            .map_err(iox("opening trajectory service"))?;
        let timeout = Duration::from_millis(ipc.send_timeout_ms);
        let layout = TrajectoryLayout {
            horizon: max_horizon,
            dim_o,
        };
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(layout.len())
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| bounded_retry(info, timeout))
            .create()
            .map_err(iox("creating trajectory publisher"))?;
        let events = open_event(node, TRAJECTORY, ipc.to_learner_events())?;
        let notifier = events
            .notifier_builder()
            .default_event_id(EVENT_DATA)
            .create()
            .map_err(iox("creating trajectory notifier"))?;
        Ok(Self {
            publisher,
            notifier,
            run_id: domain.run_id(),
            max_horizon,
            dim_o,
        })
    }

    /// Loans a sample for `header.horizon` steps. The publisher fills in `run_id`, `dim_x`,
    /// `dim_u`, `dim_o` and `loaned_unix_ns`; every payload value starts as NaN, so anything
    /// the rollout forgets to write fails the learner's finiteness check.
    pub fn loan(&self, mut header: TrajectoryHeader) -> Result<TrajectoryLoan<'_>, IpcError> {
        let horizon = header.horizon as usize;
        if horizon == 0 || horizon > self.max_horizon {
            return Err(IpcError::OutOfRange {
                what: "trajectory horizon",
                got: horizon,
                allowed: format!("1..={}", self.max_horizon),
            });
        }
        let layout = TrajectoryLayout {
            horizon,
            dim_o: self.dim_o,
        };
        header.run_id = self.run_id;
        header.dim_x = STATE_DIM as u32;
        header.dim_u = ACTION_DIM as u32;
        header.dim_o = self.dim_o as u32;
        header.loaned_unix_ns = now_unix_ns();
        let mut uninit = self
            .publisher
            .loan_slice_uninit(layout.len())
            .map_err(iox("loaning trajectory sample"))?;
        *uninit.user_header_mut() = header;
        let sample = uninit.write_from_fn(|_| f64::NAN);
        Ok(TrajectoryLoan {
            sample,
            notifier: &self.notifier,
            layout,
        })
    }

    /// The largest horizon this publisher can loan.
    pub fn max_horizon(&self) -> usize {
        self.max_horizon
    }

    /// The observation dimension dO.
    pub fn dim_o(&self) -> usize {
        self.dim_o
    }
}

/// Retries a full learner queue with a 200 µs sleep (not a spin) until `timeout`, then fails.
fn bounded_retry(info: &BackpressureInfo, timeout: Duration) -> BackpressureAction {
    if info.elapsed_time < timeout {
        std::thread::sleep(Duration::from_micros(200));
        BackpressureAction::Retry
    } else {
        BackpressureAction::DiscardDataAndFail
    }
}

/// A loaned trajectory in shared memory; dropping it without `send()` returns the chunk.
#[derive(Debug)]
pub struct TrajectoryLoan<'p> {
    sample: SampleMut<IpcService, [f64], TrajectoryHeader>,
    notifier: &'p Notifier<IpcService>,
    layout: TrajectoryLayout,
}

impl TrajectoryLoan<'_> {
    /// The header as it will be sent.
    pub fn header(&self) -> &TrajectoryHeader {
        self.sample.user_header()
    }

    /// Marks the rollout (in)valid, e.g. after a blow-up was detected.
    pub fn set_validity(&mut self, reason: ValidityReason) {
        self.sample.user_header_mut().set_validity(reason);
    }

    /// The payload layout.
    pub fn layout(&self) -> TrajectoryLayout {
        self.layout
    }

    /// X, T × 96 row-major.
    pub fn x_mut(&mut self) -> &mut [f64] {
        &mut self.sample.payload_mut()[self.layout.x()]
    }

    /// U, T × 24 row-major.
    pub fn u_mut(&mut self) -> &mut [f64] {
        &mut self.sample.payload_mut()[self.layout.u()]
    }

    /// O, T × dO row-major.
    pub fn o_mut(&mut self) -> &mut [f64] {
        &mut self.sample.payload_mut()[self.layout.o()]
    }

    /// Cost, T.
    pub fn cost_mut(&mut self) -> &mut [f64] {
        &mut self.sample.payload_mut()[self.layout.cost()]
    }

    /// All four views at once.
    pub fn views_mut(&mut self) -> TrajectoryViewsMut<'_> {
        let layout = self.layout;
        let payload = self.sample.payload_mut();
        let (x, rest) = payload.split_at_mut(layout.x().len());
        let (u, rest) = rest.split_at_mut(layout.u().len());
        let (o, cost) = rest.split_at_mut(layout.o().len());
        TrajectoryViewsMut { x, u, o, cost }
    }

    /// Publishes the sample and wakes the learner; returns the number of receivers. Blocks
    /// (sleeping) while the learner's queue is full, up to `send_timeout_ms`.
    pub fn send(self) -> Result<usize, IpcError> {
        let delivered = self.sample.send().map_err(iox("sending trajectory"))?;
        self.notifier
            .notify()
            .map_err(iox("notifying trajectory"))?;
        Ok(delivered)
    }
}

/// The learner's receiving end.
#[derive(Debug)]
pub struct TrajectorySubscriber {
    service: PubSubFactory<IpcService, [f64], TrajectoryHeader>,
    subscriber: Subscriber<IpcService, [f64], TrajectoryHeader>,
    listener: Listener<IpcService>,
}

impl TrajectorySubscriber {
    /// Subscribes to the trajectories of every worker of the domain. Create it before the
    /// workers send: trajectories have no history.
    pub fn new(node: &IpcNode, domain: &super::RunDomain) -> Result<Self, IpcError> {
        let ipc = domain.ipc();
        let service = ipc
            .trajectory_qos()
            .apply(
                node.service_builder(&service_name(TRAJECTORY)?)
                    .publish_subscribe::<[f64]>()
                    .user_header::<TrajectoryHeader>(),
            )
            .open_or_create()
            .map_err(iox("opening trajectory service"))?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(ipc.trajectory_buffer)
            .create()
            .map_err(iox("creating trajectory subscriber"))?;
        let listener = open_event(node, TRAJECTORY, ipc.to_learner_events())?
            .listener_builder()
            .create()
            .map_err(iox("creating trajectory listener"))?;
        Ok(Self {
            service,
            subscriber,
            listener,
        })
    }

    /// The next trajectory if one is queued. A sample whose header disagrees with its payload
    /// is dropped and reported as [`IpcError::Malformed`].
    pub fn receive(&self) -> Result<Option<TrajectorySample>, IpcError> {
        let Some(sample) = self
            .subscriber
            .receive()
            .map_err(iox("receiving trajectory"))?
        else {
            return Ok(None);
        };
        TrajectorySample::checked(sample).map(Some)
    }

    /// Like [`Self::receive`] but sleeps on the event for up to `timeout`.
    pub fn receive_timeout(&self, timeout: Duration) -> Result<Option<TrajectorySample>, IpcError> {
        receive_within(&self.listener, timeout, || self.receive())
    }

    /// Number of worker publishers currently registered with the service.
    pub fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }
}

impl Wakeable for TrajectorySubscriber {
    fn listener(&self) -> &Listener<IpcService> {
        &self.listener
    }
}

/// A received trajectory, read in place from shared memory until dropped.
#[derive(Debug)]
pub struct TrajectorySample {
    sample: Sample<IpcService, [f64], TrajectoryHeader>,
    layout: TrajectoryLayout,
}

impl TrajectorySample {
    fn checked(sample: Sample<IpcService, [f64], TrajectoryHeader>) -> Result<Self, IpcError> {
        let h = *sample.user_header();
        let layout = TrajectoryLayout {
            horizon: h.horizon as usize,
            dim_o: h.dim_o as usize,
        };
        let dims_ok = h.dim_x as usize == STATE_DIM
            && h.dim_u as usize == ACTION_DIM
            && DIM_O_RANGE.contains(&layout.dim_o);
        if !dims_ok || sample.payload().len() != layout.len() {
            return Err(IpcError::Malformed {
                channel: "trajectory",
                detail: format!(
                    "header T={} dX={} dU={} dO={} with {} payload values",
                    h.horizon,
                    h.dim_x,
                    h.dim_u,
                    h.dim_o,
                    sample.payload().len()
                ),
            });
        }
        Ok(Self { sample, layout })
    }

    /// The header.
    pub fn header(&self) -> &TrajectoryHeader {
        self.sample.user_header()
    }

    /// The payload layout.
    pub fn layout(&self) -> TrajectoryLayout {
        self.layout
    }

    /// X, T × 96 row-major.
    pub fn x(&self) -> &[f64] {
        &self.sample.payload()[self.layout.x()]
    }

    /// U, T × 24 row-major.
    pub fn u(&self) -> &[f64] {
        &self.sample.payload()[self.layout.u()]
    }

    /// O, T × dO row-major.
    pub fn o(&self) -> &[f64] {
        &self.sample.payload()[self.layout.o()]
    }

    /// Cost, T.
    pub fn cost(&self) -> &[f64] {
        &self.sample.payload()[self.layout.cost()]
    }

    /// x_t (96 values).
    pub fn x_at(&self, t: usize) -> &[f64] {
        &self.x()[t * STATE_DIM..(t + 1) * STATE_DIM]
    }

    /// u_t (24 values).
    pub fn u_at(&self, t: usize) -> &[f64] {
        &self.u()[t * ACTION_DIM..(t + 1) * ACTION_DIM]
    }

    /// o_t (dO values).
    pub fn o_at(&self, t: usize) -> &[f64] {
        let d = self.layout.dim_o;
        &self.o()[t * d..(t + 1) * d]
    }

    /// True if every value of X, U, O and cost is finite.
    pub fn all_finite(&self) -> bool {
        self.sample.payload().iter().all(|v| v.is_finite())
    }
}
