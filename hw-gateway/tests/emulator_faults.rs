//! The emulated robot: its faults are really applied (latency, loss, motor spread, asymmetry),
//! and a dead radio makes the gateway RELAX the robot within three cycles.

mod common;

use common::{PERIOD, RobotThread, gateway_config, run_gateway, test_auth};
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;
use tt4_hw_gateway::emulator::{LinkEventKind, MotorMode};
use tt4_hw_gateway::faults::FaultConfig;
use tt4_hw_gateway::hand::SensorHand;
use tt4_hw_gateway::protocol::{self, Frame, GatewayFrame, Header, MAX_FRAME_LEN, SensorFrame};
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::{Perturbation, RandomizationConfig};
use tt4_shared::seed::perturbation_seed;

/// A minimal gateway: announces itself with RELAX, then answers each sensor frame with
/// `targets` (the first answer, which names the robot's session, pairs it).
struct FakeGateway {
    socket: UdpSocket,
    robot: SocketAddr,
    seq: u32,
    robot_session: std::cell::Cell<u32>,
}

impl FakeGateway {
    fn pair(robot: SocketAddr) -> Self {
        let socket = UdpSocket::bind(common::loopback()).unwrap();
        socket
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        let mut g = Self {
            socket,
            robot,
            seq: 0,
            robot_session: std::cell::Cell::new(0),
        };
        // As the gateway does: RELAX until the robot's first frame (its challenge) arrives, which
        // a lossy link may drop, like the RELAX itself.
        g.socket.set_read_timeout(Some(PERIOD * 10)).unwrap();
        let mut buf = [0u8; 512];
        for _ in 0..50 {
            g.send(GatewayFrame::Relax {
                header: Header::default(),
                answers: 0,
            });
            if g.socket.peek_from(&mut buf).is_ok() {
                break;
            }
        }
        g.socket
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        g
    }

    fn send(&mut self, mut f: GatewayFrame) {
        self.seq += 1;
        match &mut f {
            GatewayFrame::Command { header, .. }
            | GatewayFrame::Relax { header, .. }
            | GatewayFrame::Stop { header, .. } => {
                header.session = FAKE_GATEWAY_SESSION;
                header.peer_session = self.robot_session.get();
                header.seq = self.seq;
            }
        }
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = f.encode(&mut buf, &test_auth());
        self.socket.send_to(&buf[..n], self.robot).unwrap();
    }

    fn sensor(&self) -> SensorFrame {
        self.try_sensor().expect("a sensor frame")
    }

    fn try_sensor(&self) -> Option<SensorFrame> {
        let mut buf = [0u8; 512];
        let (n, _) = self.socket.recv_from(&mut buf).ok()?;
        match protocol::decode(&buf[..n], &test_auth()).unwrap() {
            Frame::Sensor(s) => {
                self.robot_session.set(s.header.session);
                Some(s)
            }
            other => panic!("not a sensor frame: {other:?}"),
        }
    }

    fn command(&mut self, answering: &SensorFrame, targets: [f32; 24]) {
        self.send(GatewayFrame::Command {
            header: Header {
                timestamp_us: answering.header.timestamp_us,
                ..Header::default()
            },
            answers: answering.header.seq,
            targets,
        });
    }
}

const FAKE_GATEWAY_SESSION: u32 = 0x6A7E_0001;

fn nominal() -> f32 {
    SimConfig::default().robot.nominal_rest_length_m() as f32
}

