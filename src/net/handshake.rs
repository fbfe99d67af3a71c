//! The join handshake: before a host takes part, it sends a [`JoinRequest`] (its binary's
//! version, byte order, worker count, and the run id and configuration hash it expects) to the
//! run's host, which answers [`JoinReply::Accepted`] with the run's manifest and the worker ids
//! the joined host gets, or [`JoinReply::Refused`] saying why. Both sides log the refusal.
//!
//! The configuration hash is the SHA-256 of the resolved training configuration as JSON (first
//! 16 hex digits): `up --listen` prints it, and `join --config-hash` pins it, so a host started
//! for another experiment cannot feed this one.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tt4_shared::assignment::Roster;
use tt4_shared::config::TrainConfig;
use tt4_shared::ipc::names::MAX_WORKERS;
use tt4_shared::run::RunManifest;

/// What a host must run to join: this package's version and the message layout.
pub fn binary_version() -> String {
    format!(
        "tt4-cluster {} (wire {})",
        env!("CARGO_PKG_VERSION"),
        super::wire::WIRE_VERSION
    )
}

fn endian() -> String {
    if cfg!(target_endian = "little") {
        "little".into()
    } else {
        "big".into()
    }
}

/// The identity of a training configuration.
pub fn config_hash(config: &TrainConfig) -> String {
    let json = serde_json::to_vec(config).expect("a configuration always serialises");
    Sha256::digest(&json)[..8]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// What a joining host says of itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JoinRequest {
    pub version: String,
    pub endian: String,
    /// A name for the logs (the host name).
    pub host: String,
    /// Worker processes it will run.
    pub workers: usize,
    /// The run it means to join, if pinned.
    pub run_id: Option<u64>,
    /// The configuration it means to train, if pinned.
    pub config_hash: Option<String>,
}

impl JoinRequest {
    /// A request from this binary.
    pub fn new(host: String, workers: usize, run_id: Option<u64>, hash: Option<String>) -> Self {
        Self {
            version: binary_version(),
            endian: endian(),
            host,
            workers,
            run_id,
            config_hash: hash,
        }
    }
}

/// The run's answer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum JoinReply {
    Accepted {
        host_id: u32,
        /// The run's manifest with this host's worker count and first worker id.
        manifest: Box<RunManifest>,
        config_hash: String,
    },
    Refused {
        reason: String,
    },
}

/// Checks a request against the run; `Err` is the reason for refusing it.
pub fn check(request: &JoinRequest, run: &RunManifest) -> Result<(), String> {
    let ours = binary_version();
    if request.version != ours {
        return Err(format!(
            "binary version {:?} differs from the run's {ours:?}: run the same build on every host",
            request.version
        ));
    }
    if request.endian != endian() {
        return Err(format!(
            "byte order {} differs from the run's",
            request.endian
        ));
    }
    if let Some(id) = request.run_id
        && id != run.run_id
    {
        // In hex, as `up` prints it for `join --run-id`.
        return Err(format!(
            "run id {id:016x} asked for, but this is run {:016x}",
            run.run_id
        ));
    }
    let hash = config_hash(&run.config);
    if let Some(h) = &request.config_hash
        && *h != hash
    {
        return Err(format!(
            "configuration hash {h} asked for, but the run trains {hash}: start the join with the \
             run's --config-hash {hash}"
        ));
    }
    if request.workers == 0 {
        return Err("a joining host must bring at least one worker".into());
    }
    Ok(())
}

/// The first `count` consecutive free worker ids (below 64) outside `taken`, searched from
/// `from` on and then from 0: dealing ids round the range keeps a lost host's ids out of use
/// until the others have had their turn, so a host that comes back at once gets new ids and
/// the learner sees its old workers as gone, whenever it next looks.
pub fn free_ids(taken: Roster, count: usize, from: usize) -> Option<usize> {
    let last = MAX_WORKERS.checked_sub(count)?;
    (from.min(last + 1)..=last)
        .chain(0..from.min(last + 1))
        .find(|&first| Roster::range(first, count).0 & taken.0 == 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run() -> RunManifest {
        RunManifest {
            run_id: 42,
            ipc_prefix: "tt4_x_".into(),
            workers: 1,
            first_worker_id: 0,
            config: TrainConfig::default(),
        }
    }

    fn request() -> JoinRequest {
        JoinRequest::new("b".into(), 2, Some(42), Some(config_hash(&run().config)))
    }

    #[test]
    fn a_matching_host_is_admitted_and_each_mismatch_is_named() {
        assert_eq!(check(&request(), &run()), Ok(()));
        let unpinned = JoinRequest::new("b".into(), 2, None, None);
        assert_eq!(check(&unpinned, &run()), Ok(()));
        type Spoil = fn(&mut JoinRequest);
        let cases: [(Spoil, &str); 4] = [
            (
                |r| r.version = "tt4-cluster 0.0.9 (wire 1)".into(),
                "binary version",
            ),
            (
                |r| r.run_id = Some(0xab),
                "run id 00000000000000ab asked for, but this is run 000000000000002a",
            ),
            (
                |r| r.config_hash = Some("00ff".into()),
                "configuration hash 00ff",
            ),
            (|r| r.workers = 0, "at least one worker"),
        ];
        for (spoil, words) in cases {
            let mut r = request();
            spoil(&mut r);
            let why = check(&r, &run()).unwrap_err();
            assert!(why.contains(words), "{why}");
        }
    }

    #[test]
    fn the_hash_follows_the_configuration() {
        let mut other = TrainConfig::default();
        other.seed += 1;
        assert_ne!(config_hash(&other), config_hash(&TrainConfig::default()));
        assert_eq!(config_hash(&TrainConfig::default()).len(), 16);
    }

    #[test]
    fn worker_ids_are_dealt_round_the_range() {
        assert_eq!(free_ids(Roster::range(0, 1), 2, 0), Some(1));
        assert_eq!(free_ids(Roster(0b1011), 2, 0), Some(4));
        assert_eq!(free_ids(Roster::range(0, 63), 2, 0), None);
        assert_eq!(free_ids(Roster::range(0, 62), 2, 0), Some(62));
        // Round the range: ids 1-2 were just freed, the next host gets 3-4 ...
        assert_eq!(free_ids(Roster::range(0, 1), 2, 3), Some(3));
        // ... and the search wraps to the freed ids once the top is taken.
        let top = Roster::range(0, 1).union(Roster::range(3, 61));
        assert_eq!(free_ids(top, 2, 62), Some(1));
        assert_eq!(free_ids(Roster::range(0, 1), 2, 64), Some(1));
    }
}
