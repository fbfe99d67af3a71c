//! The gateway's safety on loopback, against a bare robot socket the test drives frame by frame:
//! link loss → RELAX within 3 cycles; a storm of malformed, corrupted, forged, replayed and stale
//! datagrams is survived, never accepted and fully counted; another loopback address is ignored.

mod common;

use common::{FakeRobot, PERIOD, gateway_config};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::{Duration, Instant};
use tt4_hw_gateway::auth::{Auth, Key};
use tt4_hw_gateway::gateway::{CycleKind, Gateway};
use tt4_hw_gateway::hand::SensorHand;
use tt4_hw_gateway::protocol::{Frame, GatewayFrame, Header, MAX_FRAME_LEN, SensorFrame};
use tt4_shared::params::SimConfig;

fn hand_gateway(robot: std::net::SocketAddr, period: Duration) -> Gateway {
    let sim = SimConfig::default();
    let mut config = gateway_config(robot);
    config.period = period;
    config.max_age = Duration::from_secs(10);
    Gateway::new(config, Box::new(SensorHand::new(&sim, 0.1))).unwrap()
}

fn kind_of(frame: Frame) -> &'static str {
    match frame {
        Frame::Gateway(GatewayFrame::Command { .. }) => "command",
        Frame::Gateway(GatewayFrame::Relax { .. }) => "relax",
        Frame::Gateway(GatewayFrame::Stop { .. }) => "stop",
        Frame::Sensor(_) => "sensor",
    }
}

/// Discards whatever the gateway has sent so far.
fn drain(robot: &FakeRobot) {
    robot.socket.set_nonblocking(true).unwrap();
    let mut buf = [0u8; 512];
    while robot.socket.recv_from(&mut buf).is_ok() {}
    robot.socket.set_nonblocking(false).unwrap();
}

#[test]
fn link_loss_relaxes_on_the_third_missed_cycle_and_holds_until_the_link_returns() {
    let mut robot = FakeRobot::bind([127, 0, 0, 1]);
    let mut gw = hand_gateway(robot.addr(), PERIOD);
    let to = gw.local_addr().unwrap();
    // Before any frame the gateway RELAXes: that is how the robot learns its address.
    assert_eq!(gw.cycle(&mut |_| {}), CycleKind::LinkLost);
    assert_eq!(kind_of(robot.recv()), "relax");
    for _ in 0..5 {
        let f = robot.next_frame();
        robot.send(&f, to);
        assert_eq!(gw.cycle(&mut |_| {}), CycleKind::Command);
        assert_eq!(kind_of(robot.recv()), "command");
    }
    // The robot falls silent: two holds, then RELAX on the third missed cycle.
    let silent = Instant::now();
    let kinds: Vec<CycleKind> = (0..6).map(|_| gw.cycle(&mut |_| {})).collect();
    assert_eq!(
        kinds,
        [
            CycleKind::Hold,
            CycleKind::Hold,
            CycleKind::LinkLost,
            CycleKind::LinkLost,
            CycleKind::LinkLost,
            CycleKind::LinkLost
        ]
    );
    let received: Vec<&str> = (0..6).map(|_| kind_of(robot.recv())).collect();
    assert_eq!(
        received,
        ["command", "command", "relax", "relax", "relax", "relax"]
    );
    // Deadlines from the last frame: holds at 1.5 and 2.5 periods, RELAX at 3, 4, 5 and 6.
    let elapsed = silent.elapsed();
    assert!(elapsed >= PERIOD * 6 - PERIOD / 10, "{elapsed:?}");
    assert!(gw.link_lost());
    // The link returns: commands again, from a reset pilot.
    let f = robot.next_frame();
    robot.send(&f, to);
    assert_eq!(gw.cycle(&mut |_| {}), CycleKind::Command);
    assert_eq!(kind_of(robot.recv()), "command");
    let r = gw.report();
    assert_eq!((r.stats.link_up, r.stats.link_lost), (2, 1));
    assert_eq!((r.stats.holds, r.link.accepted), (2, 6));
}

