//! Controller updates, learner → workers: after each C-step the learner publishes the new
//! time-varying linear-Gaussian controller of every condition m, written in place into a loaned
//! sample in the flat layout of `LinearGaussian::write_flat` (per step t: K_t dU × dX row-major,
//! then k_t, then the Cholesky factor of Σ_t, dU × dU).
//!
//! Each condition has its own service ([`super::names::controller`]) with history 1 and
//! safe overflow, so a worker (also one restarted mid-iteration) always gets the newest update
//! of its conditions. One event service ([`super::names::CONTROLLER_EVENT`]) wakes the workers.

use super::events::{Wakeable, receive_within};
use super::names::{CONTROLLER_EVENT, controller, open_event, service_name};
use super::{EVENT_DATA, IpcError, IpcNode, IpcService, RunDomain, iox};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{AllocationStrategy, ZeroCopySend};
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::time::Duration;
use tt4_model::state::{ACTION_DIM, STATE_DIM};

/// Length of the flat controller payload: T · (dU·dX + dU + dU·dU).
pub const fn controller_flat_len(horizon: usize, dim_x: usize, dim_u: usize) -> usize {
    horizon * (dim_u * dim_x + dim_u + dim_u * dim_u)
}

/// Metadata of one controller update. `#[repr(C)]`, 32 bytes.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("tt4::ipc::ControllerHeader")]
pub struct ControllerHeader {
    /// Run id (set by the publisher).
    pub run_id: u64,
    /// GPS iteration whose C-step produced the controller.
    pub iteration: u32,
    /// Condition m.
    pub condition: u32,
    /// Horizon T.
    pub horizon: u32,
    /// dX (96).
    pub dim_x: u32,
    /// dU (24).
    pub dim_u: u32,
    /// Zero; keeps the size a multiple of 8.
    pub reserved: u32,
}

type ControllerFactory = PubSubFactory<IpcService, [f64], ControllerHeader>;

fn open_condition(
    node: &IpcNode,
    domain: &RunDomain,
    m: usize,
) -> Result<ControllerFactory, IpcError> {
    // One borrowed sample per worker keeps the preallocation (the cluster's largest) small.
    domain
        .ipc()
        .broadcast_qos(1, 1)
        .apply(
            node.service_builder(&service_name(&controller(m))?)
                .publish_subscribe::<[f64]>()
                .user_header::<ControllerHeader>(),
        )
        .open_or_create()
        .map_err(iox("opening controller service"))
}

/// The learner's sending end: one publisher per condition and one notifier.
#[derive(Debug)]
pub struct ControllerPublisher {
    publishers: Vec<Publisher<IpcService, [f64], ControllerHeader>>,
    notifier: Notifier<IpcService>,
    run_id: u64,
    max_horizon: usize,
}

impl ControllerPublisher {
    /// Publishers for controllers of up to `max_horizon` steps for every condition of the domain.
    pub fn new(node: &IpcNode, domain: &RunDomain, max_horizon: usize) -> Result<Self, IpcError> {
        let max_len = controller_flat_len(max_horizon, STATE_DIM, ACTION_DIM);
        let mut publishers = Vec::with_capacity(domain.ipc().conditions);
        for m in 0..domain.ipc().conditions {
            let publisher = open_condition(node, domain, m)?
                .publisher_builder()
                .initial_max_slice_len(max_len)
                .allocation_strategy(AllocationStrategy::Static)
                .max_loaned_samples(1)
                .create()
                .map_err(iox("creating controller publisher"))?;
            publishers.push(publisher);
        }
        let notifier = open_event(node, CONTROLLER_EVENT, domain.ipc().workers_events())?
            .notifier_builder()
            .default_event_id(EVENT_DATA)
            .create()
            .map_err(iox("creating controller notifier"))?;
        Ok(Self {
            publishers,
            notifier,
            run_id: domain.run_id(),
            max_horizon,
        })
    }

    /// Loans the update of `condition` for `horizon` steps (payload initialised to NaN).
    pub fn loan(
        &self,
        iteration: u32,
        condition: usize,
        horizon: usize,
    ) -> Result<ControllerLoan<'_>, IpcError> {
        super::check_at_most("controller horizon", horizon, self.max_horizon)?;
        let Some(publisher) = self.publishers.get(condition) else {
            return Err(IpcError::OutOfRange {
                what: "condition",
                got: condition,
                allowed: format!("< {}", self.publishers.len()),
            });
        };
        let mut uninit = publisher
            .loan_slice_uninit(controller_flat_len(horizon, STATE_DIM, ACTION_DIM))
            .map_err(iox("loaning controller sample"))?;
        *uninit.user_header_mut() = ControllerHeader {
            run_id: self.run_id,
            iteration,
            condition: condition as u32,
            horizon: horizon as u32,
            dim_x: STATE_DIM as u32,
            dim_u: ACTION_DIM as u32,
            reserved: 0,
        };
        Ok(ControllerLoan {
            sample: uninit.write_from_fn(|_| f64::NAN),
            notifier: &self.notifier,
        })
    }

    /// Delivers the latest update of every condition to subscribers that joined since the last
    /// send (call it when a worker (re)appears, e.g. on its first heartbeat).
    pub fn update_connections(&self) -> Result<(), IpcError> {
        for publisher in &self.publishers {
            publisher
                .update_connections()
                .map_err(iox("updating controller connections"))?;
        }
        Ok(())
    }
}

