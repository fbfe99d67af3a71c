//! The per-run iceoryx2 domain: its file prefix, service names, the QoS every process must
//! use identically; releasing them is [`super::cleanup`].
//!
//! Isolation comes from iceoryx2's `global.prefix`, which prefixes every shared-memory object
//! and node file. Two runs with different run ids (or two tests with [`RunDomain::isolated`])
//! never see each other's services, even though the service names below are fixed.
//!
//! The first process that creates a service fixes its QoS and later openers must ask for no
//! more, so every QoS value is derived from [`IpcConfig`] here and nowhere else.

use super::{EVENT_ID_MAX, EVENT_NOTIFIER_DEAD, IpcError, IpcNode, IpcService, iox};
use iceoryx2::config::Config;
use iceoryx2::node::{NodeBuilder, NodeState};
use iceoryx2::prelude::{
    CallbackProgression, FileName, IceoryxSend, Node, NodeName, SemanticString, ServiceName,
    SignalHandlingMode, ZeroCopySend,
};
use iceoryx2::service::builder::publish_subscribe;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use serde::{Deserialize, Serialize};
use std::fmt::Debug;
use std::sync::atomic::{AtomicU64, Ordering};

/// Trajectory channel, worker → learner.
pub const TRAJECTORY: &str = "tt4/trajectory";
/// Trajectories recorded on the robot, gateway → whoever logs them (never the learner: they
/// carry no simulated state).
pub const HARDWARE_TRAJECTORY: &str = "tt4/hardware-trajectory";
/// Global policy broadcast, learner → workers.
pub const POLICY: &str = "tt4/policy";
/// Command channel, learner → workers.
pub const COMMAND: &str = "tt4/command";
/// Worker status and heartbeats, worker → learner.
pub const STATUS: &str = "tt4/status";
/// Validation runs, worker → learner.
pub const VALIDATION: &str = "tt4/validation";
/// Which joined hosts' workers take part, host bridge → learner (multi-host runs).
pub const MEMBERSHIP: &str = "tt4/membership";
/// Event service announcing new controller updates (any condition), learner → workers.
pub const CONTROLLER_EVENT: &str = "tt4/controller";

/// Service of the controller update of condition `m` (one service per condition, so each keeps
/// its own latest update).
pub fn controller(m: usize) -> String {
    format!("tt4/controller/{m}")
}

/// Largest number of workers (bits of [`super::Command::condition_mask`]).
pub const MAX_WORKERS: usize = 64;
/// Largest number of conditions (bits of one condition mask word).
pub const MAX_CONDITIONS: usize = 64;

/// Sizes of the cluster that fix the QoS of every service. All processes of a run must use the
/// same values (they come from the run configuration).
///
/// Shared memory is preallocated (and zeroed) per publisher: `subscribers × (buffer + borrowed)
/// + history + loans` chunks. The largest is each controller publisher: about
/// `2 (max_workers + 3) + 2` chunks of `T · 2904 · 8` bytes (23 KB per control step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IpcConfig {
    /// Most workers alive at once (restart headroom is added on top).
    pub max_workers: usize,
    /// Number of conditions M (one controller service each).
    pub conditions: usize,
    /// Trajectories each worker may have queued at the learner before back-pressure applies.
    pub trajectory_buffer: usize,
    /// Trajectories a subscriber may hold borrowed at once. The learner copies each sample out
    /// and releases it before taking the next, so a few suffice whatever the iteration's size.
    pub trajectories_held: usize,
    /// How long (ms) a trajectory `send()` waits for a full learner queue before failing.
    pub send_timeout_ms: u64,
    /// Let iceoryx2 capture SIGINT/SIGTERM so waits return [`super::Wake::Stop`] (otherwise the
    /// signals keep their default action).
    pub handle_termination: bool,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            max_workers: 8,
            conditions: 8,
            trajectory_buffer: 32,
            trajectories_held: 4,
            send_timeout_ms: 5_000,
            handle_termination: true,
        }
    }
}

impl IpcConfig {
    /// Checks the ranges the message types and QoS can represent.
    pub fn validate(&self) -> Result<(), IpcError> {
        let bad = |msg: String| Err(IpcError::InvalidConfig(msg));
        if !(1..=MAX_WORKERS).contains(&self.max_workers) {
            return bad(format!(
                "max_workers {} not in 1..={MAX_WORKERS}",
                self.max_workers
            ));
        }
        if !(1..=MAX_CONDITIONS).contains(&self.conditions) {
            return bad(format!(
                "conditions {} not in 1..={MAX_CONDITIONS}",
                self.conditions
            ));
        }
        if self.trajectory_buffer == 0 {
            return bad("trajectory_buffer must be at least 1".into());
        }
        Ok(())
    }

    pub(crate) fn signal_mode(&self) -> SignalHandlingMode {
        if self.handle_termination {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        }
    }

