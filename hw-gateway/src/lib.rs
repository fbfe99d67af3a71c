//! The gateway between the cluster and the TT-4 robot, and an emulated robot to test it with.
//!
//! Module map:
//! - [`auth`]: the pre-shared key file and the HMAC-SHA256 tag every frame carries.
//! - [`protocol`]: the UDP frame format of `docs/robot-protocol.md` (encode, decode, validate).
//! - [`link`]: the gateway's socket: address filter, tag, session, replay and staleness checks,
//!   drop counters.
//! - [`safety`]: motor window and rate limits on every command, the deployment's target rate
//!   limit as a pilot wrapper; the link watchdog.
//! - [`pilot`]: the pilot interface, observations built from sensor frames, the MLP policy pilot.
//! - [`sensing`]: ground face and rest detection from the six rod IMUs.
//! - [`hand`]: the hand-engineered punctuated-rolling gait on sensor frames.
//! - [`calibrate`]: the cable-offset calibration on the robot: the rest-reading pilot, a face's
//!   reading, and the pilot wrapper that corrects commands by a calibration.
//! - [`gateway`]: the 10 Hz control loop.
//! - [`follow`]: `--follow`: policy updates from the cluster, trajectories back to it.
//! - [`faults`]: the hardware faults the emulator reproduces (latency, loss, motors, asymmetry).
//! - [`emulator`]: the simulator behind the robot protocol (`tt4-cluster emulate-robot`);
//!   [`emulator::pairing`]: which gateway it obeys.
//! - [`latency`]: latency logs and percentiles.
//! - [`signal`]: stop flags and Ctrl-C.
//! - [`bench`](mod@bench): gateway cycle latency on loopback, with and without authentication
//!   (for `tt4-cluster bench gateway`).
pub mod auth;
pub mod bench;
pub mod calibrate;
pub mod emulator;
pub mod faults;
pub mod follow;
pub mod gateway;
pub mod hand;
pub mod latency;
pub mod link;
pub mod pilot;
pub mod protocol;
pub mod safety;
pub mod sensing;
pub mod signal;
