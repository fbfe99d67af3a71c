//! The run contract every process of the cluster shares: the training configuration, the run
//! directory and manifest, what one training sample is, and how a supervised process notices
//! its supervisor died — over the crates beneath, re-exported here under one roof.
//!
//! Module map:
//! - [`config`]: the training configuration (`tt4-cluster up`), embedded defaults and TOML
//!   overrides.
//! - [`run`]: the run directory layout and the [`run::RunManifest`] all processes of a run share.
//! - [`sampling`]: what one training sample is (conditions, start states, initial controllers,
//!   exploration noise, the controller per sample, replacement rounds), for workers and the
//!   in-process trainer alike.
//! - [`supervision`]: how a supervised process notices that its supervisor died.
//!
//! Re-exported: `tt4-model`, the robot's terms ([`params`], [`geometry`], [`state`],
//! [`trajectory`], [`seed`], [`quote`], [`robot`]); `tt4-policy`, the controllers and policy files
//! ([`linear_gaussian`], [`mlp`]); `tt4-sim`, the simulator and what runs on it ([`sim`],
//! [`obs`], [`cost`], [`controller`], [`rollout`], [`evaluation`], [`randomization`],
//! [`calibration`], [`certificate`], [`bench`](mod@bench)); `tt4-ipc`, the channels and the
//! deal of work over the workers ([`ipc`], [`assignment`]).

pub use tt4_ipc as ipc;
pub use tt4_ipc::assignment;
pub use tt4_model::{geometry, params, quote, robot, seed, state, trajectory};
pub use tt4_policy::{linear_gaussian, mlp};
pub use tt4_sim::{
    bench, calibration, certificate, controller, cost, evaluation, obs, randomization, rollout, sim,
};

pub mod config;
pub mod run;
pub mod sampling;
pub mod supervision;
