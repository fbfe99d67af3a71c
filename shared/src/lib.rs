//! Everything the cluster's processes share: the TT-4 robot model, its rapier simulator, the
//! observation spaces and cost, the policies that workers and the gateway run, and the IPC types.
//!
//! Module map:
//! - [`params`]: physical parameters of the robot and simulator (serde, TOML overrides, validation).
//! - [`geometry`]: nodes, rods, cables, faces, closed-face adjacency and rolling belts.
//! - [`sim`]: the rapier world of one TT-4: rods, cables, motors, terrain, blow-up detection.
//! - [`state`]: the 96-d state vector and its layout; action dimension.
//! - [`trajectory`]: a trajectory's data (the buffers a rollout writes, an owned copy, read access
//!   wherever it lives) and why a rollout is invalid, beneath the simulator, rollouts and IPC.
//! - [`obs`]: observation spaces (accelerometers, gravity, rod vectors, motor positions, …).
//! - [`cost`]: the per-control-step cost.
//! - [`controller`]: the controller interface and the hand-engineered punctuated-rolling gait.
//! - [`rollout`]: running a controller for T control steps and recording X, U, O and cost.
//! - [`sampling`]: what one training sample is (conditions, start states, initial controllers,
//!   exploration noise, the controller per sample, replacement rounds), for workers and the
//!   in-process trainer alike.
//! - [`evaluation`]: fixed-time, noise-free rollouts from settled bases (the paper's Fig. 4).
//! - [`seed`]: rollout seeds derived from (run seed, iteration, condition, sample).
//! - [`randomization`]: domain randomization: `[randomization]` ranges, the per-rollout perturbed
//!   robot drawn from a seed, and the sensor bias and noise (shared with the emulator).
//! - [`calibration`]: the cable offsets identified from the robot at rest on its closed faces,
//!   and the command correction they give.
//! - [`certificate`]: whether a policy is safe to deploy, judged run by run on robots that are
//!   not the model.
//! - [`linear_gaussian`]: time-varying linear-Gaussian controllers u ~ N(K x + k, Σ).
//! - [`mlp`]: the global neural-network policy: inference, safetensors checkpoints, the robot
//!   profile a policy was trained for and the digest every load verifies.
//! - [`ipc`]: iceoryx2 service names and zero-copy message types.
//! - [`assignment`]: which worker samples which (condition, sample).
//! - [`run`]: the run directory layout and the [`run::RunSpec`] all processes of a run share.
//! - [`supervision`]: how a supervised process notices that its supervisor died.
//! - [`config`]: the training configuration (`tt4-cluster up`), embedded defaults and TOML overrides.
//! - [`quote`]: what an error quotes of a value (never megabytes of it).
pub mod assignment;
pub mod calibration;
pub mod certificate;
pub mod config;
pub mod controller;
pub mod cost;
pub mod evaluation;
pub mod geometry;
pub mod ipc;
pub mod linear_gaussian;
pub mod mlp;
pub mod obs;
pub mod params;
pub mod quote;
pub mod randomization;
pub mod rollout;
pub mod run;
pub mod sampling;
pub mod seed;
pub mod sim;
pub mod state;
pub mod supervision;
pub mod trajectory;
