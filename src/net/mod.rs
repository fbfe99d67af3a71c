//! Past one host: workers on other machines take part in a run over Eclipse Zenoh, while the
//! processes of each host keep talking over iceoryx2 shared memory.
//!
//! ```text
//!  host A (up --listen tcp/0.0.0.0:7447)            host B (join tcp/A:7447 --workers 2)
//!  learner ─┐ iceoryx2                                      iceoryx2 ┌─ worker 1
//!  worker 0 ┼──────── bridge (hub) ══ Zenoh/TCP ══ bridge (join) ────┼─ worker 2
//! ```
//!
//! One bridge per host moves the messages that must cross: commands, the policy and the local
//! controllers out of host A, trajectories into it, each crossing once per host. On each side the
//! bridge is an ordinary iceoryx2 participant: on host A it subscribes like a worker and
//! publishes trajectories like one; on host B it publishes commands, policies and controllers like
//! the learner. So workers, learner and their tests are the same code on one host or many.
//!
//! Modules: [`wire`] (the bytes of each message), [`handshake`] (admission: version, run id,
//! configuration hash, worker ids), [`hub`] (the bridge of the run's host: admission,
//! membership, relaying), [`join`] (`tt4-cluster join`: a host's bridge and its supervised
//! workers), [`mod@bench`] (`tt4-cluster bench net`).
//!
//! Why a bridge of our own on the `zenoh` crate rather than iceoryx2's own Zenoh tunnel
//! (`iceoryx2-tunnel-zenoh`, paired with iceoryx2 0.8; in 0.10 the prototype
//! `iceoryx2-link-tunnel`): a transparent tunnel mirrors services, but a run needs to know
//! *which* hosts take part (to deal samples to their workers and deal them again when a host is
//! lost), to refuse a host of another build or configuration, and to send each message to each
//! host once; all three live in the bridge. docs/scale-out.md gives the measurements.

pub mod bench;
pub mod handshake;
pub mod hub;
pub mod join;
pub mod wire;

use anyhow::{Context, Result};
use std::path::Path;

/// Zenoh key of the join handshake (one run per listening endpoint).
pub const JOIN_KEY: &str = "tt4/join";

/// The Zenoh keys of run `run_id`.
#[derive(Clone, Debug)]
pub struct Keys(String);

impl Keys {
    pub fn new(run_id: u64) -> Self {
        Self(format!("tt4/{run_id:016x}"))
    }
    pub fn command(&self) -> String {
        format!("{}/command", self.0)
    }
    pub fn policy(&self) -> String {
        format!("{}/policy", self.0)
    }
    pub fn controller(&self, m: usize) -> String {
        format!("{}/controller/{m}", self.0)
    }
    pub fn controllers(&self) -> String {
        format!("{}/controller/*", self.0)
    }
    /// Trajectories from joined host `host`.
    pub fn trajectory(&self, host: u32) -> String {
        format!("{}/trajectory/{host}", self.0)
    }
    pub fn trajectories(&self) -> String {
        format!("{}/trajectory/*", self.0)
    }
    /// Liveliness token of joined host `host`.
    pub fn host(&self, host: u32) -> String {
        format!("{}/host/{host}", self.0)
    }
    pub fn hosts(&self) -> String {
        format!("{}/host/*", self.0)
    }
    /// Liveliness token of the run's host.
    pub fn hub(&self) -> String {
        format!("{}/hub", self.0)
    }
}

/// How a host's Zenoh session is set up: which side of the link it is and the link's key.
pub enum Link<'a> {
    /// The run's host: listens on `endpoint` (e.g. `tcp/0.0.0.0:7447`).
    Listen(&'a str),
    /// A joining host: connects to `endpoint`.
    Connect(&'a str),
}

/// A Zenoh session that talks only to the endpoints given: no multicast scouting, so nothing is
/// announced on the LAN. With `key` (a file made by `tt4-cluster keygen`), the
/// transport is authenticated (Zenoh user/password, the password derived from the key; the
/// listening side keeps its credentials file in `secrets_dir`, mode 600).
pub fn open_session(
    link: Link<'_>,
    key: Option<&Path>,
    secrets_dir: &Path,
) -> Result<zenoh::Session> {
    use zenoh::Wait;
    let (mode, endpoints, endpoint) = match link {
        Link::Listen(e) => ("peer", "listen", e),
        Link::Connect(e) => ("client", "connect", e),
    };
    let mut config = serde_json::json!({
        "mode": mode,
        "scouting": { "multicast": { "enabled": false } },
    });
    config[endpoints] = serde_json::json!({ "endpoints": [endpoint] });
    if endpoints == "connect" {
        // A joining host that cannot reach the run's host fails at once, saying so.
        config["connect"]["timeout_ms"] = 5_000.into();
        config["connect"]["exit_on_failure"] = true.into();
    }
    if let Some(path) = key {
        let keys = tt4_hw_gateway::auth::load_keys(path)?;
        let password = keys[0].to_hex();
        let mut usrpwd = serde_json::json!({ "user": "tt4", "password": password });
        if matches!(link, Link::Listen(_)) {
            std::fs::create_dir_all(secrets_dir)?;
            let file = secrets_dir.join("zenoh-users");
            write_private(&file, format!("tt4:{password}\n").as_bytes())?;
            usrpwd["dictionary_file"] = file.display().to_string().into();
        }
        config["transport"] = serde_json::json!({ "auth": { "usrpwd": usrpwd } });
    }
    let config = zenoh::Config::from_json5(&config.to_string())
        .map_err(|e| anyhow::anyhow!("{endpoint}: Zenoh configuration: {e}"))?;
    let hint = match (&link, key) {
        (Link::Listen(_), _) => "",
        (Link::Connect(_), None) => {
            " (is `up --listen` running there, and does it ask for no --link-key?)"
        }
        (Link::Connect(_), Some(_)) => {
            " (is `up --listen` running there, with the same --link-key?)"
        }
    };
    zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("opening the Zenoh link on {endpoint}{hint}"))
}

/// Writes a file only its owner may read, through a temporary file created with that mode.
fn write_private(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let tmp = path.with_extension("tmp");
    let _ = std::fs::remove_file(&tmp);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&tmp)
        .with_context(|| format!("{}: cannot create", tmp.display()))?;
    f.write_all(bytes)?;
    f.sync_all()?;
    std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(())
}

/// True when `endpoint` (e.g. `tcp/127.0.0.1:7447`) listens on loopback only.
pub fn is_loopback(endpoint: &str) -> bool {
    let addr = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    addr.parse::<std::net::SocketAddr>()
        .is_ok_and(|a| a.ip().is_loopback())
        || addr.starts_with("localhost:")
}

/// The run's iceoryx2 domain for a bridge: its nodes leave SIGTERM alone, since a bridge waits
/// on Zenoh as much as on iceoryx2 and watches a stop flag instead ([`stop_on_signal`]).
fn bridge_domain(manifest: &tt4_shared::run::RunManifest) -> Result<tt4_shared::ipc::RunDomain> {
    let ipc = tt4_shared::ipc::IpcConfig {
        handle_termination: false,
        ..manifest.ipc_config()
    };
    let domain = manifest.domain()?.with_ipc_config(ipc)?;
    domain.make_process_global();
    Ok(domain)
}

/// A flag raised by SIGTERM or Ctrl-C.
fn stop_on_signal() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::SeqCst))
        .context("installing the SIGTERM handler")?;
    Ok(stop)
}
