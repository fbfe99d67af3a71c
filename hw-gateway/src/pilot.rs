//! What drives the robot from a sensor frame: the [`Pilot`] interface, the observation built from
//! the frame, and the global MLP policy as a pilot (from a file, or following the cluster).
//!
//! The gateway has no 96-d state, only the frame: so a pilot sees the frame and the observation,
//! and only the observation blocks the robot can measure exist here: `acc6`, `acc3` (the rod-axis
//! specific force, identical to [`tt4_shared::obs`]), `motors` (the encoders) and `command` (the
//! last command the gateway sent, which it knows without a sensor).

use crate::protocol::SensorFrame;
use anyhow::{Context, Result, bail};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use tt4_shared::controller::Controller;
use tt4_shared::controller::policy::PolicyController;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::obs::{ObsBlock, ObservationSpace};
use tt4_shared::state::{ACTION_DIM, CABLES};

/// What a pilot wants this cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decision {
    /// Send the targets it wrote (after the safety clamp).
    Command,
    /// It cannot act (e.g. no policy yet): RELAX the robot.
    Relax,
}

/// A controller running on sensor frames at the cycle rate.
pub trait Pilot: Send {
    /// A short name for reports.
    fn name(&self) -> &str;
    /// The observation space the gateway builds for [`Pilot::act`].
    fn obs_space(&self) -> &ObservationSpace;
    /// Forgets internal state: called when the link comes back after a RELAX.
    fn reset(&mut self) {}
    /// Writes raw motor targets (rest lengths, m) for cycle `t` (counted since the link came up).
    fn act(
        &mut self,
        t: u64,
        frame: &SensorFrame,
        obs: &[f64],
        u: &mut [f64; ACTION_DIM],
    ) -> Decision;
    /// The policy version it runs, if it runs a policy.
    fn policy_version(&self) -> Option<u64> {
        None
    }
    /// Replaces the policy parameters (flat layout of [`MlpPolicy::flat_params`]).
    fn update_policy(&mut self, version: u64, _params: &[f32]) -> Result<()> {
        bail!(
            "pilot {} runs no policy (version {version} offered)",
            self.name()
        )
    }
}

/// Builds an observation from a sensor frame.
#[derive(Clone, Debug)]
pub struct ObsBuilder {
    space: ObservationSpace,
}

/// Rods of the `acc3` block ([`tt4_shared::obs`]: one rod of each orthogonal pair).
const ACC3_RODS: [usize; 3] = [0, 2, 4];

impl ObsBuilder {
    /// Fails for spaces with a block the robot does not measure.
    pub fn new(space: ObservationSpace) -> Result<Self> {
        for b in space.blocks() {
            if !matches!(
                b,
                ObsBlock::Acc6 { gravity: true }
                    | ObsBlock::Acc3 { gravity: true }
                    | ObsBlock::Motors
                    | ObsBlock::Command
            ) {
                bail!(
                    "observation space {:?}: the robot measures only acc6, acc3 and motors, \
                     and the gateway knows its command \
                     (block {b:?} needs the simulator's state)",
                    space.name()
                );
            }
        }
        Ok(Self { space })
    }

    pub fn dim(&self) -> usize {
        self.space.dim()
    }

    pub fn space(&self) -> &ObservationSpace {
        &self.space
    }

    /// Writes the observation of `frame` into `out` (length [`Self::dim`]). `last_command` is
    /// the command sent on the previous cycle; without one (the first cycle, or after a RELAX)
    /// the `command` block reads the encoders, as the simulator's does at a rollout's start.
    pub fn build(
        &self,
        frame: &SensorFrame,
        last_command: Option<&[f32; ACTION_DIM]>,
        out: &mut [f64],
    ) {
        assert_eq!(out.len(), self.dim(), "observation buffer");
        let mut i = 0;
        for &b in self.space.blocks() {
            match b {
                ObsBlock::Acc6 { .. } => {
                    for &a in &frame.acc {
                        out[i] = a as f64;
                        i += 1;
                    }
                }
                ObsBlock::Acc3 { .. } => {
                    for r in ACC3_RODS {
                        out[i] = frame.acc[r] as f64;
                        i += 1;
                    }
                }
                ObsBlock::Motors => {
                    for (o, &e) in out[i..i + CABLES].iter_mut().zip(&frame.encoders) {
                        *o = e as f64;
                    }
                    i += CABLES;
                }
                ObsBlock::Command => {
                    let held = last_command.unwrap_or(&frame.encoders);
                    for (o, &c) in out[i..i + CABLES].iter_mut().zip(held) {
                        *o = c as f64;
                    }
                    i += CABLES;
                }
                _ => unreachable!("rejected by ObsBuilder::new"),
            }
        }
    }
}

