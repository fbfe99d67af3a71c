//! Domain randomization on the simulator: the off path is the nominal path to the bit, draws
//! follow the sample's seed alone, and each perturbation does to the robot what it says.

use tt4_shared::controller::hand::HandEngineered;
use tt4_shared::cost::{CostParams, StepCost};
use tt4_shared::obs::ObservationSpace;
use tt4_shared::params::SimConfig;
use tt4_shared::randomization::{Perturbation, RandomizationConfig};
use tt4_shared::rollout::{self, Rollout, RolloutOptions, SampleId};
use tt4_shared::sim::Simulator;
use tt4_shared::state::CABLES;
use tt4_shared::trajectory::Trajectory;

const STEPS: usize = 30;

fn cost(cfg: &SimConfig) -> StepCost {
    StepCost {
        params: CostParams::default(),
        heading: [1.0, 0.0, 0.0],
        u_nominal: cfg.robot.nominal_rest_length_m(),
    }
}

fn opts() -> RolloutOptions {
    RolloutOptions {
        steps: STEPS,
        obs_noise_std: 0.01,
    }
}

fn id(sample: u64) -> SampleId {
    SampleId {
        run_seed: 3,
        iteration: 1,
        condition: 0,
        sample,
    }
}

/// One hand-gait sample from base 0 with `r`.
fn sample(start: &Simulator, r: &RandomizationConfig, sample: u64) -> (Trajectory, Perturbation) {
    let cfg = start.config().clone();
    let obs = ObservationSpace::acc6_motors();
    let mut t = Trajectory::zeros(STEPS, obs.dim());
    let mut hand = HandEngineered::new(&cfg);
    let cost = cost(&cfg);
    let setting = Rollout::new(&obs, &cost, opts()).recording(t.buffers());
    let rolled = rollout::sample_into_randomized(start, &mut hand, setting, id(sample), r);
    assert_eq!(rolled.summary.invalid, None);
    (t, rolled.robot)
}

