//! How a process started by the supervisor (`up`) notices that the supervisor is gone.
//!
//! The supervisor passes its pid down in [`SUPERVISOR_PID_ENV`]. On Linux each child also gets a
//! parent-death signal, but that fires when the *thread* that spawned it exits and is lost on
//! other systems, so the children's loops poll [`supervisor_gone`] as a second line of defence:
//! an orphan stops, releases its shared memory and exits instead of running on under PID 1.

use std::sync::OnceLock;

/// The environment variable holding the supervisor's pid in every child it starts.
pub const SUPERVISOR_PID_ENV: &str = "TT4_SUPERVISOR_PID";

/// The pid of the supervisor that started this process, if one did.
pub fn supervisor_pid() -> Option<u32> {
    static PID: OnceLock<Option<u32>> = OnceLock::new();
    *PID.get_or_init(|| std::env::var(SUPERVISOR_PID_ENV).ok()?.parse().ok())
}

/// True if a supervisor started this process and is no longer its parent (it died and the
/// process was re-parented). Cheap: one `getppid`.
pub fn supervisor_gone() -> bool {
    supervisor_pid().is_some_and(|pid| std::os::unix::process::parent_id() != pid)
}
