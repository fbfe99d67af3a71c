//! Round trips through every IPC channel, each test in its own isolated iceoryx2 domain.

use std::time::{Duration, Instant};
use tt4_shared::ipc::{
    Command, CommandPublisher, CommandSubscriber, ControllerPublisher, ControllerSubscriber,
    EventWaiter, IpcConfig, PolicyPublisher, PolicySubscriber, RunDomain, SamplingMode,
    StatusPublisher, StatusSubscriber, TrajectoryHeader, TrajectoryPublisher, TrajectorySubscriber,
    Wake, WorkerState, WorkerStatus, controller_flat_len,
};
use tt4_shared::state::{ACTION_DIM, STATE_DIM};
use tt4_shared::trajectory::Invalid;

const SHORT: Duration = Duration::from_millis(50);
const LONG: Duration = Duration::from_secs(5);

/// A test domain that removes its iceoryx2 node counter once the test's nodes are dropped
/// (declare it before the nodes so it is dropped after them).
struct TestDomain(RunDomain);

impl std::ops::Deref for TestDomain {
    type Target = RunDomain;
    fn deref(&self) -> &RunDomain {
        &self.0
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        // SAFETY: the domain is private to this test and its nodes are gone.
        unsafe { self.0.remove_node_counter() };
    }
}

fn small_domain(tag: &str) -> TestDomain {
    TestDomain(small_config(RunDomain::isolated(tag)))
}

fn small_config(domain: RunDomain) -> RunDomain {
    let ipc = IpcConfig {
        max_workers: 2,
        conditions: 3,
        trajectory_buffer: 4,
        send_timeout_ms: 100,
        ..IpcConfig::default()
    };
    domain.with_ipc_config(ipc).unwrap()
}

fn header(horizon: u32, sample: u32) -> TrajectoryHeader {
    TrajectoryHeader {
        policy_version: 17,
        iteration: 3,
        condition: 2,
        sample,
        worker_id: 1,
        horizon,
        ..TrajectoryHeader::default()
    }
}

#[test]
fn trajectory_round_trip_keeps_every_field() {
    // A run-id domain (random id, so no real run collides) stamps its id into the header.
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    let run_id = u64::from(std::process::id()) << 32 | u64::from(nanos);
    let domain = TestDomain(small_config(RunDomain::from_run_id(run_id)));
    let learner = domain.create_node("learner").unwrap();
    let worker = domain.create_node("worker-1").unwrap();
    let sub = TrajectorySubscriber::new(&learner, &domain).unwrap();
    let publisher = TrajectoryPublisher::new(&worker, &domain, 8, 7).unwrap();
    assert_eq!(sub.publishers(), 1);

    let t = 5;
    let mut loan = publisher.loan(header(t, 4)).unwrap();
    let views = loan.buffers();
    assert_eq!(
        (
            views.x.len(),
            views.u.len(),
            views.o.len(),
            views.cost.len()
        ),
        (5 * STATE_DIM, 5 * ACTION_DIM, 5 * 7, 5)
    );
    views
        .x
        .iter_mut()
        .enumerate()
        .for_each(|(i, v)| *v = i as f64);
    views
        .u
        .iter_mut()
        .enumerate()
        .for_each(|(i, v)| *v = -(i as f64));
    views
        .o
        .iter_mut()
        .enumerate()
        .for_each(|(i, v)| *v = 0.5 * i as f64);
    views.cost.copy_from_slice(&[1.0, 2.0, 3.0, 4.0, 5.0]);
    loan.set_validity(Some(Invalid::CableOverstrained));
    assert_eq!(loan.send().unwrap(), 1);

    let got = sub
        .receive_timeout(LONG)
        .unwrap()
        .expect("trajectory arrives");
    let h = *got.header();
    assert_eq!(h.run_id, run_id);
    assert_eq!((h.policy_version, h.iteration, h.condition), (17, 3, 2));
    assert_eq!((h.sample, h.worker_id, h.horizon), (4, 1, 5));
    assert_eq!((h.dim_x, h.dim_u, h.dim_o), (96, 24, 7));
    assert!(!h.is_valid());
    assert_eq!(h.invalid_reason(), Some(Invalid::CableOverstrained));
    assert!(h.loaned_unix_ns > 0);
    assert_eq!(got.x()[95], 95.0);
    assert_eq!(got.x_at(4)[0], (4 * STATE_DIM) as f64);
    assert_eq!(got.u_at(1)[0], -(ACTION_DIM as f64));
    assert_eq!(got.o_at(2), &[7.0, 7.5, 8.0, 8.5, 9.0, 9.5, 10.0]);
    assert_eq!(got.cost(), &[1.0, 2.0, 3.0, 4.0, 5.0]);
    assert!(got.all_finite());
    drop(got);
    assert!(sub.receive().unwrap().is_none());
}

