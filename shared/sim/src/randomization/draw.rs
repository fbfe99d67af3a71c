//! One concrete perturbed robot ([`Perturbation`]), drawn from a seed alone, and the sensor model
//! of a rollout on it ([`SensorModel`]).
//!
//! Streams: the seed keys a ChaCha8 generator; stream 0 draws the robot, stream 1 the sensor
//! biases, stream 2 the per-step sensor noise, stream 3 + 4r the per-command link jitter of the
//! robot's r-th run. Every uniform is drawn whether its range is zero
//! or not, in a fixed order, so switching one range on never changes the draws of another, and
//! the biases of d sensed channels are the first d of a longer draw (the emulator's 30 channels,
//! IMUs then encoders, are exactly what an `acc6` or `acc6+motors` policy sees). Each sensed
//! channel's bias is its uniform draw times its kind's bound: `encoder_bias_m` for the encoders
//! (the `motors` block), `sensor_bias` for every other sensor.

use super::RandomizationConfig;
use crate::obs::{ObservationSpace, Sensed};
use crate::sim::Simulator;
use crate::sim::link::{DelayJitter, JitterModel};
use crate::state::{CABLES, RODS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::Serialize;

const ROBOT_STREAM: u64 = 0;
const BIAS_STREAM: u64 = 1;
const NOISE_STREAM: u64 = 2;
const JITTER_STREAM: u64 = 3;

/// The robot of one rollout: every randomized quantity, drawn.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Perturbation {
    /// The seed everything below was drawn from.
    pub seed: u64,
    /// Physical rest length minus encoder reading of each cable, as a fraction of the nominal
    /// rest length.
    pub rest_offset_fraction: [f64; CABLES],
    /// Each motor's speed as a factor of `robot.motor_speed_m_per_s`.
    pub motor_speed_factor: [f64; CABLES],
    /// Each rod's mass as a factor of `robot.rod_mass_kg`.
    pub rod_mass_factor: [f64; RODS],
    /// Ground friction coefficient; `None` keeps `sim.friction`.
    pub friction: Option<f64>,
    /// Cable stiffness and damping as factors of the robot's.
    pub stiffness_factor: f64,
    pub damping_factor: f64,
    /// Control delay (ms), applied at physics-step resolution.
    pub latency_ms: f64,
    /// Each command's extra delay on top of it ([`crate::sim::link`]).
    pub latency_jitter: JitterModel,
    /// Which run of this robot (0: the first): keys the jitter's stream, so repeated runs of
    /// one robot see different jitter ([`Perturbation::run`]).
    pub run: u64,
    /// Sensor noise std and bias bound (observation units); biases come from
    /// [`Perturbation::sensor_bias`].
    pub sensor_noise_std: f64,
    pub sensor_bias_bound: f64,
    /// Encoder noise std and bias bound (m).
    pub encoder_noise_std_m: f64,
    pub encoder_bias_bound_m: f64,
    /// Settling time after a change of statics (s).
    pub settle_s: f64,
}

fn symmetric(rng: &mut ChaCha8Rng, spread: f64) -> f64 {
    spread * rng.random_range(-1.0..=1.0)
}

