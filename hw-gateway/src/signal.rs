//! When to stop: a flag other threads (and tests) can raise, and Ctrl-C / SIGTERM.
//!
//! Signals are caught through iceoryx2's handler, which every cluster process already uses, via a
//! process-local node (no shared memory, no files). iceoryx2 hands each signal out once, so one
//! [`StopSignal`] per process should own the termination check; it remembers what it saw.

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder, NodeWaitFailure};
use iceoryx2::prelude::SignalHandlingMode;
use iceoryx2::service::local;
use std::cell::Cell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Stop conditions of one loop.
pub struct StopSignal {
    flag: Arc<AtomicBool>,
    termination: Option<Node<local::Service>>,
    seen: Cell<bool>,
}

impl StopSignal {
    /// Stops only when the returned flag is raised (tests, threads).
    pub fn manual() -> (Self, Arc<AtomicBool>) {
        let flag = Arc::new(AtomicBool::new(false));
        let stop = Self {
            flag: flag.clone(),
            termination: None,
            seen: Cell::new(false),
        };
        (stop, flag)
    }

    /// Also stops on SIGINT (Ctrl-C) or SIGTERM, caught from now on.
    pub fn with_termination() -> Result<(Self, Arc<AtomicBool>), String> {
        // An explicit default config: the global one would be searched for on disk (and its
        // absence logged) for a node that never touches the file system.
        let node = NodeBuilder::new()
            .config(&Config::default())
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<local::Service>()
            .map_err(|e| format!("creating the signal-handling node: {e:?}"))?;
        let (mut stop, flag) = Self::manual();
        stop.termination = Some(node);
        // The handler is installed on the first check: install it before the loop starts.
        stop.requested();
        Ok((stop, flag))
    }

    /// True once the flag was raised or a termination signal arrived.
    pub fn requested(&self) -> bool {
        if self.seen.get() || self.flag.load(Ordering::Relaxed) {
            self.seen.set(true);
            return true;
        }
        if let Some(node) = &self.termination
            && matches!(
                node.wait(Duration::ZERO),
                Err(NodeWaitFailure::TerminationRequest | NodeWaitFailure::Interrupt)
            )
        {
            self.seen.set(true);
        }
        self.seen.get()
    }
}