#[test]
fn unwritten_values_arrive_as_nan_and_long_horizons_are_refused() {
    let domain = small_domain("nan");
    let node = domain.create_node("n").unwrap();
    let sub = TrajectorySubscriber::new(&node, &domain).unwrap();
    let publisher = TrajectoryPublisher::new(&node, &domain, 4, 3).unwrap();
    assert!(publisher.loan(header(5, 0)).is_err());
    assert!(publisher.loan(header(0, 0)).is_err());
    assert!(TrajectoryPublisher::new(&node, &domain, 4, 61).is_err());
    let mut loan = publisher.loan(header(4, 0)).unwrap();
    loan.x_mut().fill(0.0);
    loan.u_mut().fill(0.0);
    loan.o_mut().fill(0.0);
    loan.send().unwrap();
    let got = sub.receive_timeout(LONG).unwrap().unwrap();
    assert!(got.header().is_valid());
    assert!(got.cost().iter().all(|c| c.is_nan()));
    assert!(!got.all_finite());
}

#[test]
fn two_prefixes_do_not_see_each_other() {
    let a = small_domain("isoA");
    let b = small_domain("isoB");
    let node_a = a.create_node("a").unwrap();
    let node_b = b.create_node("b").unwrap();
    let sub_b = TrajectorySubscriber::new(&node_b, &b).unwrap();
    let sub_a = TrajectorySubscriber::new(&node_a, &a).unwrap();
    let pub_a = TrajectoryPublisher::new(&node_a, &a, 2, 3).unwrap();
    assert_eq!((sub_a.publishers(), sub_b.publishers()), (1, 0));
    let mut loan = pub_a.loan(header(2, 0)).unwrap();
    loan.x_mut().fill(1.0);
    assert_eq!(
        loan.send().unwrap(),
        1,
        "only domain A's subscriber is connected"
    );
    assert!(sub_b.receive_timeout(SHORT).unwrap().is_none());
    assert!(sub_a.receive_timeout(LONG).unwrap().is_some());
}

#[test]
fn receive_with_timeout_returns_none_after_the_timeout() {
    let domain = small_domain("tmo");
    let node = domain.create_node("n").unwrap();
    let sub = TrajectorySubscriber::new(&node, &domain).unwrap();
    let _publisher = TrajectoryPublisher::new(&node, &domain, 2, 3).unwrap();
    let start = Instant::now();
    assert!(
        sub.receive_timeout(Duration::from_millis(80))
            .unwrap()
            .is_none()
    );
    assert!(start.elapsed() >= Duration::from_millis(80));
    let status = StatusSubscriber::new(&node, &domain).unwrap();
    assert!(status.receive_timeout(SHORT).unwrap().is_none());
}

