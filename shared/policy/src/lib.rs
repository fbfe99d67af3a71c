//! The controllers of the cluster and what a policy file says about itself, beneath the
//! simulator: no rapier, no iceoryx2.
//!
//! Module map:
//! - [`linear_gaussian`]: time-varying linear-Gaussian controllers u ~ N(K x + k, Σ), the local
//!   policies of guided policy search.
//! - [`mlp`]: the global neural-network policy: inference, safetensors checkpoints, the robot
//!   profile a policy was trained for, the deployment settings it runs under and the digest
//!   every load verifies.
//! - [`verdict`]: the certificate a policy file carries: the run-by-run bar and its verdict.
//!
//! Built on `tt4-model` (the robot's terms, the observation spaces); the simulator
//! (`tt4-shared`) runs these controllers and makes the certificate's runs.

pub use tt4_model::{obs_space, params, state};

pub mod linear_gaussian;
pub mod mlp;
pub mod verdict;
