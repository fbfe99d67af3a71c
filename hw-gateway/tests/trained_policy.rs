//! A trained policy rolls the emulated robot forward through the gateway.
//!
//! The policy is trained here by imitation of the sensor-frame hand gait (DAgger): the gait and
//! the policy drive the simulator from each belt base through exactly the gateway's path (frame
//! → observation → pilot → clamp), the gait labels every visited frame with its targets, and the
//! learner's S-step fits an MLP on `acc6+motors` (the six IMUs and the encoders: what the robot
//! measures). The MLP is memoryless: it reads the gait's phase from the motors and the face from
//! the IMUs. It then runs as `--policy FILE` would: saved, loaded back, and driving the emulated
//! robot over UDP.

mod common;

use common::{RobotThread, gateway_config, run_gateway};
use faer::Mat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tt4_hw_gateway::emulator::read_sensors;
use tt4_hw_gateway::faults::FaultConfig;
use tt4_hw_gateway::hand::SensorHand;
use tt4_hw_gateway::pilot::{Decision, ObsBuilder, Pilot, PolicyPilot};
use tt4_hw_gateway::protocol::{Header, SensorFrame};
use tt4_hw_gateway::safety::MotorLimits;
use tt4_hw_gateway::sensing::FaceSignatures;
use tt4_learner::sstep::{SStepConfig, s_step};
use tt4_shared::geometry::{self, BELT};
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::sim::Simulator;
use tt4_shared::sim::start::HEADING;
use tt4_shared::state::ACTION_DIM;

const OBS: &str = "acc6+motors";
/// A motor this close to nominal counts as released (m): five times the hand gait's tolerance,
/// since an MLP's targets are only accurate to about a centimetre.
const RELEASED_M: f64 = 0.05;
const DIM_O: usize = 30;
/// Control steps per belt base and DAgger round (30 s: about six steps of the gait).
const STEPS: usize = 300;
/// Probability that the gait, not the policy, acts, in each DAgger round.
const EXPERT_SHARE: [f64; 5] = [1.0, 0.7, 0.4, 0.2, 0.0];

/// A memoryless version of the punctuated gait the MLP can represent: its phase is read from
/// the motors and the face from the IMUs. On a closed face: if no cable but this face's step cable
/// is contracted, contract it (start or continue the step); otherwise release everything (the
/// last step's cable is still coming back). On an open face (mid-roll): keep pulling what is
/// pulled. Every target is either nominal or fully contracted.
struct Reflex {
    signatures: FaceSignatures,
    space: ObservationSpace,
    nominal_m: f64,
    contract_m: f64,
}

impl Reflex {
    fn new(c: &SimConfig) -> Self {
        Self {
            signatures: FaceSignatures::new(c),
            space: ObservationSpace::acc6(),
            nominal_m: c.robot.nominal_rest_length_m(),
            contract_m: c.robot.rest_length_min_m,
        }
    }
}

impl Pilot for Reflex {
    fn name(&self) -> &str {
        "reflex"
    }
    fn obs_space(&self) -> &ObservationSpace {
        &self.space
    }
    fn act(&mut self, _t: u64, f: &SensorFrame, _o: &[f64], u: &mut [f64; ACTION_DIM]) -> Decision {
        let e = self.signatures.classify(&f.acc.map(f64::from));
        let plan = SensorHand::plan(e.face);
        match plan {
            Some((_, cable)) if geometry::is_closed(e.face) => {
                let others_released = f
                    .encoders
                    .iter()
                    .enumerate()
                    .all(|(c, &l)| c == cable || (l as f64) > self.nominal_m - RELEASED_M);
                u.fill(self.nominal_m);
                if others_released {
                    u[cable] = self.contract_m;
                }
            }
            _ => {
                // Mid-roll: keep pulling whatever is pulled, release the rest.
                for (ui, &l) in u.iter_mut().zip(&f.encoders) {
                    *ui = if (l as f64) < self.nominal_m - RELEASED_M {
                        self.contract_m
                    } else {
                        self.nominal_m
                    };
                }
            }
        }
        Decision::Command
    }
}

