//! Which workers of joined hosts take part, host bridge → learner: one small message per
//! change, sent by copy (history 1, so a learner that starts late gets the latest).

use super::control::{CopyReceiver, CopySender, Flow, receiver, sender};
use super::events::Wakeable;
use super::names::MEMBERSHIP;
use super::{IpcError, IpcNode, IpcService, RunDomain, iox};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ZeroCopySend;

/// Which workers of joined hosts take part in the run, as the host bridge of a multi-host run
/// sees them (`tt4-cluster up --listen`). Each change is one message with the next `seq`; the
/// learner reads them in order (a host lost and back on the same ids is two), and one that
/// connects late gets the latest (history 1).
/// `#[repr(C)]`, 32 bytes.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("tt4::ipc::Membership")]
pub struct Membership {
    /// Increases with every change.
    pub seq: u64,
    /// Worker ids of the joined hosts connected now (a [`crate::assignment::Roster`]).
    pub remote: u64,
    /// Hosts that joined since the bridge started.
    pub hosts_joined: u32,
    /// Hosts lost (disconnected or killed) since the bridge started.
    pub hosts_lost: u32,
    /// Explicit padding (zero).
    pub reserved: u64,
}

/// The host bridge's membership sender.
#[derive(Debug)]
pub struct MembershipPublisher(CopySender<Membership>);

impl MembershipPublisher {
    pub fn new(node: &IpcNode, domain: &RunDomain) -> Result<Self, IpcError> {
        sender(node, domain, MEMBERSHIP, Flow::ToWorkers).map(Self)
    }

    pub fn send(&self, membership: &Membership) -> Result<usize, IpcError> {
        self.0.send(*membership)
    }

    /// Delivers the latest membership to a learner that started since the last send.
    pub fn update_connections(&self) -> Result<(), IpcError> {
        self.0
            .publisher
            .update_connections()
            .map_err(iox("updating membership connections"))
    }
}

/// The learner's membership receiver.
#[derive(Debug)]
pub struct MembershipSubscriber(CopyReceiver<Membership>);

impl MembershipSubscriber {
    pub fn new(node: &IpcNode, domain: &RunDomain) -> Result<Self, IpcError> {
        receiver(node, domain, MEMBERSHIP, Flow::ToWorkers).map(Self)
    }

    /// The oldest membership not yet received, if any: every change in order (the learner
    /// must see a host lost even when the next change brings its workers back).
    pub fn receive(&self) -> Result<Option<Membership>, IpcError> {
        self.0.receive()
    }
}

impl Wakeable for MembershipSubscriber {
    fn listener(&self) -> &Listener<IpcService> {
        &self.0.listener
    }
}