/// The action noise the gateway samples a policy with unless told otherwise (units of the
/// policy's σ; why, in [`tt4_shared::evaluation::DEFAULT_ACTION_NOISE`]).
pub use tt4_shared::evaluation::DEFAULT_ACTION_NOISE;

/// The global policy as on evaluation ([`PolicyController`]): its mean action f_θ(o), or with
/// action noise s > 0 a sample f_θ(o) + s·σ·ε, ε white from the pilot's own seeded stream.
pub struct PolicyPilot {
    /// `policy`, or `policy sampled at s σ`: the report says how it ran.
    name: String,
    space: ObservationSpace,
    controller: PolicyController,
    action_noise: f64,
    rng: ChaCha8Rng,
    noise: [f64; ACTION_DIM],
    /// None until the first version arrives (following a run that has not published yet).
    version: Option<u64>,
}

impl PolicyPilot {
    /// A pilot running `policy`'s mean action (from a file: version 0).
    pub fn new(policy: MlpPolicy) -> Result<Self> {
        Self::with_noise(policy, 0.0, 0)
    }

    /// A pilot sampling `policy` with `action_noise` times its σ, white noise from `seed`.
    pub fn with_noise(policy: MlpPolicy, action_noise: f64, seed: u64) -> Result<Self> {
        if !(action_noise.is_finite() && action_noise >= 0.0) {
            bail!("action noise {action_noise}: must be ≥ 0 (units of the policy's σ)");
        }
        if policy.action_dim() != ACTION_DIM {
            bail!(
                "policy writes {} commands, but the robot has {ACTION_DIM} motors",
                policy.action_dim()
            );
        }
        let space = policy.obs_space().clone();
        let name = if action_noise > 0.0 {
            format!("policy sampled at {action_noise} σ")
        } else {
            "policy".into()
        };
        Ok(Self {
            name,
            space,
            controller: PolicyController::with_noise(policy, action_noise),
            action_noise,
            rng: ChaCha8Rng::seed_from_u64(seed),
            noise: [0.0; ACTION_DIM],
            version: Some(0),
        })
    }

    /// A pilot for the run's architecture that RELAXes until [`Pilot::update_policy`], then
    /// samples each version as [`PolicyPilot::with_noise`] does.
    pub fn awaiting(
        space: &ObservationSpace,
        hidden: &[usize],
        action_noise: f64,
        seed: u64,
    ) -> Result<Self> {
        let policy = MlpPolicy::new(space.clone(), hidden, ACTION_DIM, 0);
        let mut pilot = Self::with_noise(policy, action_noise, seed)?;
        pilot.version = None;
        Ok(pilot)
    }

    pub fn policy(&self) -> &MlpPolicy {
        self.controller.policy()
    }
}

impl Pilot for PolicyPilot {
    fn name(&self) -> &str {
        &self.name
    }

    fn obs_space(&self) -> &ObservationSpace {
        &self.space
    }

    fn act(
        &mut self,
        t: u64,
        _frame: &SensorFrame,
        obs: &[f64],
        u: &mut [f64; ACTION_DIM],
    ) -> Decision {
        if self.version.is_none() {
            return Decision::Relax;
        }
        if self.action_noise > 0.0 {
            for n in self.noise.iter_mut() {
                *n = self.rng.sample(StandardNormal);
            }
        }
        // The policy reads no state: only the simulator's rollouts have one.
        self.controller.act(t as usize, &[], obs, &self.noise, u);
        Decision::Command
    }

    fn policy_version(&self) -> Option<u64> {
        self.version
    }

