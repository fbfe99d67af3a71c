//! Physical checks of the simulator: a structure at rest holds its shape, energy does not grow,
//! the hand-engineered gait rolls, observations are physical, rollouts are reproducible and
//! blow-ups are caught.

use rand::Rng;
use tt4_shared::controller::Controller;
use tt4_shared::controller::hand::{HandEngineered, LOOKUP, search_table};
use tt4_shared::cost::{CostParams, StepCost};
use tt4_shared::geometry::{self, BELT, CABLES_NODES, RODS_NODES};
use tt4_shared::obs::{OBS_NAMES, ObservationSpace, Observe};
use tt4_shared::params::SimConfig;
use tt4_shared::rollout::{Rollout, RolloutOptions};
use tt4_shared::seed::rollout_rng;
use tt4_shared::sim::Simulator;
use tt4_shared::state::{ACTION_DIM, STATE_DIM};
use tt4_shared::trajectory::Trajectory;

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn cost(cfg: &SimConfig) -> StepCost {
    StepCost {
        params: CostParams::default(),
        heading: [1.0, 0.0, 0.0],
        u_nominal: cfg.robot.nominal_rest_length_m(),
    }
}

#[test]
fn at_rest_the_structure_holds_its_shape_for_60_s() {
    let cfg = SimConfig::default();
    let mut sim = Simulator::settled_on(&cfg, 0).unwrap();
    let start = *sim.nodes();
    let nominal = [cfg.robot.nominal_rest_length_m(); ACTION_DIM];
    for _ in 0..600 {
        assert_eq!(sim.step_control(&nominal), None);
    }
    let drift = start
        .iter()
        .zip(sim.nodes())
        .map(|(a, b)| dist(*a, *b))
        .fold(0.0, f64::max);
    assert!(drift < 0.01, "node drift {drift} m");
    let mean = sim.tensions().iter().sum::<f64>() / 24.0;
    let t0 = cfg.robot.pretension_n;
    assert!(
        (mean - t0).abs() < 0.2 * t0,
        "mean tension {mean} N vs {t0} N"
    );
    assert_eq!(sim.ground_face(), 0);
}

#[test]
fn without_gravity_and_ground_energy_does_not_grow() {
    for damping in [0.0, 20.0] {
        let mut cfg = SimConfig::default();
        cfg.sim.gravity_m_per_s2 = 0.0;
        cfg.robot.cable_damping_ns_per_m = damping;
        // Far above the ground plane: nothing touches it.
        let mut nodes = geometry::jessen_nodes(cfg.robot.rod_length_m);
        for p in &mut nodes {
            p[2] += 50.0;
        }
        let mut sim = Simulator::with_nodes(&cfg, &nodes).unwrap();
        // Shortened rest lengths store elastic energy that sets the structure oscillating.
        let mut rest = [cfg.robot.nominal_rest_length_m(); ACTION_DIM];
        rest[0] -= 0.05;
        rest[13] -= 0.08;
        rest[21] -= 0.03;
        sim.set_rest_lengths(&rest);
        let e0 = sim.energy();
        let mut e_max = e0;
        for _ in 0..5000 {
            sim.step_physics();
            e_max = e_max.max(sim.energy());
        }
        assert!(
            sim.invalid().is_none(),
            "damping {damping}: {:?} at {} s, e0 {e0} e_max {e_max}",
            sim.invalid(),
            sim.time_s()
        );
        assert!(
            e_max <= e0 * 1.02,
            "damping {damping}: energy grew from {e0} to {e_max} J"
        );
        let e_end = sim.energy();
        if damping > 0.0 {
            assert!(e_end < 0.9 * e0, "damping dissipates: {e0} J -> {e_end} J");
        } else {
            assert!(
                e_end > 0.98 * e0,
                "undamped cables conserve energy: {e0} J -> {e_end} J"
            );
        }
    }
}

#[test]
fn hand_gait_rolls_from_every_belt_base() {
    let cfg = SimConfig::default();
    let obs = ObservationSpace::acc6();
    for base in BELT {
        let mut sim = Simulator::settled_on(&cfg, base).unwrap();
        let mut hand = HandEngineered::new(&cfg);
        let mut rng = rollout_rng(0, 0, base as u64, 0);
        let opts = RolloutOptions {
            steps: 600,
            obs_noise_std: 0.0,
        };
        let cost = cost(&cfg);
        let r = Rollout::new(&obs, &cost, opts).run(&mut sim, &mut hand, &mut rng);
        assert_eq!(r.invalid, None);
        assert!(r.transitions() >= 6, "base {base}: faces {:?}", r.faces);
        assert!(r.distance_m > 2.0, "base {base}: {} m", r.distance_m);
        // It follows the belt in rolling order.
        let i = BELT.iter().position(|&f| f == base).unwrap();
        assert_eq!(r.faces[1], BELT[(i + 1) % 6], "base {base}");
    }
}