/// A valid frame, corrupted in one of several ways; returns the bytes. The robot's key seals the
/// frames whose content is wrong (replays, stale, NaN, wrong session, wrong direction).
fn corrupt(
    rng: &mut ChaCha8Rng,
    robot: &FakeRobot,
    valid: &SensorFrame,
    last_good: u32,
) -> Vec<u8> {
    let auth = &robot.auth;
    let mut buf = [0u8; MAX_FRAME_LEN];
    let reseal = |b: &mut Vec<u8>| {
        let n = b.len();
        let crc = crc32fast::hash(&b[..n - 4]);
        b[n - 4..].copy_from_slice(&crc.to_le_bytes());
    };
    let mut f = *valid;
    match rng.random_range(0..10) {
        // Random bytes of random length (0 included).
        0 => (0..rng.random_range(0..=300))
            .map(|_| rng.random())
            .collect(),
        // One bit flipped anywhere.
        1 => {
            let n = f.encode(&mut buf, auth);
            let mut b = buf[..n].to_vec();
            let bit = rng.random_range(0..n * 8);
            b[bit / 8] ^= 1 << (bit % 8);
            b
        }
        // Another protocol version, correctly sealed.
        2 => {
            let n = f.encode(&mut buf, auth);
            let mut b = buf[..n].to_vec();
            b[4] = rng.random_range(2..=255);
            reseal(&mut b);
            b
        }
        // Truncated or padded, resealed.
        3 => {
            let n = f.encode(&mut buf, auth);
            let mut b = buf[..n].to_vec();
            if rng.random_bool(0.5) {
                b.truncate(rng.random_range(28..n));
            } else {
                b.extend((0..rng.random_range(1..64)).map(|_| rng.random::<u8>()));
            }
            reseal(&mut b);
            b
        }
        // A replay: the sequence number of an already accepted frame.
        4 => {
            f.header.seq = rng.random_range(0..=last_good);
            let n = f.encode(&mut buf, auth);
            buf[..n].to_vec()
        }
        // A newer sequence number with a timestamp from the past.
        5 => {
            f.header.seq = last_good + 1 + rng.random_range(0..1000);
            f.header.timestamp_us = rng.random_range(0..=valid.header.timestamp_us);
            let n = f.encode(&mut buf, auth);
            buf[..n].to_vec()
        }
        // A NaN or infinity in a reading, correctly sealed.
        6 => {
            f.header.seq = last_good + 1;
            f.acc[rng.random_range(0..6)] = if rng.random_bool(0.5) {
                f32::NAN
            } else {
                f32::INFINITY
            };
            let n = f.encode(&mut buf, auth);
            buf[..n].to_vec()
        }
        // A gateway frame (a command) coming from the robot.
        7 => {
            let c = GatewayFrame::Command {
                header: Header {
                    seq: last_good + 1,
                    timestamp_us: 5,
                    ..valid.header
                },
                answers: 1,
                targets: [0.6; 24],
            };
            let n = c.encode(&mut buf, auth);
            buf[..n].to_vec()
        }
        // A forgery with a valid CRC: no tag, or one under another key, any sequence number.
        8 => {
            f.header.seq = rng.random();
            let n = if rng.random_bool(0.5) {
                f.encode(&mut buf, &Auth::Insecure)
            } else {
                f.encode(&mut buf, &Auth::keyed(&[Key::from_bytes(rng.random())]))
            };
            buf[..n].to_vec()
        }
        // Authentic, but answering another gateway session (a recording from before).
        _ => {
            f.header.seq = last_good + 1 + rng.random_range(0..1000);
            f.header.peer_session = valid
                .header
                .peer_session
                .wrapping_add(rng.random_range(1..9));
            let n = f.encode(&mut buf, auth);
            buf[..n].to_vec()
        }
    }
}