fn nominal(start: &Simulator, sample: u64) -> Trajectory {
    let cfg = start.config().clone();
    let obs = ObservationSpace::acc6_motors();
    let mut t = Trajectory::zeros(STEPS, obs.dim());
    let mut hand = HandEngineered::new(&cfg);
    let cost = cost(&cfg);
    let setting = Rollout::new(&obs, &cost, opts()).recording(t.buffers());
    rollout::sample_into(start, &mut hand, setting, id(sample));
    t
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

fn same(a: &Trajectory, b: &Trajectory) -> bool {
    let bits = |t: &Trajectory| -> Vec<u64> {
        t.x.iter()
            .chain(&t.u)
            .chain(&t.o)
            .chain(&t.cost)
            .map(|v| v.to_bits())
            .collect()
    };
    bits(a) == bits(b)
}

#[test]
fn with_randomization_off_a_rollout_is_the_nominal_one_to_the_bit() {
    let cfg = SimConfig::default();
    let start = Simulator::settled_on(&cfg, 0).unwrap();
    let off = RandomizationConfig::default();
    let (t, p) = sample(&start, &off, 4);
    assert_eq!(p, Perturbation::none());
    assert!(same(&t, &nominal(&start, 4)));
    // The perturbed code path itself, with the nominal draw, changes nothing either.
    let obs = ObservationSpace::acc6_motors();
    let mut sim = Perturbation::none().build(&start);
    let mut via = Trajectory::zeros(STEPS, obs.dim());
    let mut rng = tt4_shared::seed::rollout_rng(3, 1, 0, 4);
    let mut hand = HandEngineered::new(&cfg);
    let cost = cost(&cfg);
    Rollout::new(&obs, &cost, opts())
        .on_robot(&Perturbation::none())
        .recording(via.buffers())
        .run(&mut sim, &mut hand, &mut rng);
    assert!(same(&via, &t));
}

#[test]
fn the_robot_follows_the_sample_seed_repeats_for_it_and_differs_across_samples() {
    let cfg = SimConfig::default();
    let start = Simulator::settled_on(&cfg, 0).unwrap();
    let r = RandomizationConfig {
        asymmetry: 0.03,
        motor_spread: 0.3,
        rod_mass: 0.1,
        friction: Some([0.7, 1.1]),
        stiffness: 0.1,
        damping: 0.3,
        latency_ms: [10.0, 60.0],
        settle_s: 0.5,
        ..Default::default()
    };
    let (a, pa) = sample(&start, &r, 1);
    let (a2, pa2) = sample(&start, &r, 1);
    let (b, pb) = sample(&start, &r, 2);
    assert_eq!(pa, pa2);
    assert!(same(&a, &a2), "the same sample ran differently");
    assert_eq!(pa, Perturbation::draw(&r, id(1).perturbation_seed()));
    assert_ne!(pa, pb);
    assert!(!same(&a, &b));
    assert!(!same(&a, &nominal(&start, 1)));
}

#[test]
fn sensor_bias_and_noise_touch_the_observations_only() {
    let cfg = SimConfig::default();
    let start = Simulator::settled_on(&cfg, 0).unwrap();
    let r = RandomizationConfig {
        sensor_bias: 0.5,
        sensor_noise_std: 0.2,
        encoder_bias_m: 0.003,
        encoder_noise_std_m: 0.001,
        ..Default::default()
    };
    let (t, p) = sample(&start, &r, 5);
    let n = nominal(&start, 5);
    // The hand gait acts on the state, so the robot does exactly what it did.
    assert_eq!(t.x, n.x);
    assert_eq!(t.u, n.u);
    let dim = t.o.len() / STEPS;
    // The six IMUs (m/s²), then the 24 encoders (m), each with its own bounds.
    let bias = p
        .sensors_of(&ObservationSpace::acc6_motors())
        .bias()
        .to_vec();
    assert_eq!(bias.len(), dim);
    let mean: Vec<f64> = (0..dim)
        .map(|j| {
            (0..STEPS)
                .map(|s| t.o[s * dim + j] - n.o[s * dim + j])
                .sum::<f64>()
                / STEPS as f64
        })
        .collect();
    for (j, (m, b)) in mean.iter().zip(&bias).enumerate() {
        // STEPS samples of σ: the mean is within 4 standard errors of the bias.
        let sigma = if j < 6 { 0.2 } else { 0.001 };
        let tolerance = 4.0 * sigma / (STEPS as f64).sqrt();
        assert!(
            (m - b).abs() < tolerance,
            "channel {j}: mean offset {m} for bias {b}"
        );
    }
    assert!(bias[..6].iter().any(|b| b.abs() > 0.2));
    assert!(
        bias[6..].iter().all(|b| b.abs() <= 0.003) && bias[6..].iter().any(|b| b.abs() > 0.001)
    );
}

#[test]
fn offsets_are_invisible_to_the_encoders_and_change_the_statics() {
    let cfg = SimConfig::default();
    let start = Simulator::settled_on(&cfg, 0).unwrap();
    let r = RandomizationConfig {
        asymmetry: 0.05,
        settle_s: 2.0,
        ..Default::default()
    };
    let p = Perturbation::draw(&r, 11);
    let sim = p.build(&start);
    assert_eq!(sim.rest_lengths(), start.rest_lengths());
    let l0 = cfg.robot.nominal_rest_length_m();
    let offsets = p.rest_offsets_m(l0);
    for c in 0..CABLES {
        assert!((sim.physical_rest_lengths()[c] - (l0 + offsets[c])).abs() < 1e-12);
    }
    let moved = sim
        .nodes()
        .iter()
        .zip(start.nodes())
        .map(|(a, b)| dist(*a, *b))
        .fold(0.0, f64::max);
    assert!(
        moved > 0.005,
        "the skewed robot stands like the nominal one ({moved} m)"
    );
    // Settled: about as still as the nominal start (≈ 0.02 m/s at its slowest node speed peak).
    let v = sim
        .node_velocities()
        .iter()
        .map(|v| dist(*v, [0.0; 3]))
        .fold(0.0, f64::max);
    assert!(v < 0.05, "still moving at {v} m/s");
}

#[test]
fn masses_friction_and_cables_reach_rapier_and_the_cable_law() {
    let cfg = SimConfig::default();
    let start = Simulator::settled_on(&cfg, 0).unwrap();
    let r = RandomizationConfig {
        rod_mass: 0.2,
        friction: Some([0.3, 0.5]),
        stiffness: 0.2,
        damping: 0.5,
        settle_s: 0.0,
        ..Default::default()
    };
    let p = Perturbation::draw(&r, 5);
    let mut sim = p.build(&start);
    sim.step_physics();
    for (m, f) in sim.rod_masses_kg().iter().zip(&p.rod_mass_factor) {
        assert!((m - cfg.robot.rod_mass_kg * f).abs() < 1e-5, "{m} vs {f}");
    }
    assert!((sim.friction() - p.friction.unwrap()).abs() < 1e-6);
    let (k, c) = sim.cable_stiffness_damping();
    assert_eq!(k, cfg.robot.cable_stiffness_n_per_m * p.stiffness_factor);
    assert_eq!(c, cfg.robot.cable_damping_ns_per_m * p.damping_factor);
    // Heavier rods weigh more: the total mass rapier integrates follows the draw.
    let total: f64 = sim.rod_masses_kg().iter().sum();
    let want: f64 = p
        .rod_mass_factor
        .iter()
        .map(|f| f * cfg.robot.rod_mass_kg)
        .sum();
    assert!((total - want).abs() < 1e-4);
}

#[test]
fn a_delayed_command_holds_the_previous_one_for_the_delay_and_motors_run_at_their_speeds() {
    let cfg = SimConfig::default();
    let start = Simulator::settled_on(&cfg, 0).unwrap();
    let l0 = cfg.robot.nominal_rest_length_m();
    let target = [l0 - 0.1; CABLES];
    let travel =
        |sim: &Simulator| -> Vec<f64> { sim.rest_lengths().iter().map(|r| l0 - r).collect() };
    let mut nominal = start.clone();
    nominal.step_control(&target);
    // 0.15 m/s for the whole 0.1 s control step.
    assert!(travel(&nominal).iter().all(|d| (d - 0.015).abs() < 1e-9));
    let r = RandomizationConfig {
        latency_ms: [40.0, 40.0],
        motor_spread: 0.5,
        ..Default::default()
    };
    let p = Perturbation::draw(&r, 2);
    let mut sim = p.build(&start);
    sim.step_control(&target);
    // The first 40 ms the motors held nominal; then motor i ran 60 ms at f_i · 0.15 m/s.
    for (d, f) in travel(&sim).iter().zip(&p.motor_speed_factor) {
        assert!((d - 0.06 * 0.15 * f).abs() < 1e-9, "moved {d}, factor {f}");
    }
    // A control delay longer than the control step: nothing moves during the first step.
    let long = Perturbation::draw(
        &RandomizationConfig {
            latency_ms: [150.0, 150.0],
            ..Default::default()
        },
        2,
    );
    let mut sim = long.build(&start);
    sim.step_control(&target);
    assert!(travel(&sim).iter().all(|d| d.abs() < 1e-12));
    sim.step_control(&target);
    assert!(travel(&sim).iter().all(|d| (d - 0.05 * 0.15).abs() < 1e-9));
}
