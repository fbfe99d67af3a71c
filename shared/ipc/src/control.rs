//! Command and control: the learner tells the workers what to sample ([`Command`], history 1 so
//! a restarted worker learns the current iteration at once), and every worker reports its
//! [`WorkerStatus`] as a heartbeat. Both messages are small fixed-size `#[repr(C)]` values
//! sent by copy.

use super::events::{Wakeable, receive_within};
use super::names::{COMMAND, MAX_CONDITIONS, MAX_WORKERS, STATUS, open_event, service_name};
use super::{EVENT_DATA, IpcError, IpcNode, IpcService, RunDomain, iox, now_unix_ns};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ZeroCopySend;
use std::time::Duration;

/// What a [`Command`] asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandKind {
    /// Sample iteration k with the given controllers / policy version.
    StartIteration = 1,
    /// Finish the current rollout, send nothing more, exit.
    Shutdown = 2,
    /// Sample nothing; validate the policy of `validate_version` (the end of a run, or the
    /// validation runs of a worker lost before it delivered them).
    Validate = 3,
}

/// Which controller generates the rollouts of an iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum SamplingMode {
    /// The global policy (on-policy sampling, MDGPS variant).
    OnPolicy = 0,
    /// The local linear-Gaussian controller of each condition.
    LocalController = 1,
}

/// A learner → workers command. `#[repr(C)]`, 576 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("tt4::ipc::Command")]
pub struct Command {
    /// Increases with every command, so workers can ignore repeats.
    pub seq: u64,
    /// Policy version the rollouts must use.
    pub policy_version: u64,
    /// A [`CommandKind`] code.
    pub kind: u32,
    /// GPS iteration k.
    pub iteration: u32,
    /// A [`SamplingMode`] code.
    pub sampling: u32,
    /// Rollouts per assigned condition (N).
    pub samples_per_condition: u32,
    /// Index of the first rollout: the command asks for samples first_sample .. first_sample + N
    /// of each assigned condition (0, or a multiple of N for a replacement round).
    pub first_sample: u32,
    /// Explicit padding (zero).
    pub reserved: u32,
    /// The workers of this round (bit w: worker w), over which every condition's samples are
    /// split ([`crate::assignment::Roster`]).
    pub roster: u64,
    /// The policy version to run on the validation set once the rollouts are done, 0 for
    /// none (`tt4_shared::certificate::validation`).
    pub validate_version: u64,
    /// The workers the validation runs are split over (bit w: worker w): this host's.
    pub validation_roster: u64,
    /// Bit m of word w: worker w samples condition m.
    pub condition_mask: [u64; MAX_WORKERS],
}

impl Command {
    /// "Start iteration `iteration`" with no conditions assigned yet (see [`Self::assign`]).
    pub fn start_iteration(
        seq: u64,
        iteration: u32,
        policy_version: u64,
        sampling: SamplingMode,
        samples_per_condition: u32,
    ) -> Self {
        Self {
            seq,
            policy_version,
            kind: CommandKind::StartIteration as u32,
            iteration,
            sampling: sampling as u32,
            samples_per_condition,
            first_sample: 0,
            reserved: 0,
            roster: 0,
            validate_version: 0,
            validation_roster: 0,
            condition_mask: [0; MAX_WORKERS],
        }
    }

    /// "Shut down".
    pub fn shutdown(seq: u64) -> Self {
        Self {
            kind: CommandKind::Shutdown as u32,
            ..Self::start_iteration(seq, 0, 0, SamplingMode::OnPolicy, 0)
        }
    }

    /// The same command for samples `first` .. `first` + N (a replacement round).
    pub fn with_first_sample(mut self, first: u32) -> Self {
        self.first_sample = first;
        self
    }

    /// The same command over the workers of `roster`.
    pub fn with_roster(mut self, roster: crate::assignment::Roster) -> Self {
        self.roster = roster.0;
        self
    }