#[test]
fn ten_thousand_bad_datagrams_are_survived_never_accepted_and_all_counted() {
    const STORM: usize = 10_000;
    // Batches stay far below the kernel's receive buffer, so none is lost before counting.
    const BATCH: usize = 25;
    let mut robot = FakeRobot::bind([127, 0, 0, 1]);
    let mut gw = hand_gateway(robot.addr(), Duration::from_millis(1));
    let to = gw.local_addr().unwrap();
    // The start-up RELAX tells the robot the gateway's session.
    assert_eq!(gw.cycle(&mut |_| {}), CycleKind::LinkLost);
    robot.recv();
    let good = robot.next_frame();
    robot.send(&good, to);
    assert_eq!(gw.cycle(&mut |_| {}), CycleKind::Command);
    // Timestamps ahead of the storm's frames: a newer robot clock.
    robot.clock_us += 10_000_000;
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut sent = 0;
    let start = Instant::now();
    while sent < STORM {
        for _ in 0..BATCH.min(STORM - sent) {
            let bytes = corrupt(&mut rng, &robot, &good, good.header.seq);
            robot.send_raw(&bytes, to);
            sent += 1;
        }
        let kind = gw.cycle(&mut |_| {});
        assert_ne!(
            kind,
            CycleKind::Command,
            "a corrupted datagram drove a command"
        );
    }
    // Let the gateway count what is still queued (bounded).
    while gw.link_stats().dropped() < STORM as u64 && start.elapsed() < Duration::from_secs(20) {
        gw.cycle(&mut |_| {});
    }
    let link = gw.link_stats().clone();
    println!("{link:?}");
    assert_eq!(link.accepted, 1, "{link:?}");
    assert_eq!(link.dropped(), STORM as u64, "{link:?}");
    for (name, n) in [
        ("malformed", link.decode.malformed),
        ("bad_crc", link.decode.bad_crc),
        ("wrong_version", link.decode.wrong_version),
        ("unauthenticated", link.decode.unauthenticated),
        ("wrong_session", link.wrong_session),
        ("replayed", link.replayed),
        ("stale", link.stale),
    ] {
        assert!(n > 500, "{name}: {n} of {STORM}");
    }
    assert_eq!(link.foreign, 0);
    // Still alive: the next valid frame is commanded.
    drain(&robot);
    let next = robot.next_frame();
    robot.send(&next, to);
    assert_eq!(gw.cycle(&mut |_| {}), CycleKind::Command);
    assert_eq!(kind_of(robot.recv()), "command");
}

#[test]
fn frames_from_another_loopback_address_are_ignored() {
    let mut robot = FakeRobot::bind([127, 0, 0, 1]);
    let mut impostor = FakeRobot::bind([127, 0, 0, 2]);
    impostor
        .socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut gw = hand_gateway(robot.addr(), PERIOD);
    let to = gw.local_addr().unwrap();
    for _ in 0..20 {
        // Perfectly valid frames, even with the robot's own port number.
        let f = impostor.next_frame();
        impostor.send(&f, to);
        assert_eq!(gw.cycle(&mut |_| {}), CycleKind::LinkLost);
    }
    let link = gw.link_stats().clone();
    assert_eq!((link.foreign, link.accepted), (20, 0), "{link:?}");
    // Nothing was ever sent to the impostor; the robot only got RELAX.
    let mut buf = [0u8; 64];
    assert!(impostor.socket.recv_from(&mut buf).is_err());
    let kinds: Vec<&str> = (0..20).map(|_| kind_of(robot.recv())).collect();
    assert!(kinds.iter().all(|&k| k == "relax"), "{kinds:?}");
    let f = robot.next_frame();
    robot.send(&f, to);
    assert_eq!(
        gw.cycle(&mut |_| {}),
        CycleKind::Command,
        "{:?}",
        gw.link_stats()
    );
}
