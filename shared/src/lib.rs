//! Everything the cluster's processes share: the TT-4 robot model, its rapier simulator, the
//! observation spaces and cost, the policies that workers and the gateway run, and the IPC types.
//!
//! Module map (the crates beneath: `tt4-model`, the robot's terms — [`params`], [`geometry`],
//! [`state`], [`trajectory`], [`seed`], [`quote`], re-exported here —; `tt4-policy`, the
//! controllers and policy files — [`linear_gaussian`], [`mlp`] —; and `tt4-ipc`, the channels
//! and the deal of work over the workers, re-exported as [`ipc`] and [`assignment`]):
//! - [`sim`]: the rapier world of one TT-4: rods, cables, motors, sensors, terrain, blow-up
//!   detection.
//! - [`obs`]: the observation spaces of `tt4_model::obs_space`, read off the simulator
//!   (accelerometers, gravity, rod vectors, motor positions, …).
//! - [`cost`]: the per-control-step cost.
//! - [`controller`]: the controller interface and the hand-engineered punctuated-rolling gait.
//! - [`rollout`]: running a controller for T control steps and recording X, U, O and cost.
//! - [`sampling`]: what one training sample is (conditions, start states, initial controllers,
//!   exploration noise, the controller per sample, replacement rounds), for workers and the
//!   in-process trainer alike.
//! - [`evaluation`]: fixed-time, noise-free rollouts from settled bases (the paper's Fig. 4).
//! - [`randomization`]: domain randomization: `[randomization]` ranges, the per-rollout perturbed
//!   robot drawn from a seed, and the sensor bias and noise (shared with the emulator).
//! - [`calibration`]: the cable offsets identified from the robot at rest on its closed faces,
//!   and the command correction they give.
//! - [`certificate`]: whether a policy is safe to deploy, judged run by run on robots that are
//!   not the model (the verdict's types are `tt4_policy::verdict`'s).
//! - [`run`]: the run directory layout and the [`run::RunManifest`] all processes of a run share.
//! - [`bench`](mod@bench): `bench sim`, physics steps per second against a bare rapier world.
//! - [`supervision`]: how a supervised process notices that its supervisor died.
//! - [`config`]: the training configuration (`tt4-cluster up`), embedded defaults and TOML overrides.

pub use tt4_ipc as ipc;
pub use tt4_ipc::assignment;
pub use tt4_model::{geometry, params, quote, seed, state, trajectory};
pub use tt4_policy::{linear_gaussian, mlp};

pub mod bench;
pub mod calibration;
pub mod certificate;
pub mod config;
pub mod controller;
pub mod cost;
pub mod evaluation;
pub mod obs;
pub mod randomization;
pub mod rollout;
pub mod run;
pub mod sampling;
pub mod sim;
pub mod supervision;
