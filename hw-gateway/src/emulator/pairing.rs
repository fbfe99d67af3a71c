//! The robot's side of the link sessions: which gateway it obeys, where its sensor frames go,
//! and which gateway frames are replays (`docs/robot-protocol.md`, "Sessions").
//!
//! Only authenticated frames reach [`Pairing::admit`]. The robot obeys a gateway frame only if it
//! answers the robot's own session (it was made after this boot: no recording from an earlier
//! one passes) and is not a replay within its gateway session. An authenticated frame that does
//! not answer the robot's session (a *hello*: a gateway's start-up frame, or a recording of one)
//! moves no state: its sender, if it is allowed to pair, is sent the robot's next sensor frame
//! answering its session (a *challenge*: the robot's session, fresh at every boot, is the nonce
//! it must answer under the key), and nothing else. The paired gateway keeps its sensor frames
//! whatever hellos arrive, so a replayed hello can neither keep a gateway from pairing nor take
//! the frames of a live link.

use std::net::SocketAddr;

/// Gateway sessions remembered as replaced (their frames are replays); the oldest is forgotten.
const MAX_RETIRED_SESSIONS: usize = 64;

/// Challenges sent with one sensor frame at most: distinct (address, gateway session) hellos
/// beyond these in one cycle wait for a later cycle (and are flooding, which no protocol stops).
pub const MAX_CHALLENGES: usize = 8;

/// The gateway the robot obeys.
#[derive(Clone, Copy, Debug)]
struct Peer {
    addr: SocketAddr,
    session: u32,
    last_seq: u32,
    /// Robot cycle of its newest accepted frame.
    heard_cycle: u64,
}

/// Why an authenticated gateway frame is not obeyed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// Another address, while the paired gateway is alive.
    Foreign,
    /// Does not answer this robot session (a hello: its sender may be challenged).
    WrongSession,
    /// A sequence number already seen in its session, or a replaced session.
    Replayed,
}

/// Session state of the emulated robot.
#[derive(Clone, Debug)]
pub struct Pairing {
    session: u32,
    peer: Option<Peer>,
    /// Hellos since the last sensor frame: (address, gateway session), each challenged once.
    challenges: Vec<(SocketAddr, u32)>,
    retired: Vec<u32>,
    /// Silence (robot cycles) after which another address may pair.
    repair_silence_cycles: u64,
}

impl Pairing {
    pub fn new(session: u32, repair_silence_cycles: u64) -> Self {
        Self {
            session,
            peer: None,
            challenges: Vec::new(),
            retired: Vec::new(),
            repair_silence_cycles,
        }
    }

    /// This robot's session (random, new at every boot).
    pub fn session(&self) -> u32 {
        self.session
    }

    /// The paired gateway's address and session: every sensor frame goes there, answering it.
    pub fn peer(&self) -> Option<(SocketAddr, u32)> {
        self.peer.map(|p| (p.addr, p.session))
    }

    /// Where the next sensor frame goes and the gateway session each copy answers: the paired
    /// gateway, then every sender of a hello since the last frame (at most [`MAX_CHALLENGES`]).
    /// Empties the challenges: each hello is answered once.
    pub fn take_destinations(&mut self) -> Vec<(SocketAddr, u32)> {
        let mut to: Vec<_> = self.peer().into_iter().collect();
        to.append(&mut self.challenges);
        to
    }

