//! The TT-4 in its own terms, beneath everything that simulates, learns or talks: what every
//! process of the cluster agrees on before any physics, numerics or transport.
//!
//! Module map:
//! - [`params`]: physical parameters of the robot and simulator (serde, TOML overrides,
//!   validation, the errors that name a field).
//! - [`geometry`]: nodes, rods, cables, faces, closed-face adjacency and rolling belts.
//! - [`state`]: the 96-d state vector and its layout; action dimension.
//! - [`trajectory`]: a trajectory's data (the buffers a rollout writes, an owned copy, read
//!   access wherever it lives) and why a rollout is invalid.
//! - [`obs_space`]: the observation spaces a policy reads (names, blocks, sizes, sensors).
//! - [`robot`]: a robot described in a file (`robots/*.toml`), checked before anything is built.
//! - [`seed`]: rollout seeds derived from (run seed, iteration, condition, sample).
//! - [`quote`]: what an error quotes of a value (never megabytes of it).
//!
//! No rapier, iceoryx2 or faer: the simulator (`tt4-shared`), the channels (`tt4-ipc`) and the
//! learner build on this crate, never the other way round.

pub mod geometry;
pub mod obs_space;
pub mod params;
pub mod quote;
pub mod robot;
pub mod seed;
pub mod state;
pub mod trajectory;