    fn update_policy(&mut self, version: u64, params: &[f32]) -> Result<()> {
        let mut policy = self.controller.policy().clone();
        policy
            .load_flat(params)
            .with_context(|| format!("policy version {version}"))?;
        // σ is among the parameters: the controller recomputes it.
        self.controller = PolicyController::with_noise(policy, self.action_noise);
        self.version = Some(version);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::emulator::read_sensors;
    use crate::protocol::Header;
    use tt4_shared::mlp::MlpScratch;
    use tt4_shared::obs::Observe;
    use tt4_shared::params::SimConfig;
    use tt4_shared::sim::Simulator;

    #[test]
    fn frame_observations_equal_the_simulators_for_every_measurable_space() {
        let config = SimConfig::default();
        let mut sim = Simulator::settled_on(&config, 5).unwrap();
        let mut u = [config.robot.nominal_rest_length_m(); ACTION_DIM];
        u[3] = 0.3;
        u[4] = 5.0;
        for _ in 0..5 {
            sim.step_control(&u);
        }
        let acc6 = ObservationSpace::acc6();
        let (acc, encoders) = read_sensors(&sim, &acc6);
        let frame = SensorFrame {
            header: Header::default(),
            acc,
            encoders,
            status: 0,
            battery_v: 12.0,
        };
        // What the gateway sent last: the simulator's last command, window-clamped (u[4] is not).
        let sent: [f32; ACTION_DIM] = sim.motors().commanded().map(|c| c as f32);
        assert!(sent[4] < 1.0 && (sent[3] - 0.3).abs() < 1e-6, "{sent:?}");
        for name in [
            "acc6",
            "acc3",
            "motors",
            "acc6+motors",
            "motors+acc3",
            "acc6+command",
        ] {
            let space = ObservationSpace::parse(name).unwrap();
            let mut want = vec![0.0; space.dim()];
            space.observe(&sim, &mut want);
            let builder = ObsBuilder::new(space).unwrap();
            let mut got = vec![0.0; builder.dim()];
            builder.build(&frame, Some(&sent), &mut got);
            for (g, w) in got.iter().zip(&want) {
                // The frame carries f32.
                assert!(
                    (g - w).abs() <= 1e-6 * w.abs().max(1.0),
                    "{name}: {got:?} vs {want:?}"
                );
            }
        }
        for name in ["rods", "gravity", "acc12", "acc6-nograv", "acc6+compass"] {
            let err = ObsBuilder::new(ObservationSpace::parse(name).unwrap()).unwrap_err();
            assert!(err.to_string().contains("measures only"), "{name}: {err}");
        }
        // Before the first command (and after a RELAX) the command block reads the encoders,
        // as a rollout's first observation reads the start rest lengths.
        let builder = ObsBuilder::new(ObservationSpace::parse("command").unwrap()).unwrap();
        let mut got = vec![0.0; builder.dim()];
        builder.build(&frame, None, &mut got);
        assert_eq!(got, frame.encoders.map(f64::from).to_vec());
    }

    /// A frame whose contents the policy pilot ignores (it reads the observation).
    fn idle_frame() -> SensorFrame {
        SensorFrame {
            header: Header::default(),
            acc: [0.0; 6],
            encoders: [0.6; ACTION_DIM],
            status: 0,
            battery_v: 12.0,
        }
    }

    #[test]
    fn an_awaiting_policy_pilot_relaxes_until_its_first_version() {
        let mut p = PolicyPilot::awaiting(&ObservationSpace::acc6(), &[8], 0.0, 0).unwrap();
        let frame = idle_frame();
        let mut u = [0.0; ACTION_DIM];
        assert_eq!(p.act(0, &frame, &[0.0; 6], &mut u), Decision::Relax);
        let source = MlpPolicy::new(ObservationSpace::acc6(), &[8], ACTION_DIM, 4);
        assert!(p.update_policy(1, &source.flat_params()[1..]).is_err());
        p.update_policy(7, source.flat_params()).unwrap();
        assert_eq!(p.policy_version(), Some(7));
        assert_eq!(p.act(1, &frame, &[0.0; 6], &mut u), Decision::Command);
        let mut want = [0.0; ACTION_DIM];
        source.forward(&[0.0; 6], &mut MlpScratch::new(&source, 1), &mut want);
        assert_eq!(u, want);
    }

    #[test]
    fn a_noisy_policy_pilot_samples_around_its_mean_from_its_seed_alone() {
        let mut policy = MlpPolicy::new(ObservationSpace::acc6(), &[8], ACTION_DIM, 4);
        policy.set_variance(&[1e-4; ACTION_DIM]);
        let frame = idle_frame();
        let obs = [0.5, -1.0, 9.0, 0.0, 2.0, -3.0];
        let mut mean = [0.0; ACTION_DIM];
        policy.forward(&obs, &mut MlpScratch::new(&policy, 1), &mut mean);
        let run = |scale: f64, seed: u64| {
            let mut p = PolicyPilot::with_noise(policy.clone(), scale, seed).unwrap();
            (0..50)
                .map(|t| {
                    let mut u = [0.0; ACTION_DIM];
                    assert_eq!(p.act(t, &frame, &obs, &mut u), Decision::Command);
                    u
                })
                .collect::<Vec<_>>()
        };
        assert!(run(0.0, 3).iter().all(|u| *u == mean));
        let a = run(0.5, 3);
        assert_eq!(a, run(0.5, 3));
        assert_ne!(a, run(0.5, 4));
        // 0.5 σ with σ = 0.01 m: the sample std over 50 × 24 deviations is 5 mm.
        let dev: Vec<f64> = a
            .iter()
            .flat_map(|u| u.iter().zip(&mean).map(|(x, m)| x - m))
            .collect();
        let std = (dev.iter().map(|d| d * d).sum::<f64>() / dev.len() as f64).sqrt();
        assert!((std - 0.005).abs() < 0.0005, "std {std}");
        assert!(PolicyPilot::with_noise(policy.clone(), -0.1, 0).is_err());
        assert!(PolicyPilot::with_noise(policy, f64::NAN, 0).is_err());
    }
}
