//! Waiting without busy polling: an [`EventWaiter`] blocks on the event listeners of several
//! receiving endpoints at once (an iceoryx2 WaitSet over their sockets) with a timeout, and
//! reports which fired, whether a peer died, or that SIGINT/SIGTERM asked the process to stop.

use super::{EVENT_NOTIFIER_DEAD, IpcError, IpcNode, IpcService, RunDomain, iox};
use iceoryx2::node::NodeWaitFailure;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, WaitSet, WaitSetBuilder, WaitSetGuard};
use iceoryx2::waitset::WaitSetRunResult;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A receiving endpoint whose event listener can wake a waiting process.
pub trait Wakeable {
    /// The listener the senders of this channel notify.
    fn listener(&self) -> &Listener<IpcService>;
}

/// Longest uninterrupted sleep inside [`EventWaiter::wait`] before it re-checks for SIGTERM.
pub const STOP_CHECK_INTERVAL: Duration = Duration::from_millis(100);

/// Largest number of sources one [`EventWaiter::wait`] call accepts.
pub const MAX_WAIT_SOURCES: usize = 16;

/// Which sources fired during one wait (bit i = `sources[i]`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WakeSet {
    fired: u32,
    peer_died: u32,
}

impl WakeSet {
    /// `sources[index]` received a notification.
    pub fn fired(&self, index: usize) -> bool {
        self.fired >> index & 1 == 1
    }

    /// A notifier of `sources[index]` belonged to a node that died and was cleaned up.
    pub fn peer_died(&self, index: usize) -> bool {
        self.peer_died >> index & 1 == 1
    }

    /// Any source reported a dead peer.
    pub fn any_peer_died(&self) -> bool {
        self.peer_died != 0
    }
}

/// Why [`EventWaiter::wait`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// At least one source fired; its pending notifications have been consumed.
    Events(WakeSet),
    /// The timeout passed without notifications.
    TimedOut,
    /// SIGINT or SIGTERM was received: stop cleanly.
    Stop,
}

/// Blocks on several [`Wakeable`] endpoints at once.
#[derive(Debug)]
pub struct EventWaiter {
    waitset: WaitSet<IpcService>,
}

impl EventWaiter {
    /// A waiter honouring the domain's signal handling ([`super::IpcConfig::handle_termination`]).
    pub fn new(domain: &RunDomain) -> Result<Self, IpcError> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(domain.ipc().signal_mode())
            .create::<IpcService>()
            .map_err(iox("creating wait set"))?;
        Ok(Self { waitset })
    }

    /// Waits until one of `sources` is notified, `timeout` passes (`Duration::MAX`: forever)
    /// or a termination signal arrives. Notifications already pending return at once, so a
    /// sample sent between the caller's last `receive()` and this call is never missed.
    ///
    /// A signal only interrupts the thread the kernel delivers it to, which in a process with
    /// other threads (rayon) is often not this one; so the wait is cut into slices of
    /// [`STOP_CHECK_INTERVAL`] and the captured signal is checked between them.
    pub fn wait(&self, sources: &[&dyn Wakeable], timeout: Duration) -> Result<Wake, IpcError> {
        super::check_at_most("wait sources", sources.len(), MAX_WAIT_SOURCES)?;
        let mut guards: [Option<WaitSetGuard<'_, '_, IpcService>>; MAX_WAIT_SOURCES] =
            std::array::from_fn(|_| None);
        for (guard, source) in guards.iter_mut().zip(sources) {
            let attached = self.waitset.attach_notification(source.listener());
            *guard = Some(attached.map_err(iox("attaching listener to wait set"))?);
        }
        let deadline = Instant::now().checked_add(timeout);
        let mut fired = 0u32;
        loop {
            if STOP_REQUESTED.load(Ordering::Relaxed) {
                return Ok(Wake::Stop);
            }
            let remaining = deadline.map_or(Duration::MAX, |d| {
                d.saturating_duration_since(Instant::now())
            });
            let result = self.waitset.wait_and_process_once_with_timeout(
                |id| {
                    for (i, guard) in guards.iter().enumerate() {
                        if guard.as_ref().is_some_and(|g| id.has_event_from(g)) {
                            fired |= 1 << i;
                        }
                    }
                    CallbackProgression::Continue
                },
                remaining.min(STOP_CHECK_INTERVAL),
            );
            match result.map_err(iox("waiting on wait set"))? {
                WaitSetRunResult::TerminationRequest => {
                    STOP_REQUESTED.store(true, Ordering::Relaxed);
                    return Ok(Wake::Stop);
                }
                // EINTR: if it was SIGINT/SIGTERM, the next slice's check reports it.
                WaitSetRunResult::Interrupt => continue,
                WaitSetRunResult::StopRequest | WaitSetRunResult::AllEventsHandled => {}
            }
            if fired != 0 {
                break;
            }
            if remaining <= STOP_CHECK_INTERVAL {
                return Ok(Wake::TimedOut);
            }
        }
        drop(guards);
        let mut set = WakeSet {
            fired,
            peer_died: 0,
        };
        for (i, source) in sources.iter().enumerate() {
            if set.fired(i) && drain(source.listener())? {
                set.peer_died |= 1 << i;
            }
        }
        Ok(Wake::Events(set))
    }
}

/// Consumes all pending notifications of `listener`; true if one announced a dead notifier.
pub(crate) fn drain(listener: &Listener<IpcService>) -> Result<bool, IpcError> {
    let mut died = false;
    listener
        .try_wait(|activation| died |= activation.id == EVENT_NOTIFIER_DEAD)
        .map_err(iox("draining listener"))?;
    Ok(died)
}

/// Calls `poll` until it yields a value or `timeout` passes, sleeping on `listener` in between.
/// `poll` runs first, so data that is already there is returned without waiting. Signals are
/// not observed here: a process that must stop on SIGTERM waits with [`EventWaiter`].
pub(crate) fn receive_within<T>(
    listener: &Listener<IpcService>,
    timeout: Duration,
    mut poll: impl FnMut() -> Result<Option<T>, IpcError>,
) -> Result<Option<T>, IpcError> {
    let deadline = Instant::now().checked_add(timeout);
    loop {
        if let Some(value) = poll()? {
            return Ok(Some(value));
        }
        let remaining = match deadline {
            Some(d) => d.saturating_duration_since(Instant::now()),
            None => Duration::MAX,
        };
        if remaining.is_zero() {
            return Ok(None);
        }
        // Wakes on any notification; a stale one only costs another poll.
        if remaining == Duration::MAX {
            listener.blocking_wait(|_| {})
        } else {
            listener.timed_wait(|_| {}, remaining)
        }
        .map_err(iox("waiting on listener"))?;
    }
}

/// Set once a captured SIGINT/SIGTERM has been seen. iceoryx2 hands each captured signal to
/// only the first check that asks, so the answer is remembered here for every later check.
static STOP_REQUESTED: AtomicBool = AtomicBool::new(false);

/// True once SIGINT/SIGTERM has been captured for a node with termination handling, and from
/// then on. Workers in long compute loops call this between rollouts, since iceoryx2 swallows
/// SIGTERM once its capture is installed (on the first check or wait).
pub fn termination_requested(node: &IpcNode) -> bool {
    if STOP_REQUESTED.load(Ordering::Relaxed) {
        return true;
    }
    let requested = matches!(
        node.wait(Duration::ZERO),
        Err(NodeWaitFailure::TerminationRequest)
    );
    if requested {
        STOP_REQUESTED.store(true, Ordering::Relaxed);
    }
    requested
}
