//! The learner's end of the trajectory channel: receive, validate the header against the
//! payload, read X, U, O and cost in place.

use super::TrajectoryStream;
use super::{DIM_O_RANGE, TrajectoryHeader, TrajectoryLayout};
use crate::events::{Wakeable, receive_within};
use crate::names::open_event;
use crate::{IpcError, IpcNode, IpcService, RunDomain, iox};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::PortFactory;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::time::Duration;
use tt4_model::state::{ACTION_DIM, STATE_DIM};

/// The learner's receiving end.
#[derive(Debug)]
pub struct TrajectorySubscriber {
    service: PubSubFactory<IpcService, [f64], TrajectoryHeader>,
    subscriber: Subscriber<IpcService, [f64], TrajectoryHeader>,
    listener: Listener<IpcService>,
}

impl TrajectorySubscriber {
    /// Subscribes to the training trajectories of every worker of the domain. Create it before
    /// the workers send: trajectories have no history.
    pub fn new(node: &IpcNode, domain: &RunDomain) -> Result<Self, IpcError> {
        Self::on(node, domain, TrajectoryStream::Training)
    }

    /// Subscribes to `stream`.
    pub fn on(
        node: &IpcNode,
        domain: &RunDomain,
        stream: TrajectoryStream,
    ) -> Result<Self, IpcError> {
        let ipc = domain.ipc();
        let service = stream.open(node, domain)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(ipc.trajectory_buffer)
            .create()
            .map_err(iox("creating trajectory subscriber"))?;
        let listener = open_event(node, stream.service(), ipc.learner_events())?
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

    /// The whole payload (X, U, O, cost) in place.
    pub fn payload(&self) -> &[f64] {
        self.sample.payload()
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
