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
                println!("TT-4 flat:  {:>10.0} physics steps/s (one core)", r.flat_steps_per_s);
                println!("TT-4 rough: {:>10.0} physics steps/s", r.rough_steps_per_s);
                println!("bare rapier (6 capsules, no cables): {:>10.0} steps/s", r.bare_steps_per_s);
                println!("overhead ratio bare/flat: {:.3}", r.overhead_ratio);
                Ok(())
            }
        }
    }
}
