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
use std::time::{Duration, Instant};
use tt4_shared::run::RunDir;

/// How long a refused `up` waits for the holder's pid: a holder writes it just after it locks,
/// so two `up` started at the same instant may find the file still empty (or naming an earlier,
/// dead holder).
const HOLDER_PID_WAIT: Duration = Duration::from_secs(2);

/// The pid the lock file names and whether that process lives: waits up to [`HOLDER_PID_WAIT`]
/// for a live one, then takes what is there.
fn holder_pid(file: &mut File) -> Option<(u32, bool)> {
    let deadline = Instant::now() + HOLDER_PID_WAIT;
    loop {
        let mut text = String::new();
        let pid = file
            .rewind()
            .and_then(|()| file.read_to_string(&mut text))
            .ok()
            .and_then(|_| text.trim().parse::<u32>().ok());
        let alive = pid.is_some_and(is_alive);
        if alive || Instant::now() >= deadline {
            return pid.map(|p| (p, alive));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn is_alive(pid: u32) -> bool {
    let Ok(pid) = i32::try_from(pid) else {
        return false;
    };
    // SAFETY: kill(2) with signal 0 sends nothing; it only asks whether the process exists.
    pid > 0
        && (unsafe { libc::kill(pid, 0) } == 0
            || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM))
}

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
            let holder = match holder_pid(&mut file) {
                Some((pid, true)) => format!(" (supervisor pid {pid})"),
                Some((pid, false)) => format!(
                    " (supervisor pid {pid}, which has exited: a process it started still runs)"
                ),
                None => String::new(),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Locks `run`'s lock file as a holder does before it has written its pid.
    fn lock_without_pid(run: &RunDir) -> File {
        let file = File::options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(run.lock())
            .unwrap();
        // SAFETY: flock(2) on a descriptor this test owns.
        assert_eq!(
            unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) },
            0
        );
        file
    }

    #[test]
    fn a_refusal_names_a_holder_that_locked_an_instant_before_it() {
        let tmp = tempfile::tempdir().unwrap();
        let run = RunDir::new(tmp.path());
        let mut holder = lock_without_pid(&run);
        let writer = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(200));
            write!(holder, "{}", std::process::id()).unwrap();
            holder
        });
        let why = RunLock::acquire(&run).err().expect("refused").to_string();
        let _holder = writer.join().unwrap();
        let pid = format!("supervisor pid {})", std::process::id());
        assert!(why.contains(&pid), "{why}");
    }

    #[test]
    fn a_lock_held_by_what_a_dead_supervisor_started_says_so() {
        let tmp = tempfile::tempdir().unwrap();
        let run = RunDir::new(tmp.path());
        let mut holder = lock_without_pid(&run);
        // Above the kernel's largest pid (2^22): no such process.
        write!(holder, "99999999").unwrap();
        let t0 = Instant::now();
        let why = RunLock::acquire(&run).err().expect("refused").to_string();
        assert!(
            why.contains("supervisor pid 99999999, which has exited"),
            "{why}"
        );
        assert!(t0.elapsed() < HOLDER_PID_WAIT + Duration::from_secs(1));
    }
}