    /// The same command, also asking for the validation runs of policy `version` over the
    /// workers of `roster`.
    pub fn with_validation(mut self, version: u64, roster: crate::assignment::Roster) -> Self {
        self.validate_version = version;
        self.validation_roster = roster.0;
        self
    }

    /// "Validate policy `version` over `roster`", nothing to sample.
    pub fn validate(seq: u64, version: u64, roster: crate::assignment::Roster) -> Self {
        Self {
            kind: CommandKind::Validate as u32,
            ..Self::start_iteration(seq, 0, version, SamplingMode::OnPolicy, 0)
        }
        .with_validation(version, roster)
    }

    /// The policy version to validate and the workers to split its runs over, if any.
    pub fn validation(&self) -> Option<(u64, crate::assignment::Roster)> {
        (self.validate_version != 0).then_some((
            self.validate_version,
            crate::assignment::Roster(self.validation_roster),
        ))
    }

    /// The workers of this round.
    pub fn roster(&self) -> crate::assignment::Roster {
        crate::assignment::Roster(self.roster)
    }

    /// Assigns `condition` to `worker`.
    pub fn assign(&mut self, worker: usize, condition: usize) -> Result<(), IpcError> {
        super::check_at_most("worker id", worker, MAX_WORKERS - 1)?;
        super::check_at_most("condition", condition, MAX_CONDITIONS - 1)?;
        self.condition_mask[worker] |= 1 << condition;
        Ok(())
    }

    /// The decoded kind (`None` for unknown codes).
    pub fn kind(&self) -> Option<CommandKind> {
        match self.kind {
            1 => Some(CommandKind::StartIteration),
            2 => Some(CommandKind::Shutdown),
            3 => Some(CommandKind::Validate),
            _ => None,
        }
    }

    /// The decoded sampling mode (`None` for unknown codes).
    pub fn sampling_mode(&self) -> Option<SamplingMode> {
        match self.sampling {
            0 => Some(SamplingMode::OnPolicy),
            1 => Some(SamplingMode::LocalController),
            _ => None,
        }
    }

    /// The conditions assigned to `worker`, ascending (none for ids out of range).
    pub fn conditions_for(&self, worker: usize) -> impl Iterator<Item = usize> + use<> {
        let mask = self.condition_mask.get(worker).copied().unwrap_or(0);
        (0..MAX_CONDITIONS).filter(move |m| mask >> m & 1 == 1)
    }
}

/// What a worker is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum WorkerState {
    /// Connecting its ports.
    Starting = 0,
    /// Waiting for a command.
    Idle = 1,
    /// Running rollouts of the current command.
    Sampling = 2,
    /// Leaving after a shutdown command or signal.
    Stopping = 3,
}

/// A worker heartbeat. `#[repr(C)]`, 32 bytes.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("tt4::ipc::WorkerStatus")]
pub struct WorkerStatus {
    /// Wall-clock send time, ns since the Unix epoch (set by the publisher).
    pub sent_unix_ns: u64,
    /// Rollouts finished in the current iteration.
    pub rollouts_done: u64,
    /// Worker id.
    pub worker_id: u32,
    /// OS process id.
    pub pid: u32,
    /// Iteration being sampled (or last sampled).
    pub iteration: u32,
    /// A [`WorkerState`] code.
    pub state: u32,
}

impl WorkerStatus {
    /// The decoded state (`None` for unknown codes).
    pub fn worker_state(&self) -> Option<WorkerState> {
        Some(match self.state {
            0 => WorkerState::Starting,
            1 => WorkerState::Idle,
            2 => WorkerState::Sampling,
            3 => WorkerState::Stopping,
            _ => return None,
        })
    }
}

/// A publisher of small copied messages plus the notifier that wakes the other side.
#[derive(Debug)]
pub(super) struct CopySender<T: Copy + core::fmt::Debug + ZeroCopySend + 'static> {
    pub(super) publisher: Publisher<IpcService, T, ()>,
    notifier: Notifier<IpcService>,
}