#[test]
fn late_policy_subscriber_gets_the_newest_version() {
    let domain = small_domain("pol");
    let learner = domain.create_node("learner").unwrap();
    let publisher = PolicyPublisher::new(&learner, &domain, 1000).unwrap();
    let params: Vec<f32> = (0..1000).map(|i| i as f32).collect();
    publisher.publish(1, 0, &params).unwrap();
    let mut loan = publisher.loan(2, 1).unwrap();
    loan.params_mut().iter_mut().for_each(|p| *p = 2.0);
    loan.send().unwrap();
    assert!(publisher.publish(3, 1, &params[..10]).is_err());

    let worker = domain.create_node("late-worker").unwrap();
    let sub = PolicySubscriber::new(&worker, &domain).unwrap();
    publisher.update_connections().unwrap();
    let got = sub
        .receive_latest_timeout(LONG)
        .unwrap()
        .expect("history delivers");
    assert_eq!(
        (got.version(), got.header().iteration, got.header().len),
        (2, 1, 1000)
    );
    assert!(got.params().iter().all(|&p| p == 2.0));
    assert_eq!(got.params().as_ptr() as usize % 64, 0);
    assert!(sub.receive_latest().unwrap().is_none());

    // Two versions while the worker is busy: it skips straight to the newest.
    publisher.publish(3, 2, &params).unwrap();
    publisher.publish(4, 2, &params).unwrap();
    assert_eq!(sub.receive_latest().unwrap().unwrap().version(), 4);
    drop(got);
}

#[test]
fn controller_updates_are_latest_per_condition() {
    let domain = small_domain("ctl");
    let learner = domain.create_node("learner").unwrap();
    let worker = domain.create_node("worker").unwrap();
    let sub = ControllerSubscriber::new(&worker, &domain).unwrap();
    let publisher = ControllerPublisher::new(&learner, &domain, 3).unwrap();
    assert!(publisher.loan(0, 3, 2).is_err(), "domain has 3 conditions");
    assert!(publisher.loan(0, 0, 4).is_err(), "max horizon 3");
    for (iteration, value) in [(1u32, 1.0), (2, 2.0)] {
        let mut loan = publisher.loan(iteration, 1, 2).unwrap();
        loan.payload_mut().fill(value);
        loan.send().unwrap();
    }
    let mut loan = publisher.loan(2, 2, 3).unwrap();
    loan.payload_mut()
        .iter_mut()
        .enumerate()
        .for_each(|(i, v)| *v = i as f64);
    loan.send().unwrap();

    assert!(sub.receive_latest(0).unwrap().is_none());
    let c1 = sub.receive_latest_timeout(1, LONG).unwrap().unwrap();
    assert_eq!((c1.header().iteration, c1.header().condition), (2, 1));
    assert_eq!(
        c1.flat().len(),
        controller_flat_len(2, STATE_DIM, ACTION_DIM)
    );
    assert!(c1.flat().iter().all(|&v| v == 2.0));
    let c2 = sub.receive_latest(2).unwrap().unwrap();
    assert_eq!(c2.header().horizon, 3);
    assert_eq!(c2.flat()[2903 * 3 + 2], (2903 * 3 + 2) as f64);
    assert!(sub.receive_latest(3).is_err());
}

