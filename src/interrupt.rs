//! Ctrl-C and SIGTERM in the commands that supervise a run (`up`, `join`): one handler for the
//! whole command, installed before anything starts.
//!
//! While a [`crate::supervisor::Supervisor`] runs children, the first signal is its event: it
//! stops them, the run's shared memory is released, and the command fails. In every other phase
//! (setting up, the final evaluation) nothing is running that needs stopping, and the command
//! exits at once, non-zero, saying what it was doing. A second signal always exits at once: a
//! child still alive then gets SIGTERM from the kernel as the supervisor goes (its parent-death
//! signal), stops and removes its own shared memory.

use crate::supervisor::Event;
use anyhow::{Result, anyhow};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc::Sender;
use std::sync::{Mutex, MutexGuard, OnceLock};

/// Exit status of a command stopped by a signal outside the supervisor (128 + SIGINT, as a shell
/// reports one).
pub const EXIT_INTERRUPTED: i32 = 130;

static SIGNALS: AtomicU32 = AtomicU32::new(0);
static INSTALLED: OnceLock<Result<(), String>> = OnceLock::new();

/// Where the first signal goes, and what the command is doing (said when it exits at once).
struct Route {
    supervisor: Option<Sender<Event>>,
    phase: String,
}

static ROUTE: Mutex<Route> = Mutex::new(Route {
    supervisor: None,
    phase: String::new(),
});

fn route() -> MutexGuard<'static, Route> {
    ROUTE.lock().unwrap_or_else(|e| e.into_inner())
}

/// Installs the handler (once per process; later calls return the first outcome).
pub fn install() -> Result<()> {
    INSTALLED
        .get_or_init(|| ctrlc::set_handler(on_signal).map_err(|e| e.to_string()))
        .clone()
        .map_err(|e| anyhow!("installing the Ctrl-C/SIGTERM handler: {e}"))
}

fn on_signal() {
    let n = SIGNALS.fetch_add(1, Ordering::SeqCst) + 1;
    let route = route();
    if n == 1
        && let Some(tx) = &route.supervisor
        && tx.send(Event::Signal).is_ok()
    {
        return;
    }
    let what = if n == 1 {
        "interrupted"
    } else {
        "interrupted again: stopping at once"
    };
    match route.phase.as_str() {
        "" => eprintln!("{what}"),
        phase => eprintln!("{what} {phase}"),
    }
    std::process::exit(EXIT_INTERRUPTED);
}

/// From now on the first signal is `tx`'s [`Event::Signal`] (the supervisor stops its children).
pub fn to_supervisor(tx: Sender<Event>) -> Result<()> {
    install()?;
    route().supervisor = Some(tx);
    Ok(())
}

/// The supervisor is gone: a signal exits at once.
pub fn from_supervisor() {
    route().supervisor = None;
}

/// What the command is doing, said if a signal stops it at once, e.g. "during the final
/// evaluation; …".
pub fn set_phase(phase: impl Into<String>) {
    route().phase = phase.into();
}

/// Whether a signal has arrived.
pub fn requested() -> bool {
    SIGNALS.load(Ordering::SeqCst) > 0
}
