//! Property: whatever the robot reports, every command that leaves the gateway lies inside the
//! rest-length window and within the rate limit of the motor's measured position.

mod common;

use common::{FakeRobot, gateway_config};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::cell::RefCell;
use tt4_hw_gateway::gateway::{CycleKind, Gateway};
use tt4_hw_gateway::hand::SensorHand;
use tt4_hw_gateway::pilot::{Pilot, PolicyPilot};
use tt4_hw_gateway::protocol::{Frame, GatewayFrame};
use tt4_hw_gateway::safety::MotorLimits;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::params::SimConfig;
use tt4_shared::state::ACTION_DIM;

/// The limits' own definition, restated: inside the window, and within `max_step_m` of the
/// encoder unless the encoder is so far out of the window that both cannot hold.
fn within(l: &MotorLimits, target: f32, encoder: f32) -> bool {
    let in_window = (l.min_m..=l.max_m).contains(&target);
    let lo = l.min_m.max(encoder - l.max_step_m);
    let hi = l.max_m.min(encoder + l.max_step_m);
    in_window && (lo > hi || (lo..=hi).contains(&target))
}

proptest! {
    #[test]
    fn clamped_targets_obey_the_limits_for_any_raw_target(
        raw in prop::array::uniform24(prop_oneof![
            any::<f64>(),
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            -2.0..2.0f64,
        ]),
        encoders in prop::array::uniform24(-5.0f32..5.0),
    ) {
        let l = MotorLimits::from_config(&SimConfig::default(), 0.1);
        let mut out = [0.0f32; ACTION_DIM];
        l.clamp(&raw, &encoders, &mut out);
        for i in 0..ACTION_DIM {
            prop_assert!(within(&l, out[i], encoders[i]), "motor {i}: {} from raw {} at encoder {}", out[i], raw[i], encoders[i]);
        }
    }
}

/// Any observation the robot can send: finite readings of any size, encoders anywhere.
fn frame_strategy() -> impl Strategy<Value = ([f32; 6], [f32; ACTION_DIM])> {
    let reading = prop_oneof![-30.0f32..30.0, -1e6f32..1e6, Just(0.0f32)];
    let encoder = prop_oneof![0.0f32..0.75, -10.0f32..10.0, Just(0.5986f32)];
    (
        prop::array::uniform6(reading),
        prop::array::uniform24(encoder),
    )
}

/// Sends each generated frame to the gateway over loopback and checks the command it sends back.
fn commands_stay_within_limits(pilot: Box<dyn Pilot>) {
    let robot = RefCell::new(FakeRobot::bind([127, 0, 0, 1]));
    let mut config = gateway_config(robot.borrow().addr());
    // The fake robot's clock runs 20 ms per frame whatever the wall time: on a loaded machine one
    // slow case would make the next frame stale, which is not what this test is about.
    config.max_age = std::time::Duration::from_secs(60);
    let limits = config.limits;
    let gw = RefCell::new(Gateway::new(config, pilot).unwrap());
    let to = gw.borrow().local_addr().unwrap();
    // The start-up RELAX.
    gw.borrow_mut().cycle(&mut |_| {});
    robot.borrow().recv();
    let checked = std::cell::Cell::new(0);
    let mut runner = TestRunner::new(Config {
        cases: 300,
        ..Config::default()
    });
    runner
        .run(&frame_strategy(), |(acc, encoders)| {
            let mut r = robot.borrow_mut();
            let mut f = r.next_frame();
            f.acc = acc;
            f.encoders = encoders;
            r.send(&f, to);
            prop_assert_eq!(gw.borrow_mut().cycle(&mut |_| {}), CycleKind::Command);
            let Frame::Gateway(GatewayFrame::Command {
                targets, answers, ..
            }) = r.recv()
            else {
                return Err(TestCaseError::fail("not a command"));
            };
            prop_assert_eq!(answers, f.header.seq);
            for i in 0..ACTION_DIM {
                prop_assert!(
                    within(&limits, targets[i], encoders[i]),
                    "motor {}: {} at encoder {}",
                    i,
                    targets[i],
                    encoders[i]
                );
            }
            checked.set(checked.get() + 1);
            Ok(())
        })
        .unwrap();
    assert_eq!(checked.get(), 300);
}

#[test]
fn policy_commands_stay_within_the_limits_for_any_observation() {
    // Large weights: the raw outputs range far outside the window.
    let policy = MlpPolicy::with_init_std(
        tt4_shared::obs::ObservationSpace::acc6_motors(),
        &[32, 32],
        ACTION_DIM,
        1.0,
        9,
    );
    commands_stay_within_limits(Box::new(PolicyPilot::new(policy).unwrap()));
}

#[test]
fn hand_gait_commands_stay_within_the_limits_for_any_observation() {
    let sim = SimConfig::default();
    commands_stay_within_limits(Box::new(SensorHand::new(&sim, 0.1)));
}
