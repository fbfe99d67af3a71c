//! One model of the link: the emulator applies a command at the physics step it arrives on, so
//! a loop latency on the link and the same control delay inside the robot (training's
//! `randomization.latency_ms`) give the robot the same control delay and the same gait.

mod common;

use common::{RobotThread, gateway_config, run_gateway, test_auth};
use std::time::Duration;
use tt4_hw_gateway::emulator::EmulatorReport;
use tt4_hw_gateway::faults::FaultConfig;
use tt4_hw_gateway::hand::SensorHand;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::RandomizationConfig;

/// Real time: the scheduling jitter of a loaded test machine is not stretched by a speed-up.
const REAL_TIME: Duration = Duration::from_millis(100);
const CYCLES: u64 = 150;

/// The hand gait through a real gateway for [`CYCLES`] cycles on a robot whose link has
/// `link_ms` one way and whose firmware delays every command by `robot_ms`.
fn hand_gait(link_ms: f64, robot_ms: f64) -> EmulatorReport {
    let randomization = RandomizationConfig {
        latency_ms: [robot_ms, robot_ms],
        ..RandomizationConfig::default()
    };
    let faults = FaultConfig {
        latency_ms: link_ms,
        ..FaultConfig::default()
    };
    let robot = RobotThread::start_robot_at(faults, randomization, 0, test_auth(), REAL_TIME);
    let mut config = gateway_config(robot.addr);
    config.period = REAL_TIME;
    config.max_age = 2 * REAL_TIME + Duration::from_secs_f64(2.0 * link_ms / 1e3);
    let sim = SimConfig::default();
    let pilot = Box::new(SensorHand::new(&sim, sim.sim.control_period_s));
    let gateway = run_gateway(config, pilot, CYCLES);
    let g = gateway.join().expect("gateway thread");
    assert!(g.stats.commands > CYCLES / 2, "{g:?}");
    robot.finish()
}

#[test]
fn a_delay_on_the_link_and_the_same_delay_on_the_robot_are_the_same_robot() {
    let on_link = std::thread::spawn(|| hand_gait(50.0, 0.0));
    let on_robot = hand_gait(0.0, 100.0);
    let on_link = on_link.join().expect("link run");
    let ms = |r: &EmulatorReport| {
        let d = r.control_delay;
        (d.p50_us / 1e3, d.p99_us / 1e3, d.count)
    };
    let (link, robot) = (ms(&on_link), ms(&on_robot));
    println!(
        "control delay (p50, p99, commands): link {link:?}, robot {robot:?}; distance link {:.3} \
         m, robot {:.3} m; faces {:?} / {:?}",
        on_link.distance_m, on_robot.distance_m, on_link.faces, on_robot.faces
    );
    // Both: 100 ms and the gateway's own fraction of a ms, at physics-step resolution. Before
    // commands applied on arrival, a command waited for the next cycle boundary: the robot's
    // own 100 ms came on top of almost a whole cycle.
    for (p50, p99, count) in [link, robot] {
        assert!(count > CYCLES / 2, "{count} commands dated");
        assert!((100.0..108.0).contains(&p50), "p50 {p50} ms");
        assert!(
            p99 < 130.0,
            "p99 {p99} ms: a command waited for a cycle boundary"
        );
    }
    assert!((link.0 - robot.0).abs() < 5.0, "{link:?} against {robot:?}");
    // The same gait: it tips over the same faces, as far.
    assert!(on_link.faces.len() >= 3 && on_robot.faces.len() >= 3);
    let (a, b) = (on_link.distance_m, on_robot.distance_m);
    assert!(
        (a - b).abs() < 0.15 * a.abs().max(b.abs()),
        "{a} m against {b} m"
    );
}
