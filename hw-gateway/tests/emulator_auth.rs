//! Authentication on the robot's side (the emulator): a sender without the key can neither pair
//! with the robot nor drive it, before or while the real gateway runs; during a key rotation
//! both keys are accepted; the keyless mode is explicit and works on loopback.

mod common;

use common::{PERIOD, RobotThread, gateway_config, run_gateway, test_key};
use std::net::UdpSocket;
use tt4_hw_gateway::auth::{Auth, Key};
use tt4_hw_gateway::emulator::{LinkEventKind, MotorMode};
use tt4_hw_gateway::faults::FaultConfig;
use tt4_hw_gateway::hand::SensorHand;
use tt4_hw_gateway::protocol::{GatewayFrame, Header, MAX_FRAME_LEN};
use tt4_shared::params::SimConfig;

fn hand() -> Box<SensorHand> {
    let sim = SimConfig::default();
    Box::new(SensorHand::new(&sim, sim.sim.control_period_s))
}

/// A sender on the network without the key: well-formed, CRC-valid RELAX and commands, with no
/// tag or a tag under a guessed key.
struct Attacker {
    socket: UdpSocket,
    seq: u32,
}

impl Attacker {
    fn send(&mut self, to: std::net::SocketAddr) {
        self.seq += 1;
        let header = Header {
            session: 0xBAD,
            peer_session: self.seq, // a guess at the robot's session
            seq: self.seq,
            timestamp_us: 1,
        };
        let frame = if self.seq == 1 {
            GatewayFrame::Relax { header, answers: 0 }
        } else {
            GatewayFrame::Command {
                header,
                answers: self.seq,
                targets: [0.2; 24],
            }
        };
        let auth = if self.seq.is_multiple_of(2) {
            Auth::Insecure
        } else {
            Auth::keyed(&[Key::from_bytes([self.seq as u8; 32])])
        };
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = frame.encode(&mut buf, &auth);
        self.socket.send_to(&buf[..n], to).unwrap();
    }

    fn received_nothing(&self) -> bool {
        self.socket.set_nonblocking(true).unwrap();
        let mut buf = [0u8; 512];
        self.socket.recv_from(&mut buf).is_err()
    }
}

#[test]
fn an_unauthenticated_sender_can_neither_pair_with_nor_drive_the_robot() {
    let robot = RobotThread::start(FaultConfig::default(), 0);
    let mut attacker = Attacker {
        socket: UdpSocket::bind(common::loopback()).unwrap(),
        seq: 0,
    };
    // First on the link: 50 frames over 25 robot cycles.
    for _ in 0..50 {
        attacker.send(robot.addr);
        std::thread::sleep(PERIOD / 2);
    }
    assert!(
        attacker.received_nothing(),
        "the robot answered the attacker"
    );
    // The real gateway starts; the attacker goes on sending all along.
    let gateway_start = robot.control.cycles();
    let gw = run_gateway(gateway_config(robot.addr), hand(), 80);
    while !gw.is_finished() {
        attacker.send(robot.addr);
        std::thread::sleep(PERIOD / 2);
    }
    let g = gw.join().unwrap();
    let sent = u64::from(attacker.seq);
    let r = robot.finish();
    println!("{:?}\n{:?}\n{:?}", r.rejected, r.events, g.link);
    assert!(
        attacker.received_nothing(),
        "the robot answered the attacker"
    );
    assert_eq!(r.rejected.decode.unauthenticated, sent, "{:?}", r.rejected);
    // Paired once, with the gateway, and commanded only after it started.
    let paired: Vec<u64> = r
        .events
        .iter()
        .filter(|e| e.what == LinkEventKind::Paired)
        .map(|e| e.cycle)
        .collect();
    assert_eq!(paired.len(), 1, "{:?}", r.events);
    assert!(paired[0] >= gateway_start, "{:?}", r.events);
    let commanded = r
        .events
        .iter()
        .find(|e| e.what == LinkEventKind::Mode(MotorMode::Commanded))
        .expect("the gateway drove the robot");
    assert!(commanded.cycle >= gateway_start, "{:?}", r.events);
    // Every command the robot executed came from the gateway.
    assert!(r.commands > 50 && r.commands <= g.stats.commands + g.stats.holds);
    assert_eq!(g.stats.link_up, 1, "{:?}", g.stats);
}

#[test]
fn during_a_key_rotation_both_keys_are_accepted() {
    let (old, new) = (test_key(), Key::from_bytes([0x42; 32]));
    // Gateway first: still signs with the old key, accepts the new one; then the robot: signs
    // with the new key, still accepts the old one.
    let robot = RobotThread::start_with(
        FaultConfig::default(),
        0,
        Auth::keyed(&[new.clone(), old.clone()]),
    );
    let mut config = gateway_config(robot.addr);
    config.auth = Auth::keyed(&[old, new]);
    let g = run_gateway(config, hand(), 50).join().unwrap();
    let r = robot.finish();
    assert!(g.stats.commands > 30, "{:?} {:?}", g.stats, g.link);
    assert_eq!(
        (
            g.link.decode.unauthenticated,
            r.rejected.decode.unauthenticated
        ),
        (0, 0)
    );
}

#[test]
fn the_keyless_loopback_mode_is_explicit_and_works_end_to_end() {
    let keyless = Auth::insecure_loopback(common::loopback()).unwrap();
    let robot = RobotThread::start_with(FaultConfig::default(), 0, keyless.clone());
    let mut config = gateway_config(robot.addr);
    config.auth = keyless;
    let g = run_gateway(config, hand(), 50).join().unwrap();
    let r = robot.finish();
    assert_eq!(g.auth, "none");
    assert!(g.stats.commands > 30 && r.commands > 30, "{:?}", g.stats);
    // A keyed gateway refuses the keyless robot's frames (zero tags).
    let robot = RobotThread::start_with(FaultConfig::default(), 0, Auth::Insecure);
    let g = run_gateway(gateway_config(robot.addr), hand(), 20)
        .join()
        .unwrap();
    let r = robot.finish();
    // The keyless robot checks nothing, so it answered; the keyed gateway accepted none of it.
    assert!(r.sensor_frames_sent > 0, "{r:?}");
    assert_eq!(g.link.accepted, 0, "{:?}", g.link);
    assert!(g.link.decode.unauthenticated > 0, "{:?}", g.link);
}