#[test]
fn latency_and_loss_are_applied_both_ways() {
    let robot = RobotThread::start(
        FaultConfig {
            latency_ms: 30.0,
            drop: 0.2,
            seed: 5,
            ..FaultConfig::default()
        },
        0,
    );
    let mut gw = FakeGateway::pair(robot.addr);
    gw.socket.set_read_timeout(Some(PERIOD * 10)).unwrap();
    let mut frames = 0;
    // Unpaired, the robot samples without sending: its first frame is the challenge, and it
    // sends no other until the answer to it has arrived and paired. Count gaps after that.
    let mut last_seq = None;
    let mut gaps = 0u64;
    while frames < 150 {
        // Lost commands leave the robot holding; a lost frame is simply skipped.
        let Some(s) = gw.try_sensor() else { break };
        if let Some(last) = last_seq
            && frames > 1
        {
            gaps += (s.header.seq - last - 1) as u64;
        }
        last_seq = Some(s.header.seq);
        frames += 1;
        gw.command(&s, [nominal(); 24]);
    }
    let r = robot.finish();
    println!("{r:?}");
    // Every frame sent was lost with probability 0.2, each way.
    let lost = r.sensor_frames_lost as f64 / (r.sensor_frames_lost + r.sensor_frames_sent) as f64;
    assert!((0.1..0.3).contains(&lost), "sensor loss {lost}");
    // Gaps in the sequence numbers received are frames the emulator lost.
    assert!(
        gaps > 10 && gaps <= r.sensor_frames_lost,
        "{gaps} gaps, {} lost",
        r.sensor_frames_lost
    );
    assert_eq!(frames, 150);
    assert!(r.gateway_frames_lost > 10, "{}", r.gateway_frames_lost);
    // Frame stamped → command applied: 30 ms out and 30 ms back.
    let l = r.loop_latency;
    assert!((59_000.0..70_000.0).contains(&l.p50_us), "{l:?}");
}

#[test]
fn motor_spread_gives_each_motor_its_own_speed() {
    let robot = RobotThread::start(
        FaultConfig {
            motor_spread: 0.5,
            seed: 2,
            ..FaultConfig::default()
        },
        0,
    );
    let mut gw = FakeGateway::pair(robot.addr);
    let start = gw.sensor();
    // Two cycles toward a target 10 cm short: every motor is still on its way.
    let target = [nominal() - 0.1; 24];
    gw.command(&start, target);
    let mut s = gw.sensor();
    gw.command(&s, target);
    s = gw.sensor();
    drop(robot);
    let moved: Vec<f32> = start
        .encoders
        .iter()
        .zip(&s.encoders)
        .map(|(a, b)| a - b)
        .collect();
    let (lo, hi) = moved
        .iter()
        .fold((f32::MAX, 0.0f32), |(lo, hi), &m| (lo.min(m), hi.max(m)));
    println!("moved {moved:?}");
    // Nominal speed 0.15 m/s: at most 3 cm in two cycles; factors in [0.5, 1.5]. How far short
    // of that depends on when in its cycle each command arrives (the emulator applies it on
    // arrival, and a loaded machine answers late), which is the same for every motor: the
    // ratio of the fastest to the slowest does not depend on it, the distances do.
    assert!(lo > 0.002 && hi < 0.046, "{lo} .. {hi}");
    assert!(hi / lo > 1.5, "speeds too alike: {lo} .. {hi}");
}

#[test]
fn a_robot_drawn_from_randomization_is_the_trainers_robot_with_its_control_delay() {
    let randomization = RandomizationConfig {
        latency_ms: [40.0, 40.0],
        rod_mass: 0.2,
        friction: Some([0.6, 0.8]),
        settle_s: 0.5,
        ..RandomizationConfig::default()
    };
    let faults = FaultConfig {
        seed: 9,
        ..FaultConfig::default()
    };
    let robot = RobotThread::start_robot(faults, randomization.clone(), 0, common::test_auth());
    let mut gw = FakeGateway::pair(robot.addr);
    let start = gw.sensor();
    let target = [nominal() - 0.1; 24];
    let mut s = start;
    for _ in 0..10 {
        gw.command(&s, target);
        s = gw.sensor();
        if s.encoders[0] != start.encoders[0] {
            break;
        }
    }
    let r = robot.finish();
    // The first cycle under the command: it arrives a moment after the frame and acts 40 ms
    // later (the robot's delay), so the motors run at 0.15 m/s for the cycle's remaining
    // 100 − d ms, d the frame-to-effect delay the emulator measured.
    // d is at least the robot's 40 ms, plus the reply's own time: stretched fivefold at this
    // speed-up, a loaded machine's few ms of wall time are tens of ms; within the cycle.
    let d = r.control_delay;
    assert!(
        d.count >= 1 && (40_000.0..100_000.0).contains(&d.p50_us),
        "{d:?}"
    );
    let (early, late) = (d.max_us / 1e6, (d.p50_us.min(d.mean_us) - 1e3) / 1e6);
    for (a, b) in start.encoders.iter().zip(&s.encoders) {
        let moved = (a - b) as f64;
        assert!(
            (0.15 * (0.1 - early) - 2e-4..0.15 * (0.1 - late) + 2e-4).contains(&moved),
            "moved {moved} m, not 0.15 m/s for 100 ms − {d:?}"
        );
    }
    // The same draw as a training rollout with this seed and these ranges.
    let drawn = Perturbation::draw(&randomization, perturbation_seed(9));
    assert_eq!(r.robot, drawn);
    assert!(drawn.rod_mass_factor.iter().any(|f| (f - 1.0).abs() > 0.05));
}

