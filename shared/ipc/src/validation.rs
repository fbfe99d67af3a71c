//! Validation runs, worker → learner: one small message per run of the validation set
//! (`tt4_shared::certificate::validation`), sent by copy on a deep queue, since the learner needs
//! every one of them and may be computing when they arrive.

use super::control::{CopyReceiver, CopySender, Flow, receiver, sender};
use super::events::Wakeable;
use super::names::VALIDATION;
use super::{IpcError, IpcNode, IpcService, RunDomain};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ZeroCopySend;

/// The distance of one validation run. `#[repr(C)]`, 40 bytes.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tt4::ipc::ValidationRun")]
pub struct ValidationRun {
    /// The policy version run.
    pub version: u64,
    /// Distance along the heading (m).
    pub distance_m: f64,
    /// Wall time (ns) the worker spent on the run (the iteration's time budget sums it).
    pub run_ns: u64,
    /// The run's index in the validation set's jobs.
    pub job: u32,
    pub worker_id: u32,
    /// 1 when the run could not be made (the error is in the worker's log).
    pub failed: u32,
    /// Explicit padding (zero).
    pub reserved: u32,
}

/// A worker's sender of validation runs.
#[derive(Debug)]
pub struct ValidationRunPublisher(CopySender<ValidationRun>);

impl ValidationRunPublisher {
    pub fn new(node: &IpcNode, domain: &RunDomain) -> Result<Self, IpcError> {
        sender(node, domain, VALIDATION, Flow::Results).map(Self)
    }

    pub fn send(&self, run: &ValidationRun) -> Result<usize, IpcError> {
        self.0.send(*run)
    }
}

/// The learner's receiver of validation runs.
#[derive(Debug)]
pub struct ValidationRunSubscriber(CopyReceiver<ValidationRun>);

impl ValidationRunSubscriber {
    pub fn new(node: &IpcNode, domain: &RunDomain) -> Result<Self, IpcError> {
        receiver(node, domain, VALIDATION, Flow::Results).map(Self)
    }

    pub fn receive(&self) -> Result<Option<ValidationRun>, IpcError> {
        self.0.receive()
    }
}

impl Wakeable for ValidationRunSubscriber {
    fn listener(&self) -> &Listener<IpcService> {
        &self.0.listener
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_run_a_worker_sends_while_the_learner_computes_arrives() {
        let domain = RunDomain::isolated("validation-runs");
        {
            let learner = domain.create_node("learner").unwrap();
            let worker = domain.create_node("worker-0").unwrap();
            let rx = ValidationRunSubscriber::new(&learner, &domain).unwrap();
            let tx = ValidationRunPublisher::new(&worker, &domain).unwrap();
            // More than a heartbeat queue keeps, all sent before the learner looks.
            for job in 0..100 {
                let run = ValidationRun {
                    version: 9,
                    distance_m: job as f64 * 0.5,
                    job,
                    ..ValidationRun::default()
                };
                tx.send(&run).unwrap();
            }
            let got: Vec<ValidationRun> = std::iter::from_fn(|| rx.receive().unwrap()).collect();
            assert_eq!(got.len(), 100);
            assert!(
                got.iter()
                    .enumerate()
                    .all(|(i, r)| r.job == i as u32 && r.distance_m == i as f64 * 0.5)
            );
            assert_eq!(std::mem::size_of::<ValidationRun>(), 40);
        }
        // SAFETY: the domain is private to this test and its nodes are gone.
        unsafe { domain.remove_node_counter() };
    }
}
