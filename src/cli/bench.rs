//! `bench …`: throughput figures, each measured against a baseline in the same run.

use anyhow::{Result, bail};
use clap::Subcommand;
use std::path::PathBuf;
use tt4_shared::config::TrainConfig;
use tt4_shared::params::TerrainKind;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Physics steps/s per core: TT-4 on flat and rough ground vs bare rapier.
    Sim {
        /// Physics steps per measurement.
        #[arg(long, default_value_t = 60_000)]
        steps: usize,
        /// Best of this many interleaved repeats.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        #[arg(long)]
        json: bool,
    },
    /// The learner numerics at dX = 96, dU = 24, T = 50: C-step, dynamics fit and GMM, S-step.
    Learner {
        #[arg(long)]
        json: bool,
    },
    /// Held-out one-step prediction error of MDGPS's fitted dynamics per terrain: samples from
    /// the initial local controllers, fitted as in the first iteration, tested on rollouts with
    /// another seed.
    DynamicsError {
        /// Terrain kinds (comma separated; default: all).
        #[arg(long, value_delimiter = ',')]
        terrain: Vec<String>,
        /// Rollouts per condition, fitted and held out each (default: the configuration's
        /// samples_per_condition).
        #[arg(long)]
        samples: Option<usize>,
        /// Control steps of the hand gait that every condition runs before its samples (the
        /// configuration's `warmup_steps` for all conditions), so that the samples start on the
        /// terrain rather than on the flat start patch (default: the configuration's).
        #[arg(long)]
        warmup_steps: Option<usize>,
        /// Training configuration (TOML; default: the embedded one).
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Gateway cycle latency (sensor frame in → command out) against the emulated robot on
    /// loopback, for the hand gait and a 3 × 128 MLP, with the link authenticated and without.
    Gateway {
        /// Cycles per pilot.
        #[arg(long, default_value_t = 600)]
        cycles: u64,
        /// Cycle period (ms).
        #[arg(long, default_value_t = 100)]
        period_ms: u64,
        #[arg(long)]
        json: bool,
    },
    /// Handoff latency of a 50-step trajectory: iceoryx2 zero copy vs a Unix socket with
    /// serialisation, in one run.
    Ipc {
        /// Handoffs per transport.
        #[arg(long, default_value_t = 2000)]
        samples: usize,
        #[arg(long)]
        json: bool,
    },
    /// One iteration's trajectories handed from a joined host to the learner over Zenoh on
    /// loopback (through the real bridges) vs inside one host over iceoryx2, in one run.
    Net {
        /// Trajectories per iteration (12 conditions × 15 rollouts).
        #[arg(long, default_value_t = 180)]
        trajectories: usize,
        /// Steps per trajectory.
        #[arg(long, default_value_t = 50)]
        horizon: usize,
        /// Timed handoffs per path (the median is reported).
        #[arg(long, default_value_t = 10)]
        repetitions: usize,
        /// Loopback TCP port of the Zenoh link.
        #[arg(long, default_value_t = 17447)]
        port: u16,
        /// Also project this run's iteration time onto 1, 2, 4 and 8 hosts.
        #[arg(long)]
        run: Option<PathBuf>,
        /// Cores of each projected host.
        #[arg(long, default_value_t = 2)]
        cores_per_host: usize,
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Sim {
            steps,
            repeats,
            json,
        } => {
            let r = tt4_shared::bench::run(steps, repeats.max(1));
            if json {
                super::print_json(&r)
            } else {
                println!(
                    "TT-4 flat:  {:>10.0} physics steps/s (one core)",
                    r.flat_steps_per_s
                );
                println!("TT-4 rough: {:>10.0} physics steps/s", r.rough_steps_per_s);
                println!(
                    "bare rapier (6 capsules, no cables): {:>10.0} steps/s",
                    r.bare_steps_per_s
                );
                println!("overhead ratio bare/flat: {:.3}", r.overhead_ratio);
                println!(
                    "TT-4 flat, cables on the rod axes: {:>10.0} physics steps/s (end-cap anchors / axis: {:.3})",
                    r.flat_axis_steps_per_s, r.anchor_speed_ratio
                );
                Ok(())
            }
        }
        BenchCommand::Learner { json } => {
            use tt4_learner::bench;
            let cstep = bench::cstep::run(&bench::cstep::CStepBenchConfig::default());
            let dynamics = bench::dynamics::run(&bench::dynamics::DynamicsBenchConfig::default());
            let sstep = bench::sstep::run(&bench::sstep::SStepBenchConfig::default());
            let report =
                serde_json::json!({ "c_step": cstep, "dynamics": dynamics, "s_step": sstep });
            if json {
                super::print_json(&report)
            } else {
                println!("{}", serde_json::to_string_pretty(&report)?);
                Ok(())
            }
        }
        BenchCommand::DynamicsError {
            terrain,
            samples,
            warmup_steps,
            config,
            json,
        } => {
            let mut base = match config {
                Some(p) => TrainConfig::from_toml_file(p)?,
                None => TrainConfig::default(),
            };
            if let Some(w) = warmup_steps {
                base.warmup_steps = vec![w; base.conditions.len()];
            }
            dynamics_error(&base, &terrain, samples, json)
        }
        BenchCommand::Gateway {
            cycles,
            period_ms,
            json,
        } => {
            let r = tt4_hw_gateway::bench::run(
                cycles.max(10),
                std::time::Duration::from_millis(period_ms.max(1)),
            )?;
            if json {
                return super::print_json(&r);
            }
            println!(
                "{:<28} {:<12} {:>7} {:>12} {:>10} {:>12} {:>10} {:>8}",
                "pilot", "link auth", "cycles", "cycle p50", "p99", "loop p50", "p99", "dropped"
            );
            for p in &r.pilots {
                println!(
                    "{:<28} {:<12} {:>7} {:>9.1} µs {:>7.1} µs {:>9.1} µs {:>7.1} µs {:>8}",
                    p.pilot,
                    p.auth,
                    p.cycles,
                    p.cycle_latency.p50_us,
                    p.cycle_latency.p99_us,
                    p.loop_latency.p50_us,
                    p.loop_latency.p99_us,
                    p.dropped
                );
            }
            let c = r.frame_codec_us;
            println!(
                "sensor frame encode + decode: {:.2} µs with HMAC-SHA256, {:.2} µs without",
                c.hmac_sha256_us, c.none_us
            );
            Ok(())
        }
        BenchCommand::Net {
            trajectories,
            horizon,
            repetitions,
            port,
            run,
            cores_per_host,
            json,
        } => {
            let mut r = crate::net::bench::run(trajectories, horizon, repetitions, port)?;
            if let Some(dir) = &run {
                r.projection = Some(crate::net::bench::project(
                    dir,
                    r.zenoh_ms / 1e3,
                    cores_per_host.max(1),
                )?);
            }
            if json {
                return super::print_json(&r);
            }
            println!(
                "{} trajectories of {} steps ({:.1} MB on the wire, {} B each), median of {}:",
                r.trajectories,
                r.horizon,
                r.wire_bytes_per_iteration as f64 / 1e6,
                r.wire_bytes_per_trajectory,
                r.repetitions
            );
            println!("  iceoryx2, one host:            {:8.2} ms", r.iceoryx2_ms);
            println!(
                "  Zenoh bridges, loopback TCP:   {:8.2} ms ({:.0} MB/s, {:.1}× iceoryx2)",
                r.zenoh_ms,
                r.zenoh_mb_per_s,
                r.zenoh_ms / r.iceoryx2_ms
            );
            if let Some(p) = &r.projection {
                println!(
                    "projected iteration of {} ({:.0} rollouts of {:.3} core-s, learner {:.2} s), hosts of {} cores:",
                    run.as_ref()
                        .map_or(String::new(), |d| d.display().to_string()),
                    p.rollouts,
                    p.rollout_core_s,
                    p.learner_s,
                    p.cores_per_host
                );
                for row in &p.rows {
                    println!(
                        "  {} host(s): sampling {:6.2} s + learner {:.2} s = {:6.2} s ({:.2}×)",
                        row.hosts, row.sampling_s, p.learner_s, row.iteration_s, row.speedup
                    );
                }
            }
            Ok(())
        }
        BenchCommand::Ipc { samples, json } => {
            let r = tt4_shared::ipc::bench::run(samples.max(10))?;
            if json {
                super::print_json(&r)
            } else {
                println!(
                    "iceoryx2 (zero copy, event wake-up): p50 {:.1} µs, p99 {:.1} µs",
                    r.iceoryx2.p50_us, r.iceoryx2.p99_us
                );
                println!(
                    "Unix socket (serialised):           p50 {:.1} µs, p99 {:.1} µs",
                    r.socket.p50_us, r.socket.p99_us
                );
                Ok(())
            }
        }
    }
}

