//! Benchmarks of the learner numerics (one module each), wired into `tt4-cluster bench learner`,
//! and the fitted dynamics' prediction error per terrain (`tt4-cluster bench dynamics-error`).
pub mod cstep;
pub mod dynamics;
pub mod dynamics_error;
pub mod sstep;
