//! The worker process: it owns conditions (base faces) and their rollouts. Each iteration it reads
//! the learner's command, takes the current global policy or its conditions' local controllers,
//! and writes every rollout straight into a loaned iceoryx2 sample.
//!
//! Modules: [`worker`] (the process loop), [`sampling`] (the controller of a rollout and its
//! seeding). Who samples what is `tt4_shared::assignment`.
pub mod sampling;
pub mod worker;