fn dynamics_error(
    base: &TrainConfig,
    terrain: &[String],
    samples: Option<usize>,
    json: bool,
) -> Result<()> {
    let kinds = if terrain.is_empty() {
        TerrainKind::ALL.to_vec()
    } else {
        let parse = |t: &String| t.parse::<TerrainKind>();
        terrain.iter().map(parse).collect::<Result<Vec<_>, _>>()?
    };
    let samples = samples.unwrap_or(base.samples_per_condition);
    if samples < 2 {
        bail!("--samples = {samples}: the dynamics fit needs at least 2 rollouts per condition");
    }
    let report = tt4_learner::bench::dynamics_error::run(base, &kinds, samples)?;
    if json {
        return super::print_json(&report);
    }
    println!(
        "held-out relative one-step error e = sqrt(sum |x' - F[x;u] - f|^2 / sum |x' - x|^2), \
         {samples} rollouts per condition fitted + {samples} held out, warm-ups {:?} steps",
        base.warmup_steps
    );
    println!(
        "{:<8} {:>10} {:>12} {:>10} {:>12} {:>10} {:>8}",
        "terrain", "e held-out", "e velocities", "e fitted", "fit+held-rej", "distance", "wall"
    );
    for r in &report {
        println!(
            "{:<8} {:>10.3} {:>12.3} {:>10.3} {:>5}+{:<3}-{:<2} {:>8.2} m {:>6.0} s",
            r.terrain.name(),
            r.held_out_relative_error,
            r.held_out_velocity_relative_error,
            r.in_sample_relative_error,
            r.fitted_rollouts,
            r.held_out_rollouts,
            r.rejected_rollouts,
            r.mean_distance_m,
            r.wall_s
        );
    }
    Ok(())
}