/// A loaned controller update; dropping it without `send()` returns the chunk.
#[derive(Debug)]
pub struct ControllerLoan<'p> {
    sample: SampleMut<IpcService, [f64], ControllerHeader>,
    notifier: &'p Notifier<IpcService>,
}

impl ControllerLoan<'_> {
    /// The header as it will be sent.
    pub fn header(&self) -> &ControllerHeader {
        self.sample.user_header()
    }

    /// The flat payload, [`controller_flat_len`] values.
    pub fn payload_mut(&mut self) -> &mut [f64] {
        self.sample.payload_mut()
    }

    /// Publishes the update and wakes the workers; returns the number of receivers.
    pub fn send(self) -> Result<usize, IpcError> {
        let delivered = self.sample.send().map_err(iox("sending controller"))?;
        self.notifier
            .notify()
            .map_err(iox("notifying controller"))?;
        Ok(delivered)
    }
}

/// A worker's receiving end for the controllers of every condition.
#[derive(Debug)]
pub struct ControllerSubscriber {
    subscribers: Vec<Subscriber<IpcService, [f64], ControllerHeader>>,
    listener: Listener<IpcService>,
}

impl ControllerSubscriber {
    /// Subscribes to the controller services of all conditions of the domain.
    pub fn new(node: &IpcNode, domain: &RunDomain) -> Result<Self, IpcError> {
        let mut subscribers = Vec::with_capacity(domain.ipc().conditions);
        for m in 0..domain.ipc().conditions {
            let subscriber = open_condition(node, domain, m)?
                .subscriber_builder()
                .create()
                .map_err(iox("creating controller subscriber"))?;
            subscribers.push(subscriber);
        }
        let listener = open_event(node, CONTROLLER_EVENT, domain.ipc().workers_events())?
            .listener_builder()
            .create()
            .map_err(iox("creating controller listener"))?;
        Ok(Self {
            subscribers,
            listener,
        })
    }

    /// The newest update of `condition` not yet received, skipping older queued ones. Drop
    /// the previous [`ControllerSample`] of this condition first (one may be borrowed at a time).
    pub fn receive_latest(&self, condition: usize) -> Result<Option<ControllerSample>, IpcError> {
        let Some(subscriber) = self.subscribers.get(condition) else {
            return Err(IpcError::OutOfRange {
                what: "condition",
                got: condition,
                allowed: format!("< {}", self.subscribers.len()),
            });
        };
        loop {
            let Some(sample) = subscriber.receive().map_err(iox("receiving controller"))? else {
                return Ok(None);
            };
            if !subscriber
                .has_samples()
                .map_err(iox("checking controller queue"))?
            {
                return ControllerSample::checked(sample).map(Some);
            }
        }
    }

    /// Like [`Self::receive_latest`] but sleeps on the event for up to `timeout`.
    pub fn receive_latest_timeout(
        &self,
        condition: usize,
        timeout: Duration,
    ) -> Result<Option<ControllerSample>, IpcError> {
        receive_within(&self.listener, timeout, || self.receive_latest(condition))
    }
}

impl Wakeable for ControllerSubscriber {
    fn listener(&self) -> &Listener<IpcService> {
        &self.listener
    }
}

/// A received controller update, read in place until dropped.
#[derive(Debug)]
pub struct ControllerSample {
    sample: Sample<IpcService, [f64], ControllerHeader>,
}

impl ControllerSample {
    fn checked(sample: Sample<IpcService, [f64], ControllerHeader>) -> Result<Self, IpcError> {
        let h = *sample.user_header();
        let expected = controller_flat_len(h.horizon as usize, h.dim_x as usize, h.dim_u as usize);
        if sample.payload().len() != expected {
            return Err(IpcError::Malformed {
                channel: "controller",
                detail: format!(
                    "header T={} dX={} dU={} needs {expected} values, got {}",
                    h.horizon,
                    h.dim_x,
                    h.dim_u,
                    sample.payload().len()
                ),
            });
        }
        Ok(Self { sample })
    }

    /// The header.
    pub fn header(&self) -> &ControllerHeader {
        self.sample.user_header()
    }

    /// The flat payload in `LinearGaussian::write_flat` layout.
    pub fn flat(&self) -> &[f64] {
        self.sample.payload()
    }
}
