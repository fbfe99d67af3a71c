//! A recorded start-up frame, replayed against the real `emulate-robot` and `gateway` processes
//! over loopback UDP (docs/robot-protocol.md, "Sessions"): a gateway's first RELAX answers no
//! robot session, so it is authentic whenever it is replayed. Replayed 20 times a robot cycle
//! from another port, before and while the genuine gateway starts, it must not keep that gateway
//! from pairing and driving; replayed twice a cycle from the paired gateway's own address, it
//! must not break the live link.
//!
//! Both processes run at five times the robot's speed (20-ms cycles), so the replay rates are
//! per robot cycle what 200 Hz and 20 Hz are at the robot's 10 Hz.

use serde_json::Value;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tt4_hw_gateway::auth::load_keys;
use tt4_hw_gateway::protocol::{self, Frame, GatewayFrame};

mod common;

use common::{EXE, free_udp_port};

/// Wall time of one cycle of both processes.
const PERIOD_MS: &str = "20";

fn keygen(dir: &Path) -> PathBuf {
    let key = dir.join("robot.key");
    let out = Command::new(EXE).arg("keygen").arg(&key).output().unwrap();
    common::assert_ok(&out, "keygen");
    key
}

/// `gateway --robot udp://ROBOT --key KEY --controller hand` at the test period, `cycles`
/// cycles, its report as JSON.
fn gateway(robot: SocketAddr, key: &Path, cycles: u64) -> Command {
    let mut c = Command::new(EXE);
    c.args(["gateway", "--robot", &format!("udp://{robot}"), "--key"])
        .arg(key)
        .args(["--controller", "hand", "--period-ms", PERIOD_MS, "--json"])
        .args(["--cycles", &cycles.to_string()])
        .env("RUST_LOG", "warn");
    c
}

/// The first frame of an earlier gateway run with `key`: its start-up RELAX, recorded.
fn record_startup_frame(key: &Path) -> Vec<u8> {
    let recorder = UdpSocket::bind("127.0.0.1:0").unwrap();
    recorder
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let out = gateway(recorder.local_addr().unwrap(), key, 3)
        .output()
        .unwrap();
    common::assert_ok(&out, "the gateway whose frame is recorded");
    let mut buf = [0u8; 512];
    let (n, _) = recorder
        .recv_from(&mut buf)
        .expect("the gateway's first frame");
    let auth = tt4_hw_gateway::auth::Auth::keyed(&load_keys(key).unwrap());
    match protocol::decode(&buf[..n], &auth) {
        Ok(Frame::Gateway(GatewayFrame::Relax { header, .. })) => {
            assert_eq!((header.peer_session, header.seq), (0, 1), "{header:?}");
        }
        other => panic!("the first frame is not the start-up RELAX: {other:?}"),
    }
    buf[..n].to_vec()
}

/// `emulate-robot --key KEY` on a free loopback port at the test period, its report as JSON
/// when it is interrupted ([`interrupt`]).
/// An emulator that listens (its stderr collected by `common::wait_until_listening`).
type Emulated = (Child, std::thread::JoinHandle<Vec<u8>>);