    /// Decides on an authenticated frame with header fields `session`, `peer_session`, `seq`
    /// from `from`, at robot cycle `cycle`; `Ok(true)`: obey it, and it paired a new gateway.
    pub fn admit(
        &mut self,
        from: SocketAddr,
        session: u32,
        peer_session: u32,
        seq: u32,
        cycle: u64,
    ) -> Result<bool, Refusal> {
        if self.retired.contains(&session) {
            return Err(Refusal::Replayed);
        }
        let free = match self.peer {
            None => true,
            Some(p) => {
                p.addr == from || cycle.saturating_sub(p.heard_cycle) >= self.repair_silence_cycles
            }
        };
        if !free {
            return Err(Refusal::Foreign);
        }
        let current = self.peer.filter(|p| p.session == session);
        if peer_session != self.session {
            let hello = (from, session);
            if current.is_none()
                && !self.challenges.contains(&hello)
                && self.challenges.len() < MAX_CHALLENGES
            {
                self.challenges.push(hello);
            }
            return Err(Refusal::WrongSession);
        }
        // Replays are judged per session, whatever address they come from.
        if current.is_some_and(|p| seq <= p.last_seq) {
            return Err(Refusal::Replayed);
        }
        let paired = current.is_none_or(|p| p.addr != from);
        if current.is_none()
            && let Some(old) = self.peer
        {
            if self.retired.len() == MAX_RETIRED_SESSIONS {
                self.retired.remove(0);
            }
            self.retired.push(old.session);
        }
        self.peer = Some(Peer {
            addr: from,
            session,
            last_seq: seq,
            heard_cycle: cycle,
        });
        self.challenges.retain(|&(_, s)| s != session);
        Ok(paired)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROBOT: u32 = 0x0B07;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    #[test]
    fn a_gateway_pairs_by_answering_the_robot_session_it_was_challenged_with() {
        let mut p = Pairing::new(ROBOT, 10);
        assert_eq!(p.take_destinations(), []);
        // The gateway's first RELAX cannot know the robot's session: it is challenged, once.
        assert_eq!(p.admit(addr(1), 77, 0, 1, 0), Err(Refusal::WrongSession));
        assert_eq!(p.peer(), None);
        assert_eq!(p.take_destinations(), [(addr(1), 77)]);
        assert_eq!(p.take_destinations(), []);
        assert_eq!(p.admit(addr(1), 77, ROBOT, 2, 1), Ok(true));
        assert_eq!(p.take_destinations(), [(addr(1), 77)]);
        assert_eq!(p.admit(addr(1), 77, ROBOT, 3, 2), Ok(false));
        assert_eq!(p.admit(addr(1), 77, ROBOT, 3, 2), Err(Refusal::Replayed));
        // Another address is foreign while the gateway is alive, and after its silence may pair.
        assert_eq!(p.admit(addr(2), 88, ROBOT, 1, 5), Err(Refusal::Foreign));
        assert_eq!(p.admit(addr(2), 88, 0, 1, 13), Err(Refusal::WrongSession));
        assert_eq!(p.take_destinations(), [(addr(1), 77), (addr(2), 88)]);
        assert_eq!(p.admit(addr(2), 88, ROBOT, 2, 13), Ok(true));
        assert_eq!(p.take_destinations(), [(addr(2), 88)]);
        // The replaced session is a replay from anywhere.
        assert_eq!(p.admit(addr(1), 77, ROBOT, 99, 40), Err(Refusal::Replayed));
    }

    #[test]
    fn a_replayed_hello_neither_holds_off_a_gateway_nor_takes_a_live_link() {
        let mut p = Pairing::new(ROBOT, 10);
        // A recorded start-up frame, replayed many times a cycle before the gateway starts.
        for _ in 0..20 {
            assert_eq!(p.admit(addr(9), 55, 0, 1, 0), Err(Refusal::WrongSession));
        }
        assert_eq!(p.take_destinations(), [(addr(9), 55)]);
        // The gateway starts while the replays go on: it is challenged all the same, and pairs.
        p.admit(addr(9), 55, 0, 1, 1).unwrap_err();
        p.admit(addr(1), 77, 0, 1, 1).unwrap_err();
        p.admit(addr(9), 55, 0, 1, 1).unwrap_err();
        assert_eq!(p.take_destinations(), [(addr(9), 55), (addr(1), 77)]);
        assert_eq!(p.admit(addr(1), 77, ROBOT, 2, 2), Ok(true));
        // From another address while the gateway lives: foreign, not even challenged.
        assert_eq!(p.admit(addr(9), 55, 0, 1, 3), Err(Refusal::Foreign));
        assert_eq!(p.take_destinations(), [(addr(1), 77)]);
        // From the paired gateway's own address: challenged, but the link keeps its frames.
        assert_eq!(p.admit(addr(1), 55, 0, 1, 4), Err(Refusal::WrongSession));
        assert_eq!(p.take_destinations(), [(addr(1), 77), (addr(1), 55)]);
        assert_eq!(p.admit(addr(1), 77, ROBOT, 3, 4), Ok(false));
        assert_eq!(p.peer(), Some((addr(1), 77)));
        // Replays of many recordings challenge a bounded number of senders per frame.
        for s in 0..100 {
            p.admit(addr(1), 1000 + s, 0, 1, 5).unwrap_err();
        }
        assert_eq!(p.take_destinations().len(), 1 + MAX_CHALLENGES);
    }

    #[test]
    fn recorded_frames_neither_pair_nor_drive() {
        let mut p = Pairing::new(ROBOT, 10);
        p.admit(addr(1), 77, ROBOT, 5, 0).unwrap();
        // From another address after the gateway's silence: its own session's old numbers.
        assert_eq!(p.admit(addr(9), 77, ROBOT, 4, 20), Err(Refusal::Replayed));
        // A recording from an earlier robot boot answers another robot session.
        assert_eq!(
            p.admit(addr(9), 55, 0x1234, 1, 20),
            Err(Refusal::WrongSession)
        );
        assert_eq!(p.admit(addr(1), 77, ROBOT, 6, 21), Ok(false));
        assert_eq!(p.peer(), Some((addr(1), 77)));
    }

    #[test]
    fn a_restarted_gateway_on_the_same_address_re_pairs() {
        let mut p = Pairing::new(ROBOT, 10);
        p.admit(addr(1), 77, ROBOT, 50, 0).unwrap();
        // Same address, new session, sequence from 1: it must first learn the robot's session.
        assert_eq!(p.admit(addr(1), 78, 0, 1, 1), Err(Refusal::WrongSession));
        assert_eq!(p.take_destinations(), [(addr(1), 77), (addr(1), 78)]);
        assert_eq!(p.admit(addr(1), 78, ROBOT, 2, 2), Ok(true));
        assert_eq!(p.peer(), Some((addr(1), 78)));
        assert_eq!(p.admit(addr(1), 77, ROBOT, 51, 3), Err(Refusal::Replayed));
    }
}
