//! The run directory's lock: one supervisor per run directory at a time, since every process of
//! a run shares its iceoryx2 prefix (two `up --resume D` at once would collide in shared memory).
//!
//! An advisory `flock(2)` on `RUN_DIR/lock`, which also holds the supervisor's pid for the
//! refusal message. The lock belongs to the open file description, and the supervisor's children
//! inherit the descriptor ([`RunLock::inherit_in_child`]): the run stays locked until the last
//! process of it is gone, so a new `up --resume` never meets orphans still using the prefix.

use anyhow::{Context, Result, bail};
use std::fs::File;
use std::io::{Read, Seek, Write};
use std::os::fd::{AsRawFd, RawFd};
use tt4_shared::run::RunDir;

/// Held for the lifetime of the supervisor; released by the kernel when the last process
/// holding the descriptor exits, however it exits.
pub struct RunLock {
    file: File,
}

impl RunLock {
    /// Locks `run_dir` (creating `lock` in it) without waiting; fails naming the directory and
    /// the pid recorded by the holder if another supervisor holds it.
    pub fn acquire(run_dir: &RunDir) -> Result<Self> {
        let path = run_dir.lock();
        // No truncation before the lock is ours: the holder's pid must survive a refused attempt.
        let mut file = File::options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("{}: cannot open the run lock", path.display()))?;
        // SAFETY: flock(2) on a descriptor this function owns.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let err = std::io::Error::last_os_error();
            if err.raw_os_error() != Some(libc::EWOULDBLOCK) {
                return Err(err).with_context(|| format!("{}: cannot lock", path.display()));
            }
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            let holder = match holder.trim() {
                "" => String::new(),
                pid => format!(" (supervisor pid {pid}, or a process it started)"),
            };
            bail!(
                "{}: the run is in use by another tt4-cluster up{holder}; wait for it to end",
                run_dir.path().display()
            );
        }
        file.set_len(0)?;
        file.rewind()?;
        write!(file, "{}", std::process::id())?;
        file.sync_data()?;
        Ok(Self { file })
    }

    /// The raw descriptor, for [`Self::inherit_in_child`].
    pub fn fd(&self) -> RawFd {
        self.file.as_raw_fd()
    }

    /// Clears close-on-exec on `fd` so the child about to exec keeps the lock alive.
    ///
    /// # Safety
    ///
    /// Only for a `pre_exec` hook: runs in the forked child, where it only calls fcntl(2)
    /// (async-signal-safe) and allocates nothing.
    pub unsafe fn inherit_in_child(fd: RawFd) -> std::io::Result<()> {
        // SAFETY: fcntl(2) on a descriptor the child inherited from the fork.
        if unsafe { libc::fcntl(fd, libc::F_SETFD, 0) } == -1 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(())
    }
}
