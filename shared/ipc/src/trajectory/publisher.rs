//! The worker's end of the trajectory channel: loan, write X, U, O and cost in place, send.

use super::TrajectoryStream;
use super::{DIM_O_RANGE, TrajectoryHeader, TrajectoryLayout};
use crate::names::open_event;
use crate::{EVENT_DATA, IpcError, IpcNode, IpcService, RunDomain, iox, now_unix_ns};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::{AllocationStrategy, BackpressureStrategy};
use iceoryx2::sample_mut::SampleMut;
use std::time::Duration;
use tt4_model::state::{ACTION_DIM, STATE_DIM};
use tt4_model::trajectory::{Invalid, TrajectoryBuffers};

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
    /// A publisher of training trajectories of up to `max_horizon` steps with observation size
    /// `dim_o` (its shared memory is sized for exactly that).
    pub fn new(
        node: &IpcNode,
        domain: &RunDomain,
        max_horizon: usize,
        dim_o: usize,
    ) -> Result<Self, IpcError> {
        Self::on(node, domain, TrajectoryStream::Training, max_horizon, dim_o)
    }

    /// A publisher on `stream`, sized as [`Self::new`].
    pub fn on(
        node: &IpcNode,
        domain: &RunDomain,
        stream: TrajectoryStream,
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
        let service = stream.open(node, domain)?;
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
        let events = open_event(node, stream.service(), ipc.learner_events())?;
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
    pub fn set_validity(&mut self, invalid: Option<Invalid>) {
        self.sample.user_header_mut().set_validity(invalid);
    }

    /// The header as it will be sent, to fill in after the rollout (its work times).
    pub fn header_mut(&mut self) -> &mut TrajectoryHeader {
        self.sample.user_header_mut()
    }

    /// The payload layout.
    pub fn layout(&self) -> TrajectoryLayout {
        self.layout
    }

    /// The whole payload (X, U, O, cost), to fill from a copy made elsewhere (the host
    /// bridge of a multi-host run).
    pub fn payload_mut(&mut self) -> &mut [f64] {
        self.sample.payload_mut()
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

    /// All four views at once, as the buffers a rollout writes into (X: T × 96, U: T × 24,
    /// O: T × dO, cost: T, row-major), so it writes straight into shared memory.
    pub fn buffers(&mut self) -> TrajectoryBuffers<'_> {
        let layout = self.layout;
        let payload = self.sample.payload_mut();
        let (x, rest) = payload.split_at_mut(layout.x().len());
        let (u, rest) = rest.split_at_mut(layout.u().len());
        let (o, cost) = rest.split_at_mut(layout.o().len());
        TrajectoryBuffers { x, u, o, cost }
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
