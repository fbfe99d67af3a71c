//! SIGTERM makes a process blocked in `EventWaiter::wait` return `Wake::Stop` so it can shut
//! down cleanly. The test binary re-runs itself as the child that receives the signal.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;
use tt4_shared::ipc::{EventWaiter, RunDomain, StatusSubscriber, Wake, termination_requested};

const CHILD_ENV: &str = "TT4_IPC_SIGNAL_CHILD_PREFIX";
const WAITING: &str = "TT4_SIGNAL_CHILD_WAITING";
const STOPPED: &str = "TT4_SIGNAL_CHILD_STOPPED";
const TEST_NAME: &str = "sigterm_stops_a_waiting_process_cleanly";

fn run_child(prefix: &str) {
    let domain = RunDomain::from_prefix(prefix).unwrap();
    let node = domain.create_node("waiting-learner").unwrap();
    let status = StatusSubscriber::new(&node, &domain).unwrap();
    let waiter = EventWaiter::new(&domain).unwrap();
    // The first check installs iceoryx2's SIGTERM capture before the parent may signal.
    assert!(!termination_requested(&node));
    println!("{WAITING}");
    let wake = waiter.wait(&[&status], Duration::from_secs(30)).unwrap();
    assert_eq!(wake, Wake::Stop);
    assert!(termination_requested(&node));
    println!("{STOPPED}");
}

#[test]
fn sigterm_stops_a_waiting_process_cleanly() {
    if let Ok(prefix) = std::env::var(CHILD_ENV) {
        run_child(&prefix);
        return;
    }
    let domain = RunDomain::isolated("signal");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", TEST_NAME, "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, domain.prefix())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap())
        .lines()
        .map_while(Result::ok);
    assert!(lines.any(|l| l.contains(WAITING)), "child never waited");
    std::thread::sleep(Duration::from_millis(100));
    let pid = child.id().to_string();
    let kill = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(kill.success());
    assert!(
        lines.any(|l| l.contains(STOPPED)),
        "child did not report a clean stop"
    );
    let exit = child.wait().unwrap();
    assert!(exit.success(), "child exited with {exit:?}");
    assert_eq!(domain.dead_nodes(), 0, "the child dropped its node");
    // SAFETY: the child has exited and the domain is private to this test.
    assert!(unsafe { domain.remove_node_counter() });
}
