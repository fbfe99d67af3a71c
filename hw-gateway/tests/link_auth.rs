//! Authentication on the gateway's side, against a bare robot socket: a forged frame, however
//! well-formed, moves no state (a huge sequence number cannot lock the robot out); a rebooted
//! robot is re-synced without restarting the gateway, and its old session is a replay; frames
//! made before the gateway started do not count.

mod common;

use common::{FakeRobot, gateway_config};
use std::time::Duration;
use tt4_hw_gateway::auth::{Auth, Key};
use tt4_hw_gateway::gateway::{CycleKind, Gateway};
use tt4_hw_gateway::hand::SensorHand;
use tt4_hw_gateway::protocol::{Frame, GatewayFrame, MAX_FRAME_LEN, SensorFrame};
use tt4_shared::params::SimConfig;

/// A gateway driving the hand gait, and the fake robot it controls, already introduced: the
/// robot has received the start-up RELAX and knows the gateway's session.
fn introduced() -> (Gateway, FakeRobot) {
    let robot = FakeRobot::bind([127, 0, 0, 1]);
    let sim = SimConfig::default();
    let mut config = gateway_config(robot.addr());
    config.max_age = Duration::from_secs(10);
    let mut gw = Gateway::new(config, Box::new(SensorHand::new(&sim, 0.1))).unwrap();
    assert_eq!(gw.cycle(&mut |_| {}), CycleKind::LinkLost);
    assert!(matches!(
        robot.recv(),
        Frame::Gateway(GatewayFrame::Relax { .. })
    ));
    assert_eq!(robot.gateway_session.get(), gw.session());
    (gw, robot)
}

/// Sends the robot's next frame and expects a command answering it.
fn commanded(gw: &mut Gateway, robot: &mut FakeRobot) -> SensorFrame {
    let to = gw.local_addr().unwrap();
    let f = robot.next_frame();
    robot.send(&f, to);
    assert_eq!(
        gw.cycle(&mut |_| {}),
        CycleKind::Command,
        "{:?}",
        gw.link_stats()
    );
    match robot.recv() {
        Frame::Gateway(GatewayFrame::Command { answers, .. }) => assert_eq!(answers, f.header.seq),
        other => panic!("not a command: {other:?}"),
    }
    f
}

fn sealed(frame: &SensorFrame, auth: &Auth) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = frame.encode(&mut buf, auth);
    buf[..n].to_vec()
}

#[test]
fn a_spoofed_high_sequence_frame_does_not_lock_the_robot_out() {
    let (mut gw, mut robot) = introduced();
    let to = gw.local_addr().unwrap();
    for _ in 0..3 {
        commanded(&mut gw, &mut robot);
    }
    // From the robot's own address, CRC-valid, answering the right session, sequence near the
    // top: once without a tag, once with a tag under a guessed key.
    let mut spoof = robot.next_frame();
    spoof.header.seq = 0xFFFF_FFF0;
    spoof.header.timestamp_us = u64::MAX / 2;
    robot.send_raw(&sealed(&spoof, &Auth::Insecure), to);
    robot.send_raw(
        &sealed(&spoof, &Auth::keyed(&[Key::from_bytes([7; 32])])),
        to,
    );
    assert_eq!(gw.cycle(&mut |_| {}), CycleKind::Hold);
    robot.recv();
    // The real robot's next frames are still commanded, numbered on from before the spoof.
    robot.seq -= 1;
    for _ in 0..5 {
        commanded(&mut gw, &mut robot);
    }
    let link = gw.link_stats();
    assert_eq!(link.decode.unauthenticated, 2, "{link:?}");
    assert_eq!(
        (link.accepted, link.replayed, link.stale),
        (8, 0, 0),
        "{link:?}"
    );
    assert!(!gw.link_lost());
}

#[test]
fn a_rebooted_robot_is_resynced_and_its_old_session_is_a_replay() {
    let (mut gw, mut robot) = introduced();
    let to = gw.local_addr().unwrap();
    let mut recorded = Vec::new();
    for _ in 0..5 {
        let f = commanded(&mut gw, &mut robot);
        recorded.push(sealed(&f, &robot.auth));
    }
    // The robot reboots: a new session, sequence numbers and clock from the start.
    robot.reboot();
    for _ in 0..3 {
        commanded(&mut gw, &mut robot);
    }
    // Its old session's frames, replayed byte for byte: authentic, yet replays.
    for bytes in &recorded {
        robot.send_raw(bytes, to);
    }
    assert_eq!(gw.cycle(&mut |_| {}), CycleKind::Hold);
    robot.recv();
    commanded(&mut gw, &mut robot);
    let link = gw.link_stats();
    assert_eq!((link.sessions, link.replayed), (2, 5), "{link:?}");
    assert_eq!(link.accepted, 9, "{link:?}");
}

#[test]
fn frames_answering_another_gateway_session_do_not_count() {
    let (mut gw, mut robot) = introduced();
    let to = gw.local_addr().unwrap();
    // Recorded before this gateway started: they answer another gateway's session.
    let ours = robot.gateway_session.get();
    for _ in 0..4 {
        robot.gateway_session.set(ours ^ 0x5A5A);
        let f = robot.next_frame();
        robot.send(&f, to);
        assert_eq!(gw.cycle(&mut |_| {}), CycleKind::LinkLost);
        robot.recv();
    }
    // recv() learnt the gateway's session again from its RELAX.
    assert_eq!(robot.gateway_session.get(), ours);
    commanded(&mut gw, &mut robot);
    let link = gw.link_stats();
    assert_eq!((link.wrong_session, link.accepted), (4, 1), "{link:?}");
}

#[test]
fn a_robot_with_another_key_is_never_accepted() {
    let (mut gw, mut robot) = introduced();
    let to = gw.local_addr().unwrap();
    robot.auth = Auth::keyed(&[Key::from_bytes([3; 32])]);
    for _ in 0..5 {
        let f = robot.next_frame();
        robot.send(&f, to);
        assert_eq!(gw.cycle(&mut |_| {}), CycleKind::LinkLost);
    }
    let link = gw.link_stats();
    assert_eq!(
        (link.decode.unauthenticated, link.accepted),
        (5, 0),
        "{link:?}"
    );
    // Nothing the gateway sent verifies under the wrong key either.
    let mut buf = [0u8; 512];
    let (n, _) = robot.socket.recv_from(&mut buf).unwrap();
    assert!(tt4_hw_gateway::protocol::decode(&buf[..n], &robot.auth).is_err());
}
