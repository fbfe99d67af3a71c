//! A worker process that is SIGKILLed leaves its iceoryx2 resources behind;
//! `clean_stale_nodes` removes them. The test binary re-runs itself as the child.

use iceoryx2::prelude::SemanticString;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use tt4_ipc::{
    EventWaiter, RunDomain, StatusPublisher, TrajectoryHeader, TrajectoryPublisher,
    TrajectorySubscriber, Wake, WorkerStatus, clean_stale_nodes,
};

const CHILD_ENV: &str = "TT4_IPC_STALE_CHILD_PREFIX";
const READY: &str = "TT4_STALE_CHILD_READY";

/// Files under `dir` (recursively) whose name starts with `prefix`, except the per-prefix node
/// counter iceoryx2 keeps on purpose.
fn resources(dir: &Path, prefix: &str) -> Vec<String> {
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return found;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.is_dir() {
            found.extend(resources(&path, prefix));
        } else {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with(prefix) && !name.ends_with(".global_mgmt") {
                found.push(name);
            }
        }
    }
    found
}

fn all_resources(domain: &RunDomain) -> Vec<String> {
    let root = domain.config().global.root_path();
    let root = std::str::from_utf8(root.as_bytes()).unwrap().to_owned();
    let mut found = resources(Path::new("/dev/shm"), domain.prefix());
    found.extend(resources(Path::new(&root), domain.prefix()));
    found
}

/// The child: a worker with trajectory and status publishers and one unsent loan.
fn run_child(prefix: &str) {
    let domain = RunDomain::from_prefix(prefix).unwrap();
    let node = domain.create_node("doomed-worker").unwrap();
    let trajectories = TrajectoryPublisher::new(&node, &domain, 10, 6).unwrap();
    let status = StatusPublisher::new(&node, &domain).unwrap();
    status.send(&WorkerStatus::default()).unwrap();
    let _unsent = trajectories
        .loan(TrajectoryHeader {
            horizon: 10,
            ..TrajectoryHeader::default()
        })
        .unwrap();
    println!("{READY}");
    std::thread::sleep(Duration::from_secs(60));
}

/// Starts the child role of test `test_name` in `domain` and waits until it is ready.
fn spawn_worker(domain: &RunDomain, test_name: &str) -> Child {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", test_name, "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, domain.prefix())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = BufReader::new(child.stdout.take().unwrap());
    let ready = stdout
        .lines()
        .map_while(Result::ok)
        .any(|l| l.contains(READY));
    assert!(ready, "child never became ready");
    child
}

#[test]
fn dead_node_resources_are_cleaned() {
    if let Ok(prefix) = std::env::var(CHILD_ENV) {
        run_child(&prefix);
        return;
    }
    let domain = RunDomain::isolated("stale");
    let mut child = spawn_worker(&domain, "dead_node_resources_are_cleaned");
    assert!(
        !all_resources(&domain).is_empty(),
        "child created no resources"
    );

    child.kill().unwrap(); // SIGKILL: no destructor runs
    child.wait().unwrap();
    assert_eq!(domain.dead_nodes(), 1);
    assert!(
        !all_resources(&domain).is_empty(),
        "resources outlive the process"
    );

    assert_eq!(clean_stale_nodes(domain.config()), 1);
    assert_eq!(domain.dead_nodes(), 0);
    assert_eq!(all_resources(&domain), Vec::<String>::new());
    assert_eq!(domain.clean_stale_nodes(), 0, "nothing left to clean");

    // The domain is usable again and shows no ghost publisher.
    let node = domain.create_node("learner").unwrap();
    let sub = TrajectorySubscriber::new(&node, &domain).unwrap();
    assert_eq!(sub.publishers(), 0);
    // SAFETY: this domain is private to the test.
    assert!(
        !unsafe { domain.remove_node_counter() },
        "refused while a node is alive"
    );
    drop((sub, node));
    assert!(unsafe { domain.remove_node_counter() });
    let shm = std::fs::read_dir("/dev/shm").unwrap().flatten();
    let left: Vec<_> = shm
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(domain.prefix()))
        .collect();
    assert_eq!(left, Vec::<String>::new());
}

#[test]
fn the_learner_is_woken_when_a_dead_worker_is_cleaned_up() {
    if let Ok(prefix) = std::env::var(CHILD_ENV) {
        run_child(&prefix);
        return;
    }
    let domain = RunDomain::isolated("deadev");
    let learner = domain.create_node("learner").unwrap();
    let trajectories = TrajectorySubscriber::new(&learner, &domain).unwrap();
    let waiter = EventWaiter::new(&domain).unwrap();
    let name = "the_learner_is_woken_when_a_dead_worker_is_cleaned_up";
    let mut child = spawn_worker(&domain, name);
    assert_eq!(trajectories.publishers(), 1);
    let quiet = waiter
        .wait(&[&trajectories], Duration::from_millis(50))
        .unwrap();
    assert_eq!(quiet, Wake::TimedOut);

    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(domain.clean_stale_nodes(), 1);
    let Wake::Events(set) = waiter
        .wait(&[&trajectories], Duration::from_secs(5))
        .unwrap()
    else {
        panic!("the cleanup must wake the learner");
    };
    assert!(set.fired(0) && set.peer_died(0));
    assert_eq!(trajectories.publishers(), 0);
    assert!(
        trajectories.receive().unwrap().is_none(),
        "the unsent loan is gone"
    );
    drop((waiter, trajectories, learner));
    // SAFETY: the child is dead and the domain is private to this test.
    assert!(unsafe { domain.remove_node_counter() });
}
