//! The worker's logic against an in-process fake learner: a worker thread samples what the command
//! assigns it, straight into shared memory, seeded so that the learner could have computed every
//! rollout itself.

use std::time::{Duration, Instant};
use tt4_shared::config::TrainConfig;
use tt4_shared::controller::policy::LinearGaussianController;
use tt4_shared::cost::{CostParams, StepCost};
use tt4_shared::ipc::{
    Command, CommandPublisher, ControllerPublisher, RunDomain, SamplingMode, TrajectorySubscriber,
};
use tt4_shared::linear_gaussian::LinearGaussian;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::rollout::{self, Rollout, RolloutOptions, SampleId};
use tt4_shared::run::{RunDir, RunManifest};
use tt4_shared::sampling::SmoothedNoise;
use tt4_shared::sim::Simulator;
use tt4_shared::sim::start::HEADING;
use tt4_shared::state::{ACTION_DIM, STATE_DIM};
use tt4_shared::trajectory::Trajectory;

fn manifest(prefix: &str, workers: usize) -> RunManifest {
    RunManifest {
        ipc_prefix: prefix.into(),
        run_id: 7,
        workers,
        first_worker_id: 0,
        config: TrainConfig {
            seed: 11,
            horizon: 5,
            samples_per_condition: 2,
            conditions: vec![0, 5],
            warmup_steps: vec![],
            obs_space: tt4_shared::obs::ObservationSpace::acc6(),
            hidden: vec![8],
            ..TrainConfig::default()
        },
    }
}

/// Removes the domain's node counter when the test ends, however it ends.
struct Cleanup(RunDomain);

impl Drop for Cleanup {
    fn drop(&mut self) {
        // SAFETY: the domain is private to this test and its nodes are gone by now.
        unsafe { self.0.remove_node_counter() };
    }
}

#[test]
fn worker_samples_its_assignment_into_shared_memory() {
    let tmp = tempfile::tempdir().unwrap();
    let base = RunDomain::isolated("fake-learner");
    let manifest = manifest(base.prefix(), 2);
    let run_dir = RunDir::new(tmp.path());
    run_dir.write_manifest(&manifest).unwrap();
    let config = &manifest.config;
    let domain = manifest.domain().unwrap();
    let _cleanup = Cleanup(domain.clone());
    let node = domain.create_node("fake-learner").unwrap();
    let trajectories = TrajectorySubscriber::new(&node, &domain).unwrap();
    let commands = CommandPublisher::new(&node, &domain).unwrap();
    let controllers = ControllerPublisher::new(&node, &domain, config.horizon).unwrap();
    let nominal = config.sim.robot.nominal_rest_length_m();
    let law = LinearGaussian::constant(
        config.horizon,
        STATE_DIM,
        ACTION_DIM,
        &[nominal - 0.05; ACTION_DIM],
        1e-3,
    );
    for m in 0..2 {
        let mut loan = controllers.loan(0, m, config.horizon).unwrap();
        law.write_flat(loan.payload_mut());
        loan.send().unwrap();
    }
    // Worker 1 of 2 owns condition 1 (base 5) and both of its samples.
    let dir = run_dir.clone();
    let worker = std::thread::spawn(move || tt4_workers::worker::run(&dir, 1));
    let mut cmd = Command::start_iteration(1, 0, 0, SamplingMode::LocalController, 2)
        .with_roster(tt4_shared::assignment::Roster::range(0, 2));
    cmd.assign(0, 0).unwrap();
    cmd.assign(1, 1).unwrap();
    let mut got = Vec::new();
    let t0 = Instant::now();
    while got.len() < 2 {
        commands.send(&cmd).unwrap();
        controllers.update_connections().unwrap();
        if let Some(s) = trajectories
            .receive_timeout(Duration::from_millis(200))
            .unwrap()
        {
            got.push(s);
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "worker sent {} of 2 rollouts",
            got.len()
        );
    }
    commands.send(&Command::shutdown(2)).unwrap();
    worker.join().unwrap().unwrap();
    got.sort_by_key(|s| s.header().sample);
    // The learner could have computed every rollout itself: same seeds, same numbers.
    let obs = ObservationSpace::acc6();
    let cost = StepCost {
        params: CostParams::default(),
        heading: HEADING,
        u_nominal: nominal,
    };
    let start = Simulator::settled_on(&config.sim, 5).unwrap();
    for (s, sample) in got.iter().enumerate() {
        let h = sample.header();
        assert_eq!(
            (h.run_id, h.iteration, h.condition, h.sample, h.worker_id),
            (7, 0, 1, s as u32, 1)
        );
        assert!(h.is_valid());
        let mut expected = Trajectory::zeros(config.horizon, obs.dim());
        // What the worker runs is what crossed shared memory.
        let mut flat = vec![0.0; LinearGaussian::flat_len(config.horizon, STATE_DIM, ACTION_DIM)];
        law.write_flat(&mut flat);
        let crossed =
            LinearGaussian::from_flat(config.horizon, STATE_DIM, ACTION_DIM, &flat).unwrap();
        // Exploration noise is time-correlated exactly as the training configuration says.
        let mut ctrl = SmoothedNoise::new(
            LinearGaussianController { law: crossed },
            config.noise_smoothing,
        );
        let id = SampleId {
            run_seed: 11,
            iteration: 0,
            condition: 1,
            sample: s as u64,
        };
        let opts = RolloutOptions {
            steps: config.horizon,
            obs_noise_std: 0.0,
        };
        // On the robot the configuration draws for this sample (the embedded default randomizes).
        assert!(!config.randomization.is_off());
        let setting = Rollout::new(&obs, &cost, opts).recording(expected.buffers());
        rollout::sample_into_randomized(&start, &mut ctrl, setting, id, &config.randomization);
        assert_eq!(sample.x(), &expected.x[..], "sample {s}: X");
        assert_eq!(sample.u(), &expected.u[..], "sample {s}: U");
        assert_eq!(sample.o(), &expected.o[..], "sample {s}: O");
        assert_eq!(sample.cost(), &expected.cost[..], "sample {s}: cost");
    }
    assert_ne!(got[0].u(), got[1].u(), "samples draw different noise");
}
