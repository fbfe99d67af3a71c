//! `bench …`: throughput figures, each measured against a baseline in the same run.

use anyhow::Result;
use clap::Subcommand;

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
    /// Gateway cycle latency (sensor frame in → command out) against the emulated robot on
    /// loopback, for the hand gait and a 3 × 128 MLP.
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
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Sim {
            steps,
            repeats,
            json,
        } => {
            let r = tt4_shared::sim::bench::run(steps, repeats.max(1));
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
                super::print_json(&r)
            } else {
                println!("{}", serde_json::to_string_pretty(&r)?);
                Ok(())
            }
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