    /// Nodes per service: every worker twice (a restarted one before its dead predecessor is
    /// cleaned), plus learner, supervisor, the host bridge of a multi-host run and spares.
    fn max_nodes(&self) -> usize {
        2 * self.max_workers + 6
    }

    pub(crate) fn trajectory_qos(&self) -> PubSubQos {
        PubSubQos {
            // Every worker twice (restarts), plus the hardware gateway, the host bridge (the
            // joined hosts' trajectories) and a spare.
            max_publishers: 2 * self.max_workers + 3,
            max_subscribers: 2,
            max_nodes: self.max_nodes(),
            buffer: self.trajectory_buffer,
            borrowed: self.trajectories_held.max(1),
            history: 0,
            // Experience must not be dropped silently: a full learner queue back-pressures.
            safe_overflow: false,
        }
    }

    pub(crate) fn status_qos(&self) -> PubSubQos {
        PubSubQos {
            max_publishers: 2 * self.max_workers,
            max_subscribers: 2,
            max_nodes: self.max_nodes(),
            buffer: 16,
            borrowed: 2,
            history: 0,
            safe_overflow: true,
        }
    }

    /// Worker → learner results that must all arrive: a queue deep enough for every run a
    /// worker can finish while the learner computes, however long that takes.
    pub(crate) fn results_qos(&self) -> PubSubQos {
        PubSubQos {
            buffer: 256,
            ..self.status_qos()
        }
    }

    /// Learner → workers "latest wins": a restarted worker gets the newest message at once.
    pub(crate) fn broadcast_qos(&self, buffer: usize, borrowed: usize) -> PubSubQos {
        PubSubQos {
            max_publishers: 2,
            // Every worker twice (a restarted one before its dead predecessor is cleaned), the
            // hardware gateway, the host bridge and a spare.
            max_subscribers: 2 * self.max_workers + 3,
            max_nodes: self.max_nodes(),
            buffer,
            borrowed,
            history: 1,
            safe_overflow: true,
        }
    }

    pub(crate) fn learner_events(&self) -> EventQos {
        EventQos {
            // Every worker twice, the host bridge and a spare.
            max_notifiers: 2 * self.max_workers + 2,
            max_listeners: 4,
            max_nodes: self.max_nodes(),
        }
    }

    pub(crate) fn workers_events(&self) -> EventQos {
        EventQos {
            max_notifiers: 4,
            max_listeners: 2 * self.max_workers + 3,
            max_nodes: self.max_nodes(),
        }
    }
}

/// QoS of a publish-subscribe service.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PubSubQos {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
    pub buffer: usize,
    pub borrowed: usize,
    pub history: usize,
    pub safe_overflow: bool,
}

impl PubSubQos {
    pub(crate) fn apply<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
        &self,
        builder: publish_subscribe::Builder<P, H, IpcService>,
    ) -> publish_subscribe::Builder<P, H, IpcService> {
        builder
            .max_publishers(self.max_publishers)
            .max_subscribers(self.max_subscribers)
            .max_nodes(self.max_nodes)
            .subscriber_max_buffer_size(self.buffer)
            .subscriber_max_borrowed_samples(self.borrowed)
            .history_size(self.history)
            .enable_safe_overflow(self.safe_overflow)
    }
}

/// QoS of an event service.
#[derive(Debug, Clone, Copy)]
pub(crate) struct EventQos {
    pub max_notifiers: usize,
    pub max_listeners: usize,
    pub max_nodes: usize,
}

/// Parses a service name.
pub(crate) fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|_| IpcError::InvalidName(name.to_owned()))
}

/// Opens or creates the event service `name`; listeners hear [`EVENT_NOTIFIER_DEAD`] when a
/// notifier's crashed node is cleaned up.
pub(crate) fn open_event(
    node: &IpcNode,
    name: &str,
    qos: EventQos,
) -> Result<EventFactory<IpcService>, IpcError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(qos.max_notifiers)
        .max_listeners(qos.max_listeners)
        .max_nodes(qos.max_nodes)
        .event_id_max_value(EVENT_ID_MAX)
        .notifier_dead_event(EVENT_NOTIFIER_DEAD)
        .open_or_create()
        .map_err(iox("opening event service"))
}

/// The iceoryx2 domain of one training run: a file prefix, the iceoryx2 [`Config`] using it,
/// and the [`IpcConfig`] that fixes the QoS.
#[derive(Debug, Clone)]
pub struct RunDomain {
    prefix: String,
    run_id: u64,
    ipc: IpcConfig,
    config: Config,
}

impl RunDomain {
    /// The domain of run `run_id`: prefix `tt4_<run id as 16 hex digits>_`.
    pub fn from_run_id(run_id: u64) -> Self {
        let mut domain = Self::from_prefix(&format!("tt4_{run_id:016x}_"))
            .expect("a hex run id always makes a valid prefix");
        domain.run_id = run_id;
        domain
    }

