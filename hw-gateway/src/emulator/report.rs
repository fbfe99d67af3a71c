//! What the emulated robot tells the outside: live controls, link events and its final report.

use crate::faults::FaultConfig;
use crate::latency::LatencySummary;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use tt4_shared::randomization::Perturbation;

/// Live controls of a running emulator (other threads, tests).
#[derive(Debug, Default)]
pub struct EmulatorControl {
    /// While set, the robot sends nothing (a dead radio); it still listens.
    pub radio_cut: AtomicBool,
    pub(super) cycles: AtomicU64,
}

impl EmulatorControl {
    /// Cycles completed so far.
    pub fn cycles(&self) -> u64 {
        self.cycles.load(Ordering::Relaxed)
    }
}

/// What the robot is doing with its motors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MotorMode {
    Commanded,
    Relaxed,
    Stopped,
}

/// A change in the robot's link or motor mode, with the cycle it happened on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct LinkEvent {
    pub cycle: u64,
    pub what: LinkEventKind,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkEventKind {
    Paired,
    Mode(MotorMode),
    RadioCut,
    RadioRestored,
}

/// Frames the robot rejected.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct RobotRejects {
    /// Refused by the decoder, or a robot's frame type.
    #[serde(flatten)]
    pub decode: crate::protocol::DecodeRejects,
    /// Authenticated, but not answering this robot session (a gateway still pairing, or a
    /// recording).
    pub wrong_session: u64,
    pub replayed: u64,
    pub foreign: u64,
}

/// What an emulator run did.
#[derive(Clone, Debug, Serialize)]
pub struct EmulatorReport {
    pub cycles: u64,
    pub sim_time_s: f64,
    /// CoM displacement along the start heading (m).
    pub distance_m: f64,
    /// Closed faces stood on, in order, without repeats in a row.
    pub faces: Vec<usize>,
    pub invalid: Option<String>,
    pub faults: FaultConfig,
    /// The emulated robot: its randomization draw.
    pub robot: Perturbation,
    pub sensor_frames_sent: u64,
    pub sensor_frames_lost: u64,
    pub commands: u64,
    pub relax: u64,
    pub stop: u64,
    pub gateway_frames_lost: u64,
    pub rejected: RobotRejects,
    /// Sensor frame → command applied, on the robot's clock (both ways' latency and the gateway).
    pub loop_latency: LatencySummary,
    /// Sensor frame read → the command answering it acts on the motors, in simulated time (µs):
    /// the loop latency at physics-step resolution plus the robot's own delay, the control delay
    /// the policy lives with (training's `randomization.latency_ms` and jitter).
    pub control_delay: LatencySummary,
    pub events: Vec<LinkEvent>,
    pub final_mode: MotorMode,
}