#[test]
fn commands_and_heartbeats_wake_the_right_waiter_source() {
    let domain = small_domain("cmd");
    let learner = domain.create_node("learner").unwrap();
    let worker = domain.create_node("worker").unwrap();
    let commands_out = CommandPublisher::new(&learner, &domain).unwrap();
    let commands_in = CommandSubscriber::new(&worker, &domain).unwrap();
    let status_in = StatusSubscriber::new(&learner, &domain).unwrap();
    let status_out = StatusPublisher::new(&worker, &domain).unwrap();
    let waiter = EventWaiter::new(&domain).unwrap();
    let start = Instant::now();
    let wake = waiter.wait(&[&status_in, &commands_in], SHORT).unwrap();
    assert_eq!(wake, Wake::TimedOut);
    assert!(start.elapsed() >= SHORT);

    let mut cmd = Command::start_iteration(1, 4, 9, SamplingMode::OnPolicy, 5);
    cmd.assign(1, 2).unwrap();
    commands_out.send(&cmd).unwrap();
    let Wake::Events(set) = waiter.wait(&[&status_in, &commands_in], LONG).unwrap() else {
        panic!("command must wake the waiter");
    };
    assert!(!set.fired(0) && set.fired(1) && !set.any_peer_died());
    let got = commands_in.receive().unwrap().unwrap();
    assert_eq!(got, cmd);
    assert_eq!(got.conditions_for(1).collect::<Vec<_>>(), [2]);

    let beat = WorkerStatus {
        worker_id: 1,
        iteration: 4,
        rollouts_done: 3,
        state: WorkerState::Sampling as u32,
        ..WorkerStatus::default()
    };
    status_out.send(&beat).unwrap();
    let Wake::Events(set) = waiter.wait(&[&status_in, &commands_in], LONG).unwrap() else {
        panic!("heartbeat must wake the waiter");
    };
    assert!(set.fired(0) && !set.fired(1));
    let got = status_in.receive().unwrap().unwrap();
    assert_eq!(
        (got.worker_id, got.rollouts_done, got.pid),
        (1, 3, std::process::id())
    );
    assert_eq!(got.worker_state(), Some(WorkerState::Sampling));
    assert!(got.sent_unix_ns > 0);
    assert_eq!(waiter.wait(&[&status_in], SHORT).unwrap(), Wake::TimedOut);
}

#[test]
fn a_restarted_worker_gets_the_current_command() {
    let domain = small_domain("rst");
    let learner = domain.create_node("learner").unwrap();
    let commands_out = CommandPublisher::new(&learner, &domain).unwrap();
    commands_out
        .send(&Command::start_iteration(
            1,
            1,
            1,
            SamplingMode::OnPolicy,
            2,
        ))
        .unwrap();
    commands_out
        .send(&Command::start_iteration(
            2,
            2,
            1,
            SamplingMode::OnPolicy,
            2,
        ))
        .unwrap();
    let worker = domain.create_node("worker").unwrap();
    let commands_in = CommandSubscriber::new(&worker, &domain).unwrap();
    commands_out.update_connections().unwrap();
    let got = commands_in.receive_timeout(LONG).unwrap().unwrap();
    assert_eq!((got.seq, got.iteration), (2, 2));
    assert!(commands_in.receive().unwrap().is_none());
}

#[test]
fn a_linear_gaussian_controller_crosses_in_write_flat_layout() {
    use tt4_shared::linear_gaussian::LinearGaussian;
    let domain = small_domain("lgflat");
    let learner = domain.create_node("learner").unwrap();
    let worker = domain.create_node("worker").unwrap();
    let sub = ControllerSubscriber::new(&worker, &domain).unwrap();
    let publisher = ControllerPublisher::new(&learner, &domain, 2).unwrap();
    let k: Vec<f64> = (0..ACTION_DIM).map(|i| 0.01 * i as f64).collect();
    let mut lg = LinearGaussian::constant(2, STATE_DIM, ACTION_DIM, &k, 0.04);
    lg.gain[1][(3, 5)] = 0.7;
    let mut loan = publisher.loan(6, 0, 2).unwrap();
    lg.write_flat(loan.payload_mut());
    loan.send().unwrap();
    let got = sub.receive_latest_timeout(0, LONG).unwrap().unwrap();
    let h = *got.header();
    let back = LinearGaussian::from_flat(
        h.horizon as usize,
        h.dim_x as usize,
        h.dim_u as usize,
        got.flat(),
    )
    .unwrap();
    assert_eq!(back.gain[1][(3, 5)], 0.7);
    assert_eq!(back.gain[0][(3, 5)], 0.0);
    assert_eq!(back.bias[1][7], k[7]);
    assert!((back.chol_cov()[0][(2, 2)] - 0.2).abs() < 1e-12);
}