    /// A domain with an explicit prefix (ASCII letters, digits, `_`, `-`, `.`; at most 64
    /// bytes). Its run id is 0.
    pub fn from_prefix(prefix: &str) -> Result<Self, IpcError> {
        let allowed = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.');
        if prefix.is_empty() || prefix.len() > 64 || !prefix.chars().all(allowed) {
            return Err(IpcError::InvalidName(prefix.to_owned()));
        }
        let mut config = Config::default();
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|_| IpcError::InvalidName(prefix.to_owned()))?;
        Ok(Self {
            prefix: prefix.to_owned(),
            run_id: 0,
            ipc: IpcConfig::default(),
            config,
        })
    }

    /// The same domain, stamping `run_id` into every message header it sends.
    pub fn with_run_id(mut self, run_id: u64) -> Self {
        self.run_id = run_id;
        self
    }

    /// A fresh domain no other process or thread uses (for tests and benchmarks): the prefix
    /// combines `tag`, the process id, a per-process counter and the clock.
    pub fn isolated(tag: &str) -> Self {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let tag: String = tag
            .chars()
            .filter(char::is_ascii_alphanumeric)
            .take(16)
            .collect();
        let clock = super::now_unix_ns() % 1_000_000_000;
        let prefix = format!("tt4t_{tag}_{}_{n}_{clock}_", std::process::id());
        Self::from_prefix(&prefix).expect("isolated prefixes are valid")
    }

    /// Replaces the QoS sizes (validated).
    pub fn with_ipc_config(mut self, ipc: IpcConfig) -> Result<Self, IpcError> {
        ipc.validate()?;
        self.ipc = ipc;
        Ok(self)
    }

    /// The file prefix of every iceoryx2 resource of this domain.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The run id (0 for a domain built from a prefix).
    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    /// The QoS sizes.
    pub fn ipc(&self) -> &IpcConfig {
        &self.ipc
    }

    /// The iceoryx2 configuration (default settings with this domain's prefix).
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Creates a node named `name` in this domain. Creating a node also cleans up dead nodes of
    /// the domain (iceoryx2 default).
    pub fn create_node(&self, name: &str) -> Result<IpcNode, IpcError> {
        let node_name = NodeName::new(name).map_err(|_| IpcError::InvalidName(name.to_owned()))?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(self.ipc.signal_mode())
            .create::<IpcService>()
            .map_err(iox("creating node"))
    }

    /// Removes the resources of this domain's dead nodes; see [`super::clean_stale_nodes`].
    pub fn clean_stale_nodes(&self) -> usize {
        super::cleanup::clean_stale_nodes(&self.config)
    }

    /// Number of nodes of this domain whose process is gone but whose resources remain.
    pub fn dead_nodes(&self) -> usize {
        let mut dead = 0;
        let listed = Node::<IpcService>::list(&self.config, |state| {
            if matches!(state, NodeState::Dead(_)) {
                dead += 1;
            }
            CallbackProgression::Continue
        });
        if listed.is_ok() { dead } else { 0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_give_distinct_valid_prefixes() {
        let a = RunDomain::from_run_id(1);
        let b = RunDomain::from_run_id(2);
        assert_eq!(a.prefix(), "tt4_0000000000000001_");
        assert_ne!(a.prefix(), b.prefix());
        assert_eq!(a.config().global.prefix.as_bytes(), a.prefix().as_bytes());
        assert_eq!(b.run_id(), 2);
        assert_ne!(
            RunDomain::isolated("x").prefix(),
            RunDomain::isolated("x").prefix()
        );
    }

    #[test]
    fn bad_prefixes_and_configs_are_rejected() {
        for bad in ["", "a/b", "white space", &"p".repeat(65)] {
            assert!(RunDomain::from_prefix(bad).is_err(), "{bad:?}");
        }
        let d = RunDomain::isolated("cfg");
        let too_many = IpcConfig {
            max_workers: MAX_WORKERS + 1,
            ..IpcConfig::default()
        };
        assert!(d.clone().with_ipc_config(too_many).is_err());
        let none = IpcConfig {
            conditions: 0,
            ..IpcConfig::default()
        };
        assert!(d.with_ipc_config(none).is_err());
    }

    #[test]
    fn ipc_config_reads_partial_toml_style_json() {
        let cfg: IpcConfig = serde_json::from_str(r#"{"max_workers": 3}"#).unwrap();
        assert_eq!(cfg.max_workers, 3);
        assert_eq!(cfg.conditions, IpcConfig::default().conditions);
        assert!(serde_json::from_str::<IpcConfig>(r#"{"workers": 3}"#).is_err());
    }
}