fn between(rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

impl Perturbation {
    /// The nominal robot: nothing perturbed.
    pub fn none() -> Self {
        Self::draw(&RandomizationConfig::default(), 0)
    }

    /// Draws the robot of `config` from `seed` (reproducible from the seed alone).
    pub fn draw(config: &RandomizationConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(ROBOT_STREAM);
        let rest_offset_fraction = std::array::from_fn(|_| symmetric(&mut rng, config.asymmetry));
        let motor_speed_factor =
            std::array::from_fn(|_| 1.0 + symmetric(&mut rng, config.motor_spread));
        let rod_mass_factor = std::array::from_fn(|_| 1.0 + symmetric(&mut rng, config.rod_mass));
        let mu = between(&mut rng, config.friction.unwrap_or([0.0, 0.0]));
        let stiffness_factor = 1.0 + symmetric(&mut rng, config.stiffness);
        let damping_factor = 1.0 + symmetric(&mut rng, config.damping);
        let latency_ms = between(&mut rng, config.latency_ms);
        Self {
            seed,
            rest_offset_fraction,
            motor_speed_factor,
            rod_mass_factor,
            friction: config.friction.map(|_| mu),
            stiffness_factor,
            damping_factor,
            latency_ms,
            latency_jitter: config.jitter(),
            run: 0,
            sensor_noise_std: config.sensor_noise_std,
            sensor_bias_bound: config.sensor_bias,
            encoder_noise_std_m: config.encoder_noise_std_m,
            encoder_bias_bound_m: config.encoder_bias_m,
            settle_s: config.settle_s,
        }
    }

    /// The same robot for its `run`-th run: the same body, motors and sensors, another draw of
    /// the link's jitter.
    pub fn run(&self, run: u64) -> Self {
        Self {
            run,
            ..self.clone()
        }
    }

    /// True when the robot's statics differ from the nominal one (rest lengths, masses or cable
    /// stiffness): its nominal settled state is then not at rest.
    pub fn changes_statics(&self) -> bool {
        self.rest_offset_fraction.iter().any(|&a| a != 0.0)
            || self.rod_mass_factor.iter().any(|&f| f != 1.0)
            || self.stiffness_factor != 1.0
    }

    /// Physical − encoder rest length of each cable (m) for a robot of nominal rest length
    /// `nominal_m`.
    pub fn rest_offsets_m(&self, nominal_m: f64) -> [f64; CABLES] {
        self.rest_offset_fraction.map(|a| a * nominal_m)
    }

    /// Makes `sim` this robot, in place: masses, friction, cables, motors and control delay. The
    /// state is not settled again (see [`Perturbation::build`]).
    pub fn apply(&self, sim: &mut Simulator) {
        let robot = sim.config().robot.clone();
        sim.set_rest_offsets_m(&self.rest_offsets_m(robot.nominal_rest_length_m()));
        sim.set_motor_speed_factors(&self.motor_speed_factor);
        sim.set_rod_masses_kg(&self.rod_mass_factor.map(|f| robot.rod_mass_kg * f));
        if let Some(mu) = self.friction {
            sim.set_friction(mu);
        }
        sim.scale_cables(self.stiffness_factor, self.damping_factor);
        sim.set_control_delay_ms(self.latency_ms);
        let stream = JITTER_STREAM + 4 * self.run;
        let jitter = DelayJitter::new(self.latency_jitter, self.seed, stream);
        sim.set_delay_jitter(Some(jitter));
    }

    /// A copy of the settled state `start` made this robot; if its statics changed it settles
    /// for `settle_s` with its motors held, so the rollout starts at rest on its own statics.
    pub fn build(&self, start: &Simulator) -> Simulator {
        let mut sim = start.clone();
        self.apply(&mut sim);
        if self.changes_statics() && self.settle_s > 0.0 {
            sim.settle(self.settle_s);
        }
        sim
    }

    /// The biases of `dim` channels of the robot's sensors other than its encoders (the IMUs:
    /// the first `dim` of [`Perturbation::sensors_of`]'s for an `acc6…` space).
    pub fn sensor_bias(&self, dim: usize) -> Vec<f64> {
        self.biases(&vec![Sensed::Other; dim])
    }

    /// Each channel's bias: its uniform draw, in channel order, times its kind's bound.
    fn biases(&self, kinds: &[Sensed]) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(BIAS_STREAM);
        kinds
            .iter()
            .map(|kind| symmetric(&mut rng, self.bias_bound(*kind)))
            .collect()
    }

    fn bias_bound(&self, kind: Sensed) -> f64 {
        match kind {
            Sensed::Encoder => self.encoder_bias_bound_m,
            Sensed::Other => self.sensor_bias_bound,
        }
    }

    fn noise_std(&self, kind: Sensed) -> f64 {
        match kind {
            Sensed::Encoder => self.encoder_noise_std_m,
            Sensed::Other => self.sensor_noise_std,
        }
    }

    /// The sensor model of one rollout observing `obs` (or of the emulated robot's frame,
    /// `acc6+motors`): bias and noise on the channels a sensor reads
    /// ([`ObservationSpace::sensed_channels`]), drawn for them in order, so that `acc6+command`
    /// sees the bias of the robot's six IMUs and its command is exact.
    pub fn sensors_of(&self, obs: &ObservationSpace) -> SensorModel {
        let sensed = obs.sensed_channels();
        let kinds: Vec<Sensed> = sensed.iter().map(|c| c.1).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(NOISE_STREAM);
        SensorModel {
            bias: self.biases(&kinds),
            noise_std: kinds.iter().map(|&k| self.noise_std(k)).collect(),
            channels: sensed.iter().map(|c| c.0).collect(),
            rng,
        }
    }
}

/// Bias and per-step noise on the observations of one rollout (or of an emulated robot's
/// sensors). The noise has its own stream, so the rollout's exploration noise is the same with
/// and without it.
#[derive(Clone, Debug)]
pub struct SensorModel {
    /// Bias and noise std of each sensed channel, in the order of `channels`.
    bias: Vec<f64>,
    noise_std: Vec<f64>,
    /// The observation entries a sensor reads (increasing).
    channels: Vec<usize>,
    rng: ChaCha8Rng,
}

