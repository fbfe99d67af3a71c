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
    /// Remote workers that some membership since the last [`Members::deal`] went without:
    /// a host lost and back with the same ids before the learner looked still counts as lost.
    departed: Roster,
    subscriber: MembershipSubscriber,
}

impl Members {
    /// Listens for the host bridge's membership (none arrives in a single-host run).
    pub fn new(node: &IpcNode, domain: &RunDomain, local: Roster) -> Result<Self, IpcError> {
        Ok(Self {
            local,
            latest: Membership::default(),
            departed: Roster::default(),
            subscriber: MembershipSubscriber::new(node, domain)?,
        })
    }

    /// Takes in every membership change announced since the last call.
    pub fn update(&mut self) -> Result<(), IpcError> {
        while let Some(m) = self.subscriber.receive()? {
            // Changes skipped (the channel keeps a few and drops the oldest): any remote worker
            // may have left and come back in them.
            let skipped = m.seq > self.latest.seq + 1;
            let gone = if skipped {
                Roster(self.latest.remote)
            } else {
                Roster(self.latest.remote).without(Roster(m.remote))
            };
            self.departed = self.departed.union(gone);
            self.latest = m;
        }
        Ok(())
    }

    /// The workers connected now.
    pub fn roster(&self) -> Roster {
        self.local.union(Roster(self.latest.remote))
    }

    /// The roster a round (or a round's reassignment) is dealt over: the workers connected now.
    /// Departures before it are forgotten: [`Members::lost_since`] counts those after it.
    pub fn deal(&mut self) -> Roster {
        self.departed = Roster::default();
        self.roster()
    }

    /// Members of `roster` that have left since the last [`Members::deal`], or are gone now.
    pub fn lost_since(&self, roster: Roster) -> Roster {
        let gone = roster.without(self.roster());
        gone.union(Roster(roster.0 & self.departed.0))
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

#[cfg(test)]
mod tests {
    use super::*;
    use tt4_shared::ipc::MembershipPublisher;

    #[test]
    fn a_host_lost_and_back_on_the_same_ids_before_the_learner_looks_counts_as_lost() {
        let domain = RunDomain::isolated("members");
        {
            let node = domain.create_node("learner").unwrap();
            let bridge = MembershipPublisher::new(&node, &domain).unwrap();
            let mut members = Members::new(&node, &domain, Roster::range(0, 1)).unwrap();
            let remote = Roster::range(1, 2).0;
            let joined = Membership {
                seq: 1,
                remote,
                hosts_joined: 1,
                ..Membership::default()
            };
            bridge.send(&joined).unwrap();
            members.update().unwrap();
            let dealt = members.deal();
            assert_eq!(dealt, Roster::range(0, 3));
            assert!(members.lost_since(dealt).is_empty());
            // Lost, then back with the same ids, both announced before the next update.
            let lost = Membership {
                seq: 2,
                remote: 0,
                hosts_lost: 1,
                ..joined
            };
            let back = Membership {
                seq: 3,
                remote,
                hosts_joined: 2,
                ..lost
            };
            bridge.send(&lost).unwrap();
            bridge.send(&back).unwrap();
            members.update().unwrap();
            assert_eq!(members.roster(), dealt);
            assert_eq!(members.lost_since(dealt), Roster::range(1, 2));
            assert_eq!(members.hosts_lost(), 1);
            // Dealt again, the departure is handled: nothing is lost since.
            let again = members.deal();
            assert_eq!(again, dealt);
            assert!(members.lost_since(again).is_empty());
            // Lost and back again, then more changes than the channel keeps: the loss itself
            // is dropped, and the gap in the sequence counts every remote worker as departed.
            let mut m = back;
            for change in [0, remote, remote, remote, remote, remote] {
                m = Membership {
                    seq: m.seq + 1,
                    remote: change,
                    ..m
                };
                bridge.send(&m).unwrap();
            }
            members.update().unwrap();
            assert_eq!(members.roster(), dealt);
            assert_eq!(members.lost_since(again), Roster::range(1, 2));
        }
        // SAFETY: the domain is private to this test and its node is gone.
        unsafe { domain.remove_node_counter() };
    }
}