#[test]
fn asymmetry_is_invisible_to_the_encoders_but_not_to_the_imus() {
    let symmetric = RobotThread::start(FaultConfig::default(), 0);
    let skewed = RobotThread::start(
        FaultConfig {
            asymmetry: 0.05,
            seed: 4,
            ..FaultConfig::default()
        },
        0,
    );
    let a = FakeGateway::pair(symmetric.addr).sensor();
    let b = FakeGateway::pair(skewed.addr).sensor();
    for (x, y) in a.encoders.iter().zip(&b.encoders) {
        assert!(
            (x - nominal()).abs() < 1e-4 && (y - nominal()).abs() < 1e-4,
            "{x} {y}"
        );
    }
    let d = a
        .acc
        .iter()
        .zip(&b.acc)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(
        d > 0.05,
        "the skewed robot stands like the symmetric one: {:?} vs {:?}",
        a.acc,
        b.acc
    );
}

#[test]
fn a_dead_radio_relaxes_the_robot_within_three_cycles_and_the_link_recovers() {
    let robot = RobotThread::start(FaultConfig::default(), 0);
    let sim = SimConfig::default();
    let pilot = Box::new(SensorHand::new(&sim, sim.sim.control_period_s));
    let gw = run_gateway(gateway_config(robot.addr), pilot, 120);
    while robot.control.cycles() < 30 {
        std::thread::sleep(PERIOD / 4);
    }
    robot
        .control
        .radio_cut
        .store(true, std::sync::atomic::Ordering::Relaxed);
    while robot.control.cycles() < 60 {
        std::thread::sleep(PERIOD / 4);
    }
    robot
        .control
        .radio_cut
        .store(false, std::sync::atomic::Ordering::Relaxed);
    let g = gw.join().unwrap();
    let r = robot.finish();
    println!("{:?}\n{:?}", r.events, g.stats);
    let at = |what: LinkEventKind, after: u64| {
        r.events
            .iter()
            .find(|e| e.what == what && e.cycle >= after)
            .map(|e| e.cycle)
    };
    let cut = at(LinkEventKind::RadioCut, 0).unwrap();
    let relaxed = at(LinkEventKind::Mode(MotorMode::Relaxed), cut).unwrap();
    // The gateway misses frames due 1, 2 and 3 cycles after the last one (with half a cycle of
    // grace): RELAX lands 3 robot cycles after the cut. Two threads' wake-ups on a machine whose
    // few cores are busy add up to two more robot cycles here; the exact third-cycle rule is
    // pinned without timing noise by `link_safety::link_loss_relaxes_on_the_third_missed_cycle_…`.
    assert!(relaxed - cut <= 5, "cut at {cut}, relaxed at {relaxed}");
    let restored = at(LinkEventKind::RadioRestored, cut).unwrap();
    let commanded = at(LinkEventKind::Mode(MotorMode::Commanded), restored).unwrap();
    assert!(
        commanded - restored <= 2,
        "restored at {restored}, commanded at {commanded}"
    );
    assert_eq!(
        (g.stats.link_up, g.stats.link_lost),
        (2, 1),
        "{:?}",
        g.stats
    );
}
