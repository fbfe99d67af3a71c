//! Global policy broadcast, learner → workers: after each S-step the learner publishes the
//! network parameters as one flat `[f32]` (64-byte aligned) with a version number.
//!
//! Latest wins: history 1, subscriber buffer 1 and safe overflow, so the learner never blocks and
//! a late or restarted worker gets the newest version once the learner's publisher updates its
//! connections (on its next send or [`PolicyPublisher::update_connections`]).

use super::events::{Wakeable, receive_within};
use super::names::{POLICY, open_event, service_name};
use super::{EVENT_DATA, IpcError, IpcNode, IpcService, RunDomain, iox};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{Alignment, AllocationStrategy, ZeroCopySend};
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::time::Duration;

/// Alignment of the parameter buffer (bytes), enough for any SIMD load.
const PARAM_ALIGNMENT: usize = 64;

/// Metadata of one policy version. `#[repr(C)]`, 24 bytes.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("tt4::ipc::PolicyHeader")]
pub struct PolicyHeader {
    /// Run id (set by the publisher).
    pub run_id: u64,
    /// Policy version, increasing with every S-step.
    pub version: u64,
    /// GPS iteration whose S-step produced it.
    pub iteration: u32,
    /// Number of parameters (the payload length).
    pub len: u32,
}

fn open(
    node: &IpcNode,
    domain: &RunDomain,
) -> Result<PubSubFactory<IpcService, [f32], PolicyHeader>, IpcError> {
    domain
        .ipc()
        .broadcast_qos(1, 2)
        .apply(
            node.service_builder(&service_name(POLICY)?)
                .publish_subscribe::<[f32]>()
                .user_header::<PolicyHeader>()
                .payload_alignment(Alignment::new(PARAM_ALIGNMENT).expect("power of two")),
        )
        .open_or_create()
        .map_err(iox("opening policy service"))
}

/// The learner's sending end.
#[derive(Debug)]
pub struct PolicyPublisher {
    publisher: Publisher<IpcService, [f32], PolicyHeader>,
    notifier: Notifier<IpcService>,
    run_id: u64,
    n_params: usize,
}

impl PolicyPublisher {
    /// A publisher for policies of exactly `n_params` parameters.
    pub fn new(node: &IpcNode, domain: &RunDomain, n_params: usize) -> Result<Self, IpcError> {
        if n_params == 0 || n_params > u32::MAX as usize {
            return Err(IpcError::OutOfRange {
                what: "policy parameter count",
                got: n_params,
                allowed: "1..=u32::MAX".into(),
            });
        }
        let publisher = open(node, domain)?
            .publisher_builder()
            .initial_max_slice_len(n_params)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(iox("creating policy publisher"))?;
        let notifier = open_event(node, POLICY, domain.ipc().workers_events())?
            .notifier_builder()
            .default_event_id(EVENT_DATA)
            .create()
            .map_err(iox("creating policy notifier"))?;
        Ok(Self {
            publisher,
            notifier,
            run_id: domain.run_id(),
            n_params,
        })
    }

    /// Loans the buffer of policy `version` (values start as NaN) for the learner to write the
    /// parameters into in place.
    pub fn loan(&self, version: u64, iteration: u32) -> Result<PolicyLoan<'_>, IpcError> {
        let mut uninit = self
            .publisher
            .loan_slice_uninit(self.n_params)
            .map_err(iox("loaning policy sample"))?;
        *uninit.user_header_mut() = PolicyHeader {
            run_id: self.run_id,
            version,
            iteration,
            len: self.n_params as u32,
        };
        Ok(PolicyLoan {
            sample: uninit.write_from_fn(|_| f32::NAN),
            notifier: &self.notifier,
        })
    }

    /// Copies `params` into a loan and sends it (for callers that already hold a flat buffer).
    pub fn publish(&self, version: u64, iteration: u32, params: &[f32]) -> Result<usize, IpcError> {
        if params.len() != self.n_params {
            return Err(IpcError::OutOfRange {
                what: "policy parameter count",
                got: params.len(),
                allowed: format!("exactly {}", self.n_params),
            });
        }
        let mut loan = self.loan(version, iteration)?;
        loan.params_mut().copy_from_slice(params);
        loan.send()
    }

    /// Delivers the latest version to subscribers that joined since the last send.
    pub fn update_connections(&self) -> Result<(), IpcError> {
        self.publisher
            .update_connections()
            .map_err(iox("updating policy connections"))
    }

    /// Parameter count.
    pub fn n_params(&self) -> usize {
        self.n_params
    }
}