impl<T: Copy + core::fmt::Debug + ZeroCopySend + 'static> CopySender<T> {
    pub(super) fn send(&self, value: T) -> Result<usize, IpcError> {
        let delivered = self
            .publisher
            .send_copy(value)
            .map_err(iox("sending control message"))?;
        self.notifier
            .notify()
            .map_err(iox("notifying control message"))?;
        Ok(delivered)
    }
}

/// The matching receiver.
#[derive(Debug)]
pub(super) struct CopyReceiver<T: Copy + core::fmt::Debug + ZeroCopySend + 'static> {
    subscriber: Subscriber<IpcService, T, ()>,
    pub(super) listener: Listener<IpcService>,
}

impl<T: Copy + core::fmt::Debug + ZeroCopySend + 'static> CopyReceiver<T> {
    pub(super) fn receive(&self) -> Result<Option<T>, IpcError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(iox("receiving control message"))?;
        Ok(sample.map(|s| *s.payload()))
    }
}

type CopyFactory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<IpcService, T, ()>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<IpcService>;

/// Which way a channel of small copied messages runs, which fixes its QoS.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Flow {
    /// To every worker, latest wins (commands, membership).
    ToWorkers,
    /// Worker heartbeats to the learner: the latest matter, old ones may be dropped.
    Heartbeat,
    /// Worker results to the learner, each one needed: a deep queue.
    Results,
}

/// Opens the service `name` for `T` with the QoS of `flow`.
fn open_copy_service<T: Copy + core::fmt::Debug + ZeroCopySend + 'static>(
    node: &IpcNode,
    domain: &RunDomain,
    name: &str,
    flow: Flow,
) -> Result<(CopyFactory<T>, EventFactory), IpcError> {
    let ipc = domain.ipc();
    let (qos, events) = match flow {
        Flow::ToWorkers => (ipc.broadcast_qos(4, 2), ipc.workers_events()),
        Flow::Heartbeat => (ipc.status_qos(), ipc.learner_events()),
        Flow::Results => (ipc.results_qos(), ipc.learner_events()),
    };
    let service = qos
        .apply(
            node.service_builder(&service_name(name)?)
                .publish_subscribe::<T>(),
        )
        .open_or_create()
        .map_err(iox("opening control service"))?;
    Ok((service, open_event(node, name, events)?))
}

pub(super) fn sender<T: Copy + core::fmt::Debug + ZeroCopySend + 'static>(
    node: &IpcNode,
    domain: &RunDomain,
    name: &str,
    flow: Flow,
) -> Result<CopySender<T>, IpcError> {
    let (service, events) = open_copy_service::<T>(node, domain, name, flow)?;
    Ok(CopySender {
        publisher: service
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(iox("creating control publisher"))?,
        notifier: events
            .notifier_builder()
            .default_event_id(EVENT_DATA)
            .create()
            .map_err(iox("creating control notifier"))?,
    })
}

pub(super) fn receiver<T: Copy + core::fmt::Debug + ZeroCopySend + 'static>(
    node: &IpcNode,
    domain: &RunDomain,
    name: &str,
    flow: Flow,
) -> Result<CopyReceiver<T>, IpcError> {
    let (service, events) = open_copy_service::<T>(node, domain, name, flow)?;
    Ok(CopyReceiver {
        subscriber: service
            .subscriber_builder()
            .create()
            .map_err(iox("creating control subscriber"))?,
        listener: events
            .listener_builder()
            .create()
            .map_err(iox("creating control listener"))?,
    })
}

/// The learner's command sender.
#[derive(Debug)]
pub struct CommandPublisher(CopySender<Command>);

impl CommandPublisher {
    /// Opens the command channel of the domain.
    pub fn new(node: &IpcNode, domain: &RunDomain) -> Result<Self, IpcError> {
        sender(node, domain, COMMAND, Flow::ToWorkers).map(Self)
    }

    /// Sends `command` to all workers; returns the number of receivers.
    pub fn send(&self, command: &Command) -> Result<usize, IpcError> {
        self.0.send(*command)
    }