impl SensorModel {
    /// Adds the bias and one step of noise to the sensed channels of `o` (those it has).
    pub fn corrupt(&mut self, o: &mut [f64]) {
        for (&c, b) in self.channels.iter().zip(&self.bias) {
            if let Some(v) = o.get_mut(c) {
                *v += b;
            }
        }
        for (&c, &std) in self.channels.iter().zip(&self.noise_std) {
            if let Some(v) = o.get_mut(c).filter(|_| std > 0.0) {
                *v += std * self.rng.sample::<f64, _>(StandardNormal);
            }
        }
    }

    pub fn bias(&self) -> &[f64] {
        &self.bias
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wide() -> RandomizationConfig {
        RandomizationConfig {
            asymmetry: 0.05,
            motor_spread: 0.3,
            rod_mass: 0.1,
            friction: Some([0.6, 1.2]),
            stiffness: 0.2,
            damping: 0.5,
            sensor_noise_std: 0.1,
            sensor_bias: 0.2,
            encoder_noise_std_m: 0.001,
            encoder_bias_m: 0.002,
            latency_ms: [20.0, 80.0],
            latency_jitter_ms: 3.0,
            latency_spike: 0.01,
            latency_spike_ms: [0.0, 100.0],
            settle_s: 1.0,
        }
    }

    #[test]
    fn a_draw_is_reproducible_from_its_seed_alone_and_differs_across_seeds() {
        let c = wide();
        let a = Perturbation::draw(&c, 42);
        assert_eq!(a, Perturbation::draw(&c.clone(), 42));
        assert_eq!(
            a.sensor_bias(30),
            Perturbation::draw(&c, 42).sensor_bias(30)
        );
        let b = Perturbation::draw(&c, 43);
        assert_ne!(a.rest_offset_fraction, b.rest_offset_fraction);
        assert_ne!(a.motor_speed_factor, b.motor_speed_factor);
        assert_ne!(a.latency_ms, b.latency_ms);
        assert_ne!(a.sensor_bias(6), b.sensor_bias(6));
        // Within the ranges, and actually spread over them.
        assert!(a.rest_offset_fraction.iter().all(|x| x.abs() <= 0.05));
        assert!(a.motor_speed_factor.iter().all(|f| (0.7..=1.3).contains(f)));
        assert!(a.motor_speed_factor.iter().any(|f| (f - 1.0).abs() > 0.1));
        assert!(a.rod_mass_factor.iter().all(|f| (0.9..=1.1).contains(f)));
        assert!((0.6..=1.2).contains(&a.friction.unwrap()));
        assert!((20.0..=80.0).contains(&a.latency_ms));
        assert!(a.sensor_bias(30).iter().all(|b| b.abs() <= 0.2));
    }

    #[test]
    fn switching_one_range_on_leaves_the_others_draws_alone() {
        let only_offsets = RandomizationConfig {
            asymmetry: 0.05,
            ..Default::default()
        };
        let both = RandomizationConfig {
            motor_spread: 0.3,
            ..only_offsets.clone()
        };
        let a = Perturbation::draw(&only_offsets, 7);
        let b = Perturbation::draw(&both, 7);
        assert_eq!(a.rest_offset_fraction, b.rest_offset_fraction);
        assert_eq!(a.motor_speed_factor, [1.0; CABLES]);
        assert_ne!(b.motor_speed_factor, [1.0; CABLES]);
        // Biases are prefix-stable: 6 channels are the first 6 of 30.
        let p = Perturbation::draw(&wide(), 7);
        assert_eq!(p.sensor_bias(6), p.sensor_bias(30)[..6].to_vec());
    }

    /// The command the gateway sent is known exactly: no bias or noise on the `command` block.
    /// The sensed channels draw in order, so they are the emulator's frame channels (IMUs, then
    /// encoders), the IMUs bounded by `sensor_bias` and the encoders by `encoder_bias_m`.
    #[test]
    fn sensor_bias_and_noise_skip_the_command_block_and_bound_encoders_apart() {
        let c = RandomizationConfig {
            sensor_bias: 0.2,
            sensor_noise_std: 0.1,
            encoder_bias_m: 0.002,
            ..Default::default()
        };
        let p = Perturbation::draw(&c, 5);
        let space = ObservationSpace::parse("acc6+command+motors").unwrap();
        let mut o = vec![0.0; space.dim()];
        p.sensors_of(&space).corrupt(&mut o);
        assert!(
            o[6..30].iter().all(|&v| v == 0.0),
            "command corrupted: {o:?}"
        );
        assert!(o[..6].iter().chain(&o[30..]).all(|&v| v != 0.0));
        // No noise on the encoders: each reads its bias, within ± 2 mm.
        assert!(o[30..].iter().all(|&v| v.abs() <= 0.002), "{:?}", &o[30..]);
        assert!(o[..6].iter().any(|&v| v.abs() > 0.01));
        let frame = ObservationSpace::acc6_motors();
        assert_eq!(p.sensors_of(&space).bias(), p.sensors_of(&frame).bias());
        assert_eq!(p.sensors_of(&frame).bias()[..6], p.sensor_bias(6)[..]);
    }

    #[test]
    fn the_off_config_draws_the_nominal_robot() {
        let p = Perturbation::draw(&RandomizationConfig::default(), 99);
        assert_eq!(p.rest_offset_fraction, [0.0; CABLES]);
        assert_eq!(p.motor_speed_factor, [1.0; CABLES]);
        assert_eq!(p.rod_mass_factor, [1.0; RODS]);
        assert_eq!(
            (p.friction, p.stiffness_factor, p.damping_factor),
            (None, 1.0, 1.0)
        );
        assert_eq!(p.latency_ms, 0.0);
        assert!(!p.changes_statics());
        assert!(p.sensor_bias(12).iter().all(|&b| b == 0.0));
        let mut o = [1.5; 12];
        let acc12 = ObservationSpace::parse("acc12").unwrap();
        p.sensors_of(&acc12).corrupt(&mut o);
        assert_eq!(o, [1.5; 12]);
    }

    #[test]
    fn bad_ranges_are_rejected_naming_the_field() {
        let cases: [(RandomizationConfig, &str); 11] = [
            (
                RandomizationConfig {
                    latency_jitter_ms: -1.0,
                    ..Default::default()
                },
                "randomization.latency_jitter_ms = -1",
            ),
            (
                RandomizationConfig {
                    latency_spike: 1.5,
                    ..Default::default()
                },
                "randomization.latency_spike = 1.5",
            ),
            (
                RandomizationConfig {
                    latency_spike_ms: [50.0, 10.0],
                    ..Default::default()
                },
                "randomization.latency_spike_ms = [50, 10]: min must not exceed max",
            ),
            (
                RandomizationConfig {
                    motor_spread: -0.1,
                    ..Default::default()
                },
                "randomization.motor_spread = -0.1",
            ),
            (
                RandomizationConfig {
                    latency_ms: [80.0, 20.0],
                    ..Default::default()
                },
                "randomization.latency_ms = [80, 20]: min must not exceed max",
            ),
            (
                RandomizationConfig {
                    friction: Some([1.2, 0.6]),
                    ..Default::default()
                },
                "randomization.friction = [1.2, 0.6]",
            ),
            (
                RandomizationConfig {
                    asymmetry: 0.5,
                    ..Default::default()
                },
                "randomization.asymmetry = 0.5",
            ),
            (
                RandomizationConfig {
                    rod_mass: f64::NAN,
                    ..Default::default()
                },
                "randomization.rod_mass = NaN",
            ),
            (
                RandomizationConfig {
                    sensor_noise_std: -1.0,
                    ..Default::default()
                },
                "randomization.sensor_noise_std = -1",
            ),
            (
                RandomizationConfig {
                    encoder_bias_m: -0.001,
                    ..Default::default()
                },
                "randomization.encoder_bias_m = -0.001",
            ),
            (
                RandomizationConfig {
                    latency_ms: [-5.0, 10.0],
                    ..Default::default()
                },
                "randomization.latency_ms = [-5, 10]",
            ),
        ];
        for (c, want) in cases {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(want), "{e}");
        }
        let long = RandomizationConfig {
            latency_ms: [0.0, 6000.0],
            ..Default::default()
        };
        long.validate().unwrap();
        let e = long.validate_for_horizon(5.0).unwrap_err().to_string();
        assert!(
            e.contains("randomization.latency_ms") && e.contains("horizon"),
            "{e}"
        );
        wide().validate_for_horizon(5.0).unwrap();
        assert!(RandomizationConfig::default().is_off() && !wide().is_off());
    }

    #[test]
    fn a_fixed_robot_is_the_same_robot_from_every_seed() {
        let fixed = RandomizationConfig {
            latency_ms: [100.0, 100.0],
            friction: Some([0.5, 0.5]),
            ..Default::default()
        };
        assert!(fixed.is_fixed() && !fixed.is_off());
        let (a, b) = (Perturbation::draw(&fixed, 1), Perturbation::draw(&fixed, 2));
        assert_eq!(a, Perturbation { seed: 1, ..b });
        assert!(!wide().is_fixed());
        for one_range in [
            RandomizationConfig {
                latency_ms: [100.0, 101.0],
                ..fixed.clone()
            },
            RandomizationConfig {
                friction: Some([0.5, 0.6]),
                ..fixed.clone()
            },
            RandomizationConfig {
                sensor_noise_std: 0.01,
                ..fixed.clone()
            },
            RandomizationConfig {
                latency_jitter_ms: 1.0,
                ..fixed.clone()
            },
        ] {
            assert!(!one_range.is_fixed(), "{one_range:?}");
        }
    }
}
