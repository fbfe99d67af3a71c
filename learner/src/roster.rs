//! The workers an iteration's rounds are dealt to: this host's, plus those of joined hosts while
//! they are connected (`tt4-cluster up --listen`, `tt4-cluster join`), as the host bridge
//! announces them on [`tt4_shared::ipc::names::MEMBERSHIP`].
//!
//! A round's command carries the roster it was split over, so every worker computes the same
//! split. When a member leaves mid-round (its host disconnected or was killed), the learner
//! deals the conditions it owed again over the members left ([`Members::lost_since`]); the
//! rollouts' seeds depend on (run seed, iteration, condition, sample) only, so what the
//! iteration learns from is the same whoever rolls it out.

use tt4_shared::assignment::Roster;
use tt4_shared::ipc::{
    IpcError, IpcNode, IpcService, Membership, MembershipSubscriber, RunDomain, Wakeable,
};

/// This host's workers and the latest membership of the joined hosts.
pub struct Members {
    local: Roster,
    latest: Membership,
    subscriber: MembershipSubscriber,
}

impl Members {
    /// Listens for the host bridge's membership (none arrives in a single-host run).
    pub fn new(node: &IpcNode, domain: &RunDomain, local: Roster) -> Result<Self, IpcError> {
        Ok(Self {
            local,
            latest: Membership::default(),
            subscriber: MembershipSubscriber::new(node, domain)?,
        })
    }

    /// Takes in membership changes announced since the last call.
    pub fn update(&mut self) -> Result<(), IpcError> {
        if let Some(m) = self.subscriber.receive_latest()? {
            self.latest = m;
        }
        Ok(())
    }

    /// The workers a round starts on now.
    pub fn roster(&self) -> Roster {
        self.local.union(Roster(self.latest.remote))
    }

    /// Members of `roster` that have left since it was dealt.
    pub fn lost_since(&self, roster: Roster) -> Roster {
        roster.without(self.roster())
    }

    /// Joined hosts lost since the bridge started.
    pub fn hosts_lost(&self) -> usize {
        self.latest.hosts_lost as usize
    }
}

impl Wakeable for Members {
    fn listener(&self) -> &iceoryx2::port::listener::Listener<IpcService> {
        self.subscriber.listener()
    }
}