#[test]
fn searched_lookup_table_matches_the_research_note() {
    let cfg = SimConfig::default();
    let found = search_table(&cfg).unwrap();
    assert_eq!(found.len(), 24, "{found:?}");
    for s in found {
        assert!(
            LOOKUP.contains(&(s.from, s.landed, s.cable)),
            "search found {s:?}, not in the note's table"
        );
    }
}

#[test]
fn observation_spaces_are_physical_at_rest() {
    let cfg = SimConfig::default();
    let sim = Simulator::settled_on(&cfg, 5).unwrap();
    let dims = [12, 6, 3, 12, 6, 3, 12, 18, 24, 24, 6, 6];
    for (name, dim) in OBS_NAMES.iter().zip(dims) {
        assert_eq!(ObservationSpace::parse(name).unwrap().dim(), dim, "{name}");
    }
    assert_eq!(ObservationSpace::parse("rods+motors").unwrap().dim(), 42);
    // The compass reads world +x along each rod axis: unit-free, and ±1 only along a rod.
    let mut compass = vec![0.0; 6];
    ObservationSpace::parse("compass")
        .unwrap()
        .observe(&sim, &mut compass);
    assert!(compass.iter().all(|c| c.abs() <= 1.0), "{compass:?}");
    assert!(compass.iter().any(|c| c.abs() > 0.1), "{compass:?}");
    let mut acc = vec![0.0; 12];
    ObservationSpace::parse("acc12")
        .unwrap()
        .observe(&sim, &mut acc);
    let mut grav = vec![0.0; 12];
    ObservationSpace::parse("gravity")
        .unwrap()
        .observe(&sim, &mut grav);
    for (a, g) in acc.iter().zip(&grav) {
        assert!((a - g).abs() < 1e-9, "at rest acc {a} vs gravity {g}");
    }
    // Projections of 9.81 m/s² up onto unit axes; the rod axes of this Jessen robot sit ~55° from
    // vertical, so each reading is well away from both zero and the full 9.81.
    let frames = tt4_shared::sim::sensors::sensing_axes(&sim);
    for (r, f) in frames.iter().enumerate() {
        assert!((acc[2 * r] - 9.81 * f.axis[2]).abs() < 1e-9);
        assert!(
            acc[2 * r].abs() > 1.0 && acc[2 * r].abs() < 9.0,
            "rod {r}: {}",
            acc[2 * r]
        );
    }
    let mut nograv = vec![0.0; 12];
    ObservationSpace::parse("acc12-nograv")
        .unwrap()
        .observe(&sim, &mut nograv);
    assert!(nograv.iter().all(|v| v.abs() < 1e-9));
    let mut rods = vec![0.0; 18];
    ObservationSpace::parse("rods")
        .unwrap()
        .observe(&sim, &mut rods);
    for r in 0..6 {
        let l = (rods[3 * r].powi(2) + rods[3 * r + 1].powi(2) + rods[3 * r + 2].powi(2)).sqrt();
        assert!(
            (l - cfg.robot.rod_length_m).abs() < 1e-5,
            "rod {r} length {l}"
        );
    }
    let mut motors = vec![0.0; 24];
    ObservationSpace::parse("motors")
        .unwrap()
        .observe(&sim, &mut motors);
    assert_eq!(&motors[..], &sim.rest_lengths()[..]);
    assert!(RODS_NODES.len() == 6 && CABLES_NODES.len() == 24);
}

#[test]
fn accelerometers_see_motion() {
    let cfg = SimConfig::default();
    let mut sim = Simulator::settled_on(&cfg, 0).unwrap();
    let mut u = [cfg.robot.nominal_rest_length_m(); ACTION_DIM];
    u[16] = cfg.robot.rest_length_min_m;
    for _ in 0..20 {
        sim.step_control(&u);
    }
    let mut acc = vec![0.0; 12];
    let mut grav = vec![0.0; 12];
    ObservationSpace::parse("acc12")
        .unwrap()
        .observe(&sim, &mut acc);
    ObservationSpace::parse("gravity")
        .unwrap()
        .observe(&sim, &mut grav);
    let diff: f64 = acc.iter().zip(&grav).map(|(a, g)| (a - g).abs()).sum();
    assert!(
        diff > 0.05,
        "a moving robot reads more than gravity: {diff}"
    );
}

/// A controller that draws everything from the rollout's noise: the seed decides the trajectory.
struct Jitter;
impl Controller for Jitter {
    fn name(&self) -> &str {
        "jitter"
    }
    fn act(&mut self, _t: usize, _x: &[f64], _o: &[f64], noise: &[f64], u: &mut [f64]) {
        for (ui, n) in u.iter_mut().zip(noise) {
            *ui = 0.55 + 0.08 * n;
        }
    }
}

