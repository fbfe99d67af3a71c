//! Running a controller on a simulator for T control steps, recording X (T × 96), U (T × 24),
//! O (T × dO) and the cost (T) straight into caller-provided buffers (for the cluster: a loaned
//! shared-memory sample).
//!
//! Convention: row t holds x_t (the state before step t), o_t, the applied action u_t (the targets
//! after clamping to the rest-length window) and cost_t = l(x_t, u_t).
//!
//! Randomized rollouts ([`Rollout::on_robot`], [`sample_into_randomized`]) run a robot made by a
//! [`Perturbation`] and corrupt o_t with its [`SensorModel`] (bias, then noise from the
//! perturbation's own stream, then the `obs_noise_std` noise of the rollout stream as always);
//! with control delay the command u_t acts d after t. With randomization off they are the plain
//! rollouts, to the bit.

use crate::controller::Controller;
use crate::cost::StepCost;
use crate::geometry;
use crate::obs::{ObservationSpace, Observe};
use crate::randomization::{Perturbation, RandomizationConfig, SensorModel};
use crate::sim::Simulator;
use crate::sim::start::HEADING;
use crate::state::{ACTION_DIM, STATE_DIM};
use crate::trajectory::{Invalid, TrajectoryBuffers};
use rand::Rng;
use rand_distr::StandardNormal;

/// What a rollout did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RolloutSummary {
    /// Control steps completed.
    pub steps: usize,
    /// CoM displacement along the heading (m).
    pub distance_m: f64,
    /// CoM displacement across it (m, to the left: ẑ × heading).
    pub lateral_m: f64,
    /// Closed faces stood on, in order, without repeats in a row (the start face first).
    pub faces: Vec<usize>,
    /// Final CoM (m, world).
    pub final_com: [f64; 3],
    /// Why the rollout blew up, if it did (later rows are zero).
    pub invalid: Option<Invalid>,
}

impl RolloutSummary {
    /// Number of closed-face transitions.
    pub fn transitions(&self) -> usize {
        self.faces.len().saturating_sub(1)
    }
}

/// Options of one rollout.
#[derive(Clone, Copy, Debug)]
pub struct RolloutOptions {
    pub steps: usize,
    /// Standard deviation of additive Gaussian sensor noise on the observation.
    pub obs_noise_std: f64,
}

/// One rollout's setting: what the controller sees (`obs`, through a robot's sensor model when
/// [`Rollout::on_robot`]), how it is scored, how long, where it records
/// ([`Rollout::recording`]) and who watches ([`Rollout::observed`]). [`Rollout::run`] runs it:
/// the one way every sampler, evaluation, study and picture runs a controller.
pub struct Rollout<'a> {
    obs: &'a ObservationSpace,
    cost: &'a StepCost,
    opts: RolloutOptions,
    sensors: Option<SensorModel>,
    out: Option<TrajectoryBuffers<'a>>,
    observe: Option<&'a mut Observer<'a>>,
}

/// What watches a rollout: called with (t, the simulator at time t control steps).
pub type Observer<'a> = dyn FnMut(usize, &Simulator) + 'a;

impl<'a> Rollout<'a> {
    /// `opts.steps` control steps seen through `obs` and scored by `cost`, recording nothing.
    pub fn new(obs: &'a ObservationSpace, cost: &'a StepCost, opts: RolloutOptions) -> Self {
        Self {
            obs,
            cost,
            opts,
            sensors: None,
            out: None,
            observe: None,
        }
    }

    /// On a robot made by `perturbation` ([`Perturbation::build`]): its sensor bias and noise
    /// on every sensed observation channel.
    pub fn on_robot(mut self, perturbation: &Perturbation) -> Self {
        self.sensors = Some(perturbation.sensors_of(self.obs));
        self
    }

    /// Writes the trajectory into `out`.
    pub fn recording(mut self, out: TrajectoryBuffers<'a>) -> Self {
        self.out = Some(out);
        self
    }

    /// Calls `observe(t, sim)` on the state at time t control steps: once at the start (t = 0)
    /// and after every completed step (t = 1, 2, …), so a viewer sees what the rollout saw.
    pub fn observed(mut self, observe: &'a mut Observer<'a>) -> Self {
        self.observe = Some(observe);
        self
    }

