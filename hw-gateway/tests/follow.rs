//! `--follow`: the gateway attached to a (test-made) cluster run over iceoryx2 switches to each
//! new policy version between cycles and publishes the robot's cycles back as trajectories.

mod common;

use common::{RobotThread, gateway_config};
use std::time::{Duration, Instant};
use tt4_hw_gateway::faults::FaultConfig;
use tt4_hw_gateway::follow::{self, GATEWAY_WORKER_ID, HARDWARE_CONDITION, x_col};
use tt4_hw_gateway::signal::StopSignal;
use tt4_shared::config::TrainConfig;
use tt4_shared::ipc::{PolicyPublisher, RunDomain, TrajectoryStream, TrajectorySubscriber};
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::run::{RunDir, RunManifest};
use tt4_shared::state::{ACTION_DIM, REST_OFFSET, STATE_DIM};
use tt4_shared::trajectory::Invalid;

const HIDDEN: [usize; 2] = [16, 16];
const CYCLES: u64 = 150;
const HORIZON: usize = 20;

struct Cleanup(RunDomain);

impl Drop for Cleanup {
    fn drop(&mut self) {
        // SAFETY: the domain is private to this test and its nodes are gone by now.
        unsafe { self.0.remove_node_counter() };
    }
}

#[test]
fn the_gateway_follows_policy_versions_and_publishes_hardware_trajectories() {
    let isolated = RunDomain::isolated("gwfollow");
    let run = RunManifest {
        run_id: isolated.run_id(),
        ipc_prefix: isolated.prefix().to_string(),
        workers: 1,
        first_worker_id: 0,
        config: TrainConfig {
            obs_space: tt4_shared::obs::ObservationSpace::acc6(),
            hidden: HIDDEN.to_vec(),
            ..TrainConfig::default()
        },
    };
    // The run's QoS, as every process of it derives them from the manifest.
    let domain = run.domain().unwrap();
    let _cleanup = Cleanup(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    RunDir::new(dir.path()).write_manifest(&run).unwrap();

    let robot = RobotThread::start(FaultConfig::default(), 0);
    let (result, received) = {
        let node = domain.create_node("learner").unwrap();
        let policies = [1u64, 2].map(|v| {
            MlpPolicy::new(
                tt4_shared::obs::ObservationSpace::acc6(),
                &HIDDEN,
                ACTION_DIM,
                v,
            )
        });
        let publisher = PolicyPublisher::new(&node, &domain, policies[0].flat_len()).unwrap();
        let trajectories =
            TrajectorySubscriber::on(&node, &domain, TrajectoryStream::Hardware).unwrap();
        // The learner's channel stays free of robot data.
        let training = TrajectorySubscriber::new(&node, &domain).unwrap();
        publisher.publish(1, 10, policies[0].flat_params()).unwrap();

        let config = gateway_config(robot.addr);
        let run_dir = dir.path().to_path_buf();
        let gw = std::thread::spawn(move || {
            let (stop, _) = StopSignal::manual();
            follow::follow(
                config,
                &run_dir,
                HORIZON,
                tt4_shared::evaluation::Deployment::default(),
                0,
                &stop,
                Some(CYCLES),
            )
        });
        let mut received = Vec::new();
        let mut published_v2 = false;
        let start = Instant::now();
        while !gw.is_finished() || received.is_empty() {
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "follow test bound"
            );
            // A late subscriber gets the newest version once the publisher updates.
            publisher.update_connections().unwrap();
            if !published_v2 && robot.control.cycles() > 60 {
                publisher.publish(2, 11, policies[1].flat_params()).unwrap();
                published_v2 = true;
            }
            if let Some(t) = trajectories
                .receive_timeout(Duration::from_millis(20))
                .unwrap()
            {
                let h = *t.header();
                for step in 0..h.horizon as usize {
                    let (x, u, o) = (t.x_at(step), t.u_at(step), t.o_at(step));
                    assert_eq!(x.len(), STATE_DIM);
                    assert!(o.iter().all(|v| v.is_finite() && v.abs() < 50.0), "{o:?}");
                    assert!(
                        u.iter().all(|&v| (0.01..=0.70).contains(&(v as f32))),
                        "{u:?}"
                    );
                    assert!(x[REST_OFFSET..].iter().all(|v| v.is_finite()));
                    assert!(x[x_col::CYCLE_LATENCY_S] >= 0.0 && x[x_col::CYCLE_LATENCY_S] < 0.5);
                    assert!(x[x_col::SENSOR_SEQ] >= 1.0);
                    // Positions and velocities are not observed on the robot.
                    assert!(x[10..REST_OFFSET].iter().all(|v| v.is_nan()));
                    assert!(t.cost()[step].is_nan());
                }
                received.push(h);
            }
        }
        assert!(
            training.receive().unwrap().is_none(),
            "robot trajectories on the training channel"
        );
        (gw.join().unwrap(), received)
    };
    let r = robot.finish();
    let report = result.unwrap();
    println!("{report:#?}\n{received:#?}");
    assert_eq!(report.gateway.stats.policy_switches, 2, "{report:?}");
    assert_eq!(report.gateway.policy_version, Some(2));
    assert_eq!(report.rows_dropped, 0);
    assert!(r.commands > 100, "{}", r.commands);
    assert!(!received.is_empty());
    for h in &received {
        assert_eq!(
            (h.worker_id, h.condition),
            (GATEWAY_WORKER_ID, HARDWARE_CONDITION)
        );
        assert_eq!((h.dim_o, h.dim_u), (6, ACTION_DIM as u32));
        assert!(h.horizon as usize <= HORIZON);
        assert_eq!(h.iteration, if h.policy_version == 1 { 10 } else { 11 });
    }
    // Full windows are valid; each version's last, shorter one was cut by the switch (valid) or
    // by the shutdown (aborted).
    let versions: Vec<u64> = received.iter().map(|h| h.policy_version).collect();
    assert!(
        versions.contains(&1) && versions.contains(&2),
        "{versions:?}"
    );
    assert!(versions.windows(2).all(|w| w[0] <= w[1]), "{versions:?}");
    let full = received.iter().filter(|h| h.horizon as usize == HORIZON);
    assert!(full.clone().count() >= 3);
    assert!(full.clone().all(|h| h.is_valid()));
    let last = received.last().unwrap();
    assert_eq!(last.invalid_reason(), Some(Invalid::Aborted));
    let rows: u32 = received.iter().map(|h| h.horizon).sum();
    assert_eq!(
        rows as u64, report.gateway.stats.commands,
        "every commanded cycle is logged once"
    );
    assert_eq!(report.trajectories_sent, received.len() as u64);
}