#[test]
fn same_seed_gives_bit_identical_rollouts() {
    let cfg = SimConfig::default();
    let start = Simulator::settled_on(&cfg, 7).unwrap();
    let obs = ObservationSpace::parse("acc12").unwrap();
    let opts = RolloutOptions {
        steps: 100,
        obs_noise_std: 0.05,
    };
    let run = |seed: u64| {
        let mut sim = start.clone();
        let mut traj = Trajectory::zeros(100, obs.dim());
        let mut rng = rollout_rng(seed, 1, 2, 3);
        let cost = cost(&cfg);
        let s = Rollout::new(&obs, &cost, opts)
            .recording(traj.buffers())
            .run(&mut sim, &mut Jitter, &mut rng);
        (traj, s.final_com)
    };
    let (a, ca) = run(42);
    let (b, cb) = run(42);
    let (c, _) = run(43);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.x), bits(&b.x));
    assert_eq!(bits(&a.o), bits(&b.o));
    assert_eq!(bits(&a.u), bits(&b.u));
    assert_eq!(bits(&a.cost), bits(&b.cost));
    assert_eq!(ca.map(f64::to_bits), cb.map(f64::to_bits));
    assert_ne!(bits(&a.x), bits(&c.x));
    // A rebuilt (not cloned) start state reproduces too.
    let mut sim = Simulator::settled_on(&cfg, 7).unwrap();
    let mut traj = Trajectory::zeros(100, obs.dim());
    let mut rng = rollout_rng(42, 1, 2, 3);
    let cost = cost(&cfg);
    Rollout::new(&obs, &cost, opts)
        .recording(traj.buffers())
        .run(&mut sim, &mut Jitter, &mut rng);
    assert_eq!(bits(&traj.x), bits(&a.x));
    assert_eq!(a.x.len(), 100 * STATE_DIM);
}

#[test]
fn blow_ups_are_caught_and_named() {
    // Within every bound, and unstable all the same: the stiffest cables allowed, pretensioned
    // to the nominal rest length, on 10-g rods (√(k/m) dt ≈ 3 at 1 ms; explicit forces need < 2).
    let mut cfg = SimConfig::default();
    let k = tt4_shared::params::bounds::MAX_CABLE_STIFFNESS_N_PER_M;
    cfg.robot.pretension_n *= k / cfg.robot.cable_stiffness_n_per_m;
    cfg.robot.cable_stiffness_n_per_m = k;
    cfg.robot.rod_mass_kg = 0.01;
    cfg.sim.settle_s = 0.0;
    let mut sim = Simulator::settled_on(&cfg, 0).unwrap();
    let mut rng = rollout_rng(0, 0, 0, 0);
    let mut u = [0.0; ACTION_DIM];
    let mut reason = None;
    for _ in 0..50 {
        for v in u.iter_mut() {
            *v = rng.random_range(0.3..0.7);
        }
        reason = sim.step_control(&u);
        if reason.is_some() {
            break;
        }
    }
    let reason = reason.expect("0.1 MN/m cables on 10-g rods at 1 ms must blow up");
    assert!(!reason.describe().is_empty());
    let obs = ObservationSpace::parse("acc3").unwrap();
    let opts = RolloutOptions {
        steps: 10,
        obs_noise_std: 0.0,
    };
    let cost = cost(&cfg);
    let r = Rollout::new(&obs, &cost, opts).run(&mut sim, &mut Jitter, &mut rng);
    assert_eq!(
        r.invalid,
        Some(reason),
        "an invalid simulator stays invalid"
    );
    assert_eq!(r.steps, 0);
}

#[test]
fn unknown_names_and_bad_bases_are_rejected() {
    let e = ObservationSpace::parse("acc7").unwrap_err().to_string();
    assert!(e.contains("acc7"), "{e}");
    let e = ObservationSpace::parse("rods+sonar")
        .unwrap_err()
        .to_string();
    assert!(e.contains("sonar"), "{e}");
    let e = Simulator::settled_on(&SimConfig::default(), 1)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("base") && e.contains('1'), "{e}");
}

/// `acc6-prev` is what `acc6` read one control step earlier (the current readings at a start
/// state), so a policy can see the rods' rate of tilt.
#[test]
fn the_previous_readings_are_the_last_steps_acc6() {
    let cfg = SimConfig::default();
    let mut sim = Simulator::settled_on(&cfg, 0).unwrap();
    let both = ObservationSpace::parse("acc6+acc6-prev").unwrap();
    let mut o = [0.0; 12];
    both.observe(&sim, &mut o);
    assert_eq!(
        o[..6],
        o[6..],
        "at a start state the previous readings are the current ones"
    );
    let mut hand = HandEngineered::new(&cfg);
    let (mut x, mut u) = ([0.0; STATE_DIM], [0.0; ACTION_DIM]);
    let mut before = [0.0; 12];
    let mut changed = 0;
    for t in 0..100 {
        both.observe(&sim, &mut before);
        sim.write_state(&mut x);
        hand.act(t, &x, &before[..6], &[0.0; ACTION_DIM], &mut u);
        sim.step_control(&u);
        both.observe(&sim, &mut o);
        assert_eq!(o[6..], before[..6], "step {t}");
        changed += (o[..6] != o[6..]) as usize;
    }
    assert!(
        changed > 50,
        "the readings move while the gait rolls: {changed} of 100 steps"
    );
}