    /// Delivers the latest command to workers that joined since the last send.
    pub fn update_connections(&self) -> Result<(), IpcError> {
        self.0
            .publisher
            .update_connections()
            .map_err(iox("updating command connections"))
    }
}

/// A worker's command receiver.
#[derive(Debug)]
pub struct CommandSubscriber(CopyReceiver<Command>);

impl CommandSubscriber {
    /// Opens the command channel of the domain.
    pub fn new(node: &IpcNode, domain: &RunDomain) -> Result<Self, IpcError> {
        receiver(node, domain, COMMAND, Flow::ToWorkers).map(Self)
    }

    /// The next queued command, oldest first.
    pub fn receive(&self) -> Result<Option<Command>, IpcError> {
        self.0.receive()
    }

    /// Like [`Self::receive`] but sleeps on the event for up to `timeout`.
    pub fn receive_timeout(&self, timeout: Duration) -> Result<Option<Command>, IpcError> {
        receive_within(&self.0.listener, timeout, || self.0.receive())
    }
}

impl Wakeable for CommandSubscriber {
    fn listener(&self) -> &Listener<IpcService> {
        &self.0.listener
    }
}

/// A worker's heartbeat sender.
#[derive(Debug)]
pub struct StatusPublisher(CopySender<WorkerStatus>);

impl StatusPublisher {
    /// Opens the status channel of the domain.
    pub fn new(node: &IpcNode, domain: &RunDomain) -> Result<Self, IpcError> {
        sender(node, domain, STATUS, Flow::Heartbeat).map(Self)
    }

    /// Sends `status` stamped with the current time (and this process id if `pid` is 0).
    pub fn send(&self, status: &WorkerStatus) -> Result<usize, IpcError> {
        let mut status = *status;
        status.sent_unix_ns = now_unix_ns();
        if status.pid == 0 {
            status.pid = std::process::id();
        }
        self.0.send(status)
    }
}

/// The learner's heartbeat receiver.
#[derive(Debug)]
pub struct StatusSubscriber(CopyReceiver<WorkerStatus>);

impl StatusSubscriber {
    /// Opens the status channel of the domain.
    pub fn new(node: &IpcNode, domain: &RunDomain) -> Result<Self, IpcError> {
        receiver(node, domain, STATUS, Flow::Heartbeat).map(Self)
    }

    /// The next queued status, oldest first per worker.
    pub fn receive(&self) -> Result<Option<WorkerStatus>, IpcError> {
        self.0.receive()
    }

    /// Like [`Self::receive`] but sleeps on the event for up to `timeout`.
    pub fn receive_timeout(&self, timeout: Duration) -> Result<Option<WorkerStatus>, IpcError> {
        receive_within(&self.0.listener, timeout, || self.0.receive())
    }
}

impl Wakeable for StatusSubscriber {
    fn listener(&self) -> &Listener<IpcService> {
        &self.0.listener
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Membership;

    #[test]
    fn command_assignments_round_trip() {
        let mut c = Command::start_iteration(7, 3, 11, SamplingMode::LocalController, 5);
        c.assign(0, 2).unwrap();
        c.assign(0, 5).unwrap();
        c.assign(63, 63).unwrap();
        assert!(c.assign(64, 0).is_err());
        assert!(c.assign(0, 64).is_err());
        assert_eq!(c.conditions_for(0).collect::<Vec<_>>(), [2, 5]);
        assert_eq!(c.conditions_for(63).collect::<Vec<_>>(), [63]);
        assert_eq!(c.conditions_for(1).count(), 0);
        assert_eq!(c.conditions_for(99).count(), 0);
        assert_eq!(c.kind(), Some(CommandKind::StartIteration));
        assert_eq!(c.sampling_mode(), Some(SamplingMode::LocalController));
        assert_eq!(Command::shutdown(8).kind(), Some(CommandKind::Shutdown));
        assert_eq!(std::mem::size_of::<Command>(), 576);
        assert_eq!(std::mem::size_of::<WorkerStatus>(), 32);
        assert_eq!(std::mem::size_of::<Membership>(), 32);
    }
}
