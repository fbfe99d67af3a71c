//! Benchmarks of the learner numerics (one module each), wired into `tt4-cluster bench learner`.
pub mod cstep;
pub mod dynamics;
pub mod sstep;