fn emulator(key: &Path) -> (SocketAddr, Emulated) {
    let listen: SocketAddr = format!("127.0.0.1:{}", free_udp_port()).parse().unwrap();
    let mut child = Command::new(EXE)
        .args(["emulate-robot", "--listen", &listen.to_string(), "--key"])
        .arg(key)
        .args(["--period-ms", PERIOD_MS, "--seconds", "120", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let log = common::wait_until_listening(&mut child);
    (listen, (child, log))
}

/// SIGINT to the emulator; its report.
fn interrupt((child, log): Emulated) -> Value {
    // SAFETY: kill(2) on the child this test spawned.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let mut out = child.wait_with_output().unwrap();
    out.stderr = log.join().unwrap();
    json_of(&out, "emulate-robot")
}

fn json_of(out: &Output, what: &str) -> Value {
    common::assert_ok(out, what);
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{what}: {e}: {}", String::from_utf8_lossy(&out.stdout)))
}

/// Sends `frame` from `socket` to `to` every `every` until stopped.
struct Replayer {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<u64>>,
}

impl Replayer {
    fn start(socket: UdpSocket, frame: Vec<u8>, to: SocketAddr, every: Duration) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut sent = 0;
            let mut next = Instant::now();
            while !flag.load(Ordering::Relaxed) {
                if socket.send_to(&frame, to).is_ok() {
                    sent += 1;
                }
                next += every;
                std::thread::sleep(next.saturating_duration_since(Instant::now()));
            }
            sent
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops it; the datagrams it sent.
    fn finish(mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

impl Drop for Replayer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

#[test]
fn a_replayed_startup_frame_does_not_keep_the_gateway_from_pairing() {
    let tmp = tempfile::tempdir().unwrap();
    let key = keygen(tmp.path());
    let recorded = record_startup_frame(&key);
    let (robot, emulator) = emulator(&key);
    // 20 replays a cycle from a port of its own, before the gateway starts and all along.
    let replayer = Replayer::start(
        UdpSocket::bind("127.0.0.1:0").unwrap(),
        recorded,
        robot,
        Duration::from_millis(1),
    );
    std::thread::sleep(Duration::from_millis(200));
    let g = json_of(&gateway(robot, &key, 100).output().unwrap(), "gateway");
    let replays = replayer.finish();
    let r = interrupt(emulator);
    println!("{replays} replays\ngateway {g}\nrobot {}", r["rejected"]);
    assert!(replays > 1000, "{replays}");
    // The replays reached the robot authenticated (not dropped for their tag or address).
    assert!(
        r["rejected"]["wrong_session"].as_u64().unwrap() > 100,
        "{r}"
    );
    let (stats, link) = (&g["stats"], &g["link"]);
    assert_eq!(stats["link_up"], 1, "{g}");
    assert!(link["accepted"].as_u64().unwrap() >= 80, "{g}");
    assert!(stats["commands"].as_u64().unwrap() >= 80, "{g}");
    assert!(r["commands"].as_u64().unwrap() >= 80, "{r}");
}

/// A UDP hop between the gateway and the robot: the robot sees every gateway frame come from
/// its socket `robot_side`, the gateway sees every robot frame come from `gateway_side`.
struct Hop {
    gateway_side: SocketAddr,
    robot_side: UdpSocket,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Hop {
    fn start(robot: SocketAddr) -> Self {
        let outer = UdpSocket::bind("127.0.0.1:0").unwrap();
        let inner = UdpSocket::bind("127.0.0.1:0").unwrap();
        for s in [&outer, &inner] {
            s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        }
        let gateway_side = outer.local_addr().unwrap();
        let gateway: Arc<Mutex<Option<SocketAddr>>> = Arc::default();
        let stop = Arc::new(AtomicBool::new(false));
        let to_robot = {
            let (outer, inner) = (outer.try_clone().unwrap(), inner.try_clone().unwrap());
            let (gateway, stop) = (gateway.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut buf = [0u8; 512];
                while !stop.load(Ordering::Relaxed) {
                    if let Ok((n, from)) = outer.recv_from(&mut buf) {
                        *gateway.lock().unwrap() = Some(from);
                        let _ = inner.send_to(&buf[..n], robot);
                    }
                }
            })
        };
        let to_gateway = {
            let inner = inner.try_clone().unwrap();
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut buf = [0u8; 512];
                while !stop.load(Ordering::Relaxed) {
                    if let Ok((n, _)) = inner.recv_from(&mut buf)
                        && let Some(to) = *gateway.lock().unwrap()
                    {
                        let _ = outer.send_to(&buf[..n], to);
                    }
                }
            })
        };
        Self {
            gateway_side,
            robot_side: inner,
            stop,
            threads: vec![to_robot, to_gateway],
        }
    }
}

impl Drop for Hop {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// The strongest sender of a replay against a live link is one that the robot cannot tell from
/// the paired gateway: a frame from the gateway's own address. A second process cannot bind the
/// gateway's port (it sets no SO_REUSEPORT), so the gateway talks to the robot through a UDP hop,
/// and the replayer sends from the hop's socket: to the robot, exactly the gateway's address.
#[test]
fn a_startup_frame_replayed_from_the_paired_address_does_not_break_the_link() {
    let tmp = tempfile::tempdir().unwrap();
    let key = keygen(tmp.path());
    let recorded = record_startup_frame(&key);
    let (robot, emulator) = emulator(&key);
    let hop = Hop::start(robot);
    let gw = gateway(hop.gateway_side, &key, 150)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The link is up after a few cycles; then two replays a cycle, until the gateway ends.
    std::thread::sleep(Duration::from_millis(600));
    let replayer = Replayer::start(
        hop.robot_side.try_clone().unwrap(),
        recorded,
        robot,
        Duration::from_millis(10),
    );
    let g = json_of(&gw.wait_with_output().unwrap(), "gateway");
    let replays = replayer.finish();
    let r = interrupt(emulator);
    drop(hop);
    println!("{replays} replays\ngateway {g}\nrobot {}", r["rejected"]);
    assert!(replays > 150, "{replays}");
    assert!(
        r["rejected"]["wrong_session"].as_u64().unwrap() > 100,
        "{r}"
    );
    let stats = &g["stats"];
    assert_eq!(
        (&stats["link_up"], &stats["link_lost"]),
        (&1.into(), &0.into()),
        "{g}"
    );
    assert!(stats["commands"].as_u64().unwrap() >= 130, "{g}");
}
