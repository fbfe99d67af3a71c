//! The worker process: it owns conditions (base faces) and their rollouts. Each iteration it reads
//! the learner's command, takes the current global policy or its conditions' local controllers,
//! and writes every rollout straight into a loaned iceoryx2 sample.
//!
//! Modules: [`worker`] (the process loop), [`validation`] (the validation runs it owes, made
//! while the learner computes). What a rollout is — start states, controllers, noise,
//! seeds — is `tt4_shared::sampling`, shared with the in-process trainer; who samples what is
//! `tt4_shared::assignment`.
pub mod validation;
pub mod worker;
