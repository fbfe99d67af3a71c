//! Gateway + emulated robot on loopback: the hand-engineered gait, run from sensor frames only,
//! rolls the robot forward along its belt.

mod common;

use common::{RobotThread, gateway_config, run_gateway};
use tt4_hw_gateway::faults::FaultConfig;
use tt4_hw_gateway::hand::SensorHand;
use tt4_shared::geometry::BELT;
use tt4_shared::params::SimConfig;

/// The belt faces of `faces` are consecutive in the belt's rolling order.
fn rolls_forward_along_the_belt(faces: &[usize]) -> bool {
    faces
        .windows(2)
        .all(|w| tt4_shared::geometry::belt_successor(w[0]) == Some(w[1]))
}

#[test]
fn the_hand_gait_rolls_the_emulated_robot_forward() {
    let robot = RobotThread::start(FaultConfig::default(), 0);
    let sim = SimConfig::default();
    let pilot = Box::new(SensorHand::new(&sim, sim.sim.control_period_s));
    // 250 cycles = 25 s of robot time at the hand gait's ~4.6 s per step.
    let gw = run_gateway(gateway_config(robot.addr), pilot, 250)
        .join()
        .unwrap();
    let r = robot.finish();
    println!("{r:#?}\n{gw:#?}");
    assert!(r.invalid.is_none(), "{:?}", r.invalid);
    assert!(r.faces.len() >= 4, "faces {:?}", r.faces);
    assert!(
        rolls_forward_along_the_belt(&r.faces),
        "faces {:?}",
        r.faces
    );
    assert!(r.faces.iter().all(|f| BELT.contains(f)));
    assert!(r.distance_m > 0.5, "distance {} m", r.distance_m);
    assert_eq!(gw.link.dropped(), 0, "{:?}", gw.link);
    assert!(gw.stats.commands > 200, "{:?}", gw.stats);
}
