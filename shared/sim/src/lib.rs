//! The TT-4 in simulation: its rapier world and everything that runs a controller on it.
//!
//! Module map (the crates beneath, re-exported: `tt4-model` — [`params`], [`geometry`],
//! [`state`], [`trajectory`], [`seed`], [`quote`] —, and `tt4-policy` — [`linear_gaussian`],
//! [`mlp`]):
//! - [`sim`]: the rapier world of one TT-4: rods, cables, motors, sensors, terrain, blow-up
//!   detection.
//! - [`obs`]: the observation spaces of `tt4_model::obs_space`, read off the simulator
//!   (accelerometers, gravity, rod vectors, motor positions, …).
//! - [`cost`]: the per-control-step cost.
//! - [`controller`]: the controller interface, the hand-engineered punctuated-rolling gait, and
//!   the deployment's limit on how fast targets move (shared with the gateway).
//! - [`rollout`]: running a controller for T control steps and recording X, U, O and cost.
//! - [`evaluation`]: fixed-time rollouts from settled bases (the paper's Fig. 4), and a policy
//!   run as the gateway runs it on a drawn robot.
//! - [`randomization`]: domain randomization: `[randomization]` ranges, the per-rollout perturbed
//!   robot drawn from a seed, and the sensor bias and noise (shared with the emulator).
//! - [`calibration`]: the cable offsets identified from the robot at rest on its closed faces,
//!   and the command correction they give.
//! - [`certificate`]: whether a policy is safe to deploy, judged run by run on robots that are
//!   not the model (the verdict's types are `tt4_policy::verdict`'s), and the validation set
//!   that chooses the iterate a run hands over.
//! - [`bench`](mod@bench): `bench sim`, physics steps per second against a bare rapier world.
//!
//! No iceoryx2, and nothing of a training run (its configuration, directory, sampling: the
//! `tt4-shared` crate above).

pub use tt4_model::{geometry, params, quote, seed, state, trajectory};
pub use tt4_policy::{linear_gaussian, mlp};

pub mod bench;
pub mod calibration;
pub mod certificate;
pub mod controller;
pub mod cost;
pub mod evaluation;
pub mod obs;
pub mod randomization;
pub mod rollout;
pub mod sim;