/// One rollout on the simulator, in the gateway's loop; the gait labels every frame. With
/// `policy`, each step's command comes from the policy with probability 1 − `expert_share`.
/// Returns the distance along the heading (m).
fn rollout(
    sim_cfg: &SimConfig,
    base: usize,
    policy: Option<&mut PolicyPilot>,
    expert_share: f64,
    rng: &mut ChaCha8Rng,
    data: &mut Vec<([f64; DIM_O], [f64; ACTION_DIM])>,
) -> f64 {
    let mut sim = Simulator::settled_on(sim_cfg, base).unwrap();
    let start = sim.com();
    let acc6 = ObservationSpace::acc6();
    let builder = ObsBuilder::new(ObservationSpace::parse(OBS).unwrap()).unwrap();
    let limits = MotorLimits::from_config(sim_cfg, sim_cfg.sim.control_period_s);
    let mut expert = Reflex::new(sim_cfg);
    let mut policy = policy;
    for t in 0..STEPS {
        let (acc, encoders) = read_sensors(&sim, &acc6);
        let frame = SensorFrame {
            header: Header {
                seq: t as u32 + 1,
                timestamp_us: 1 + t as u64,
                ..Header::default()
            },
            acc,
            encoders,
            status: 0,
            battery_v: 12.0,
        };
        let mut o = [0.0; DIM_O];
        builder.build(&frame, None, &mut o);
        let mut label = [0.0; ACTION_DIM];
        expert.act(t as u64, &frame, &o, &mut label);
        data.push((o, label));
        let mut raw = label;
        if let Some(p) = policy.as_deref_mut()
            && !rng.random_bool(expert_share)
        {
            p.act(t as u64, &frame, &o, &mut raw);
        }
        let mut cmd = [0.0f32; ACTION_DIM];
        limits.clamp(&raw, &frame.encoders, &mut cmd);
        if sim.step_control(&cmd.map(f64::from)).is_some() {
            break;
        }
    }
    let d = geometry::centroid(sim.nodes());
    (0..3).map(|k| (d[k] - start[k]) * HEADING[k]).sum()
}

fn fit(policy: &mut MlpPolicy, data: &[([f64; DIM_O], [f64; ACTION_DIM])], seed: u64) {
    let n = data.len();
    let o = Mat::from_fn(n, DIM_O, |i, j| data[i].0[j]);
    let u = Mat::from_fn(n, ACTION_DIM, |i, j| data[i].1[j]);
    let precision = Mat::<f64>::identity(ACTION_DIM, ACTION_DIM);
    let precisions = vec![precision.as_ref(); n];
    let config = SStepConfig {
        iterations: 8000,
        batch_size: 64,
        learning_rate: 2e-3,
        weight_decay: 0.0,
        ..SStepConfig::default()
    };
    let report = s_step(policy, o.as_ref(), u.as_ref(), &precisions, &config, seed);
    println!("{n} tuples: {report:?}");
    assert!(report.loss_end < report.loss_start, "{report:?}");
}

/// DAgger on the hand gait; returns the policy and its distance from each base in the last round.
fn train(sim_cfg: &SimConfig) -> (MlpPolicy, Vec<f64>) {
    let mut policy = MlpPolicy::with_init_std(
        ObservationSpace::parse(OBS).unwrap(),
        &[128, 128],
        ACTION_DIM,
        0.1,
        3,
    );
    // Physical scales instead of the data's: in the gait all motors but one sit exactly at
    // nominal, and a fitted std of ~0 would turn 1 cm of encoder error into 10σ.
    let nominal = sim_cfg.robot.nominal_rest_length_m();
    let mean: Vec<f64> = (0..DIM_O)
        .map(|j| if j < 6 { 0.0 } else { nominal })
        .collect();
    let std: Vec<f64> = (0..DIM_O).map(|j| if j < 6 { 5.0 } else { 0.1 }).collect();
    policy.set_normalisation(&mean, &std);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut data = Vec::new();
    let mut distances = Vec::new();
    for (round, &share) in EXPERT_SHARE.iter().enumerate() {
        distances.clear();
        let mut pilot = (round > 0).then(|| PolicyPilot::new(policy.clone()).unwrap());
        for &base in &BELT {
            let d = rollout(sim_cfg, base, pilot.as_mut(), share, &mut rng, &mut data);
            distances.push(d);
        }
        println!("round {round} (gait share {share}): distances {distances:.2?}");
        if round + 1 < EXPERT_SHARE.len() {
            fit(&mut policy, &data, round as u64);
        }
    }
    (policy, distances)
}

#[test]
fn a_trained_policy_rolls_the_emulated_robot_forward() {
    let sim_cfg = SimConfig::default();
    let t0 = std::time::Instant::now();
    let (policy, distances) = train(&sim_cfg);
    println!("trained in {:?}", t0.elapsed());
    // The last round is the policy alone, in the simulator.
    assert!(distances.iter().all(|&d| d > 0.5), "{distances:?}");

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dagger.safetensors");
    policy.save(&path).unwrap();
    let loaded = MlpPolicy::load_saved(&path).unwrap();
    assert_eq!(loaded, policy);
    let pilot = PolicyPilot::new(loaded).unwrap();
    assert_eq!(pilot.obs_space().name(), OBS);

    let robot = RobotThread::start(FaultConfig::default(), 0);
    let gw = run_gateway(gateway_config(robot.addr), Box::new(pilot), 250)
        .join()
        .unwrap();
    let r = robot.finish();
    println!(
        "emulator: {:.2} m, faces {:?}; gateway: {:?}",
        r.distance_m, r.faces, gw.stats
    );
    assert!(r.invalid.is_none(), "{:?}", r.invalid);
    assert_eq!(gw.stats.non_finite_targets, 0);
    assert!(r.faces.len() >= 4, "faces {:?}", r.faces);
    assert!(r.distance_m > 0.5, "distance {} m", r.distance_m);
}