/// A loaned policy buffer; dropping it without `send()` returns the chunk.
#[derive(Debug)]
pub struct PolicyLoan<'p> {
    sample: SampleMut<IpcService, [f32], PolicyHeader>,
    notifier: &'p Notifier<IpcService>,
}

impl PolicyLoan<'_> {
    /// The header as it will be sent.
    pub fn header(&self) -> &PolicyHeader {
        self.sample.user_header()
    }

    /// The flat parameters.
    pub fn params_mut(&mut self) -> &mut [f32] {
        self.sample.payload_mut()
    }

    /// Publishes this version and wakes the workers; returns the number of receivers.
    pub fn send(self) -> Result<usize, IpcError> {
        let delivered = self.sample.send().map_err(iox("sending policy"))?;
        self.notifier.notify().map_err(iox("notifying policy"))?;
        Ok(delivered)
    }
}

/// A worker's receiving end.
#[derive(Debug)]
pub struct PolicySubscriber {
    subscriber: Subscriber<IpcService, [f32], PolicyHeader>,
    listener: Listener<IpcService>,
}

impl PolicySubscriber {
    /// Subscribes to the policy broadcast of the domain.
    pub fn new(node: &IpcNode, domain: &RunDomain) -> Result<Self, IpcError> {
        let subscriber = open(node, domain)?
            .subscriber_builder()
            .create()
            .map_err(iox("creating policy subscriber"))?;
        let listener = open_event(node, POLICY, domain.ipc().workers_events())?
            .listener_builder()
            .create()
            .map_err(iox("creating policy listener"))?;
        Ok(Self {
            subscriber,
            listener,
        })
    }

    /// The newest version not yet received, if any. At most one earlier [`PolicySample`] may
    /// still be held while calling this.
    pub fn receive_latest(&self) -> Result<Option<PolicySample>, IpcError> {
        // Holds one sample at a time, so a caller may keep one older version borrowed.
        loop {
            let Some(sample) = self.subscriber.receive().map_err(iox("receiving policy"))? else {
                return Ok(None);
            };
            if !self
                .subscriber
                .has_samples()
                .map_err(iox("checking policy queue"))?
            {
                return PolicySample::checked(sample).map(Some);
            }
        }
    }

    /// Like [`Self::receive_latest`] but sleeps on the event for up to `timeout`.
    pub fn receive_latest_timeout(
        &self,
        timeout: Duration,
    ) -> Result<Option<PolicySample>, IpcError> {
        receive_within(&self.listener, timeout, || self.receive_latest())
    }
}

impl Wakeable for PolicySubscriber {
    fn listener(&self) -> &Listener<IpcService> {
        &self.listener
    }
}

/// A received policy, read in place until dropped.
#[derive(Debug)]
pub struct PolicySample {
    sample: Sample<IpcService, [f32], PolicyHeader>,
}

impl PolicySample {
    fn checked(sample: Sample<IpcService, [f32], PolicyHeader>) -> Result<Self, IpcError> {
        let len = sample.user_header().len as usize;
        if sample.payload().len() != len {
            return Err(IpcError::Malformed {
                channel: "policy",
                detail: format!("header len {len}, payload {}", sample.payload().len()),
            });
        }
        Ok(Self { sample })
    }

    /// The header.
    pub fn header(&self) -> &PolicyHeader {
        self.sample.user_header()
    }

    /// The version.
    pub fn version(&self) -> u64 {
        self.sample.user_header().version
    }

    /// The flat parameters (64-byte aligned).
    pub fn params(&self) -> &[f32] {
        self.sample.payload()
    }
}