    /// Runs `controller` on `sim`, drawing its noise from `rng`.
    pub fn run(
        self,
        sim: &mut Simulator,
        controller: &mut dyn Controller,
        rng: &mut impl Rng,
    ) -> RolloutSummary {
        let Rollout {
            obs,
            cost,
            opts,
            mut sensors,
            mut out,
            mut observe,
        } = self;
        let mut observe = |t: usize, sim: &Simulator| {
            if let Some(f) = observe.as_mut() {
                f(t, sim);
            }
        };
        let dim_o = obs.dim();
        let mut x = [0.0; STATE_DIM];
        let mut u = [0.0; ACTION_DIM];
        let mut noise = [0.0; ACTION_DIM];
        let mut o = vec![0.0; dim_o];
        let start = sim.com();
        let mut faces = vec![sim.ground_face()];
        let (lo, hi) = (
            sim.config().robot.rest_length_min_m,
            sim.config().robot.rest_length_max_m,
        );
        controller.reset();
        let mut steps = 0;
        let mut invalid = sim.invalid();
        if let Some(b) = out.as_mut() {
            assert_eq!(b.x.len(), opts.steps * STATE_DIM, "x buffer");
            assert_eq!(b.u.len(), opts.steps * ACTION_DIM, "u buffer");
            assert_eq!(b.o.len(), opts.steps * dim_o, "o buffer");
            assert_eq!(b.cost.len(), opts.steps, "cost buffer");
            b.x.fill(0.0);
            b.u.fill(0.0);
            b.o.fill(0.0);
            b.cost.fill(0.0);
        }
        observe(0, sim);
        sim.write_state(&mut x);
        let cost = &cost.at_start(&x);
        while steps < opts.steps && invalid.is_none() {
            let t = steps;
            sim.write_state(&mut x);
            obs.observe(sim, &mut o);
            if let Some(s) = sensors.as_mut() {
                s.corrupt(&mut o);
            }
            crate::obs::add_noise(&mut o, opts.obs_noise_std, rng);
            for n in noise.iter_mut() {
                *n = rng.sample(StandardNormal);
            }
            controller.act(t, &x, &o, &noise, &mut u);
            for v in u.iter_mut() {
                *v = if v.is_finite() { v.clamp(lo, hi) } else { lo };
            }
            let c = cost.value(&x, &u);
            if let Some(b) = out.as_mut() {
                b.x[t * STATE_DIM..(t + 1) * STATE_DIM].copy_from_slice(&x);
                b.u[t * ACTION_DIM..(t + 1) * ACTION_DIM].copy_from_slice(&u);
                b.o[t * dim_o..(t + 1) * dim_o].copy_from_slice(&o);
                b.cost[t] = c;
            }
            invalid = sim.step_control(&u);
            steps += 1;
            observe(steps, sim);
            let face = sim.ground_face();
            if geometry::is_closed(face) && faces.last() != Some(&face) {
                faces.push(face);
            }
        }
        let end = sim.com();
        RolloutSummary {
            steps,
            distance_m: geometry::dot(geometry::sub(end, start), HEADING),
            lateral_m: geometry::dot(geometry::sub(end, start), [-HEADING[1], HEADING[0], 0.0]),
            faces,
            final_com: end,
            invalid,
        }
    }
}

/// Identity of one rollout; its random stream is derived from these four numbers only, so results
/// do not depend on which process ran it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SampleId {
    pub run_seed: u64,
    pub iteration: u64,
    pub condition: u64,
    pub sample: u64,
}

impl SampleId {
    /// The seed of the rollout's own random stream (exploration and `obs_noise_std` noise).
    pub fn rollout_seed(&self) -> u64 {
        crate::seed::rollout_seed(self.run_seed, self.iteration, self.condition, self.sample)
    }

    /// The seed its randomized robot is drawn from: a stream distinct from the rollout's.
    pub fn perturbation_seed(&self) -> u64 {
        crate::seed::perturbation_seed(self.rollout_seed())
    }
}

/// One training sample: a copy of the settled start state `start`, driven by `controller` as
/// `rollout` says, its noise from the sample's own stream.
pub fn sample_into(
    start: &Simulator,
    controller: &mut dyn Controller,
    rollout: Rollout<'_>,
    id: SampleId,
) -> RolloutSummary {
    let mut sim = start.clone();
    let mut rng = crate::seed::rollout_rng(id.run_seed, id.iteration, id.condition, id.sample);
    rollout.run(&mut sim, controller, &mut rng)
}

/// What [`sample_into_randomized`] rolled: the summary, the robot, and the wall time it spent
/// re-settling the drawn robot (zero when the draw leaves the statics alone) and rolling out.
#[derive(Clone, Debug)]
pub struct RandomizedSample {
    pub summary: RolloutSummary,
    pub robot: Perturbation,
    pub settle: std::time::Duration,
    pub rollout: std::time::Duration,
}

/// [`sample_into`] on the robot drawn from `randomization` for this sample
/// ([`SampleId::perturbation_seed`]), so the robot depends on the sample alone, never on which
/// worker ran it. With randomization off this is [`sample_into`].
pub fn sample_into_randomized(
    start: &Simulator,
    controller: &mut dyn Controller,
    rollout: Rollout<'_>,
    id: SampleId,
    randomization: &RandomizationConfig,
) -> RandomizedSample {
    let started = std::time::Instant::now();
    if randomization.is_off() {
        return RandomizedSample {
            summary: sample_into(start, controller, rollout, id),
            robot: Perturbation::none(),
            settle: std::time::Duration::ZERO,
            rollout: started.elapsed(),
        };
    }
    let robot = Perturbation::draw(randomization, id.perturbation_seed());
    let mut sim = robot.build(start);
    let settle = started.elapsed();
    let mut rng = crate::seed::rollout_rng(id.run_seed, id.iteration, id.condition, id.sample);
    let summary = rollout.on_robot(&robot).run(&mut sim, controller, &mut rng);
    RandomizedSample {
        summary,
        robot,
        settle,
        rollout: started.elapsed() - settle,
    }
}
