//! Releasing a run's iceoryx2 resources: the stale ones of dead nodes, the per-prefix node
//! counter once no node is left, and the files a node killed while being created leaves, which
//! iceoryx2's own cleanup does not find.

use super::{IpcService, RunDomain};
use iceoryx2::config::Config;
use iceoryx2::node::NodeState;
use iceoryx2::prelude::{CallbackProgression, FilePath, Node, SemanticString};

impl RunDomain {
    /// Removes the 16-byte node counter iceoryx2 leaves per prefix in shared memory after the
    /// last node is gone (finished tests and benchmarks). Removes nothing and returns false
    /// while any node of the domain, alive or dead, is listed.
    ///
    /// # Safety
    ///
    /// No process may create a node in this domain concurrently (true for [`Self::isolated`]
    /// domains once their users have finished).
    pub unsafe fn remove_node_counter(&self) -> bool {
        let mut nodes = 0;
        let listed = Node::<IpcService>::list(self.config(), |_| {
            nodes += 1;
            CallbackProgression::Continue
        });
        if listed.is_err() || nodes > 0 {
            return false;
        }
        // SAFETY: no node exists and the caller rules out concurrent creation.
        unsafe { iceoryx2::testing::remove_global_mgmt_segment::<IpcService>(self.config()) }
            .unwrap_or(false)
    }
}

impl RunDomain {
    /// Makes this domain's iceoryx2 configuration the process's global one, and says whether
    /// it now is (the first configuration a process reads or sets stays: call this before any
    /// other iceoryx2 use).
    ///
    /// Why: iceoryx2 cleans a dead node whose details it cannot read (one killed while it was
    /// being created) with the *global* configuration, whose default prefix never finds it, so
    /// [`clean_stale_nodes`] would leave that node's files behind for good.
    pub fn make_process_global(&self) -> bool {
        let is_global = || Config::global_config().global.prefix == self.config().global.prefix;
        let Ok(text) = toml::to_string(self.config()) else {
            return false;
        };
        // iceoryx2 sets its global configuration up from a file only.
        let path = std::env::temp_dir().join(format!(
            "{}iceoryx2-{}.toml",
            self.prefix(),
            std::process::id()
        ));
        if std::fs::write(&path, text).is_err() {
            return false;
        }
        let set = FilePath::new(path.as_os_str().as_encoded_bytes())
            .ok()
            .and_then(|file| Config::setup_global_config_from_file(&file).ok())
            .is_some();
        let _ = std::fs::remove_file(&path);
        set && is_global()
    }

    /// Deletes every file of this domain that iceoryx2's own cleanup left (a node killed while
    /// it was being created can leave a tag or monitor that no cleanup removes), and the node
    /// directories that held only such files. Does nothing while a node of the domain is alive.
    /// Returns how many files were removed.
    ///
    /// # Safety
    ///
    /// As [`Self::remove_node_counter`]: no process may create a node in this domain meanwhile.
    pub unsafe fn remove_leftover_files(&self) -> usize {
        let mut alive = 0;
        let listed = Node::<IpcService>::list(self.config(), |state| {
            if matches!(state, NodeState::Alive(_)) {
                alive += 1;
            }
            CallbackProgression::Continue
        });
        if listed.is_err() || alive > 0 {
            return 0;
        }
        use std::os::unix::ffi::OsStrExt;
        let root = self.config().global.root_path();
        let root = std::path::Path::new(std::ffi::OsStr::from_bytes(root.as_bytes()));
        // Shared memory objects live in /dev/shm on Linux; the rest under iceoryx2's root.
        let mut removed =
            remove_files_with_prefix(std::path::Path::new("/dev/shm"), self.prefix(), 0);
        removed += remove_files_with_prefix(root, self.prefix(), 0);
        removed
    }
}

/// Removes the regular files under `dir` whose name starts with `prefix` (the domain's prefix
/// holds its unique run id, so no other run's file matches), and below `depth` 1 the directories
/// this leaves empty (a node's own directory, named by its id).
fn remove_files_with_prefix(dir: &std::path::Path, prefix: &str, depth: usize) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let Ok(kind) = entry.file_type() else {
            continue;
        };
        let path = entry.path();
        if kind.is_dir() {
            let here = remove_files_with_prefix(&path, prefix, depth + 1);
            // Fails, as it should, unless the directory is empty now.
            if here > 0 && depth >= 1 {
                let _ = std::fs::remove_dir(&path);
            }
            removed += here;
        } else if entry
            .file_name()
            .as_encoded_bytes()
            .starts_with(prefix.as_bytes())
            && std::fs::remove_file(&path).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// Removes the stale resources (shared memory, node files, port registrations) of every dead
/// node in the domain of `config` and returns how many nodes were cleaned. Nodes another
/// process is cleaning, or that cannot be accessed, are skipped; if the node list cannot be
/// read, nothing is cleaned and 0 is returned.
pub fn clean_stale_nodes(config: &Config) -> usize {
    let mut cleaned = 0;
    let _ = Node::<IpcService>::list(config, |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    });
    cleaned
}
