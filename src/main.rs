//! `tt4-cluster`: the command line and supervisor of the TT-4 guided-policy-search cluster.
//!
//! Modules: [`cli`] (one module per subcommand: its flags), [`eval`] (controller evaluation from
//! the six belt bases), [`net`] (runs that span hosts, over Zenoh), [`studies`] (the studies
//! behind docs/RESULTS.md), [`supervisor`] (child processes, restarts, signals), [`interrupt`]
//! (Ctrl-C in every phase), [`run_lock`] (one supervisor per run directory), [`results`] and
//! [`plots`] (the end of a run), [`render`] (GIFs of a rollout).

mod cli;
mod eval;
mod interrupt;
mod net;
mod plots;
mod render;
mod results;
mod run_lock;
mod studies;
mod supervisor;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "tt4-cluster",
    version,
    about = "Guided policy search for the TT-4 six-bar tensegrity robot"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate one controller from one base face and report the distance travelled.
    Sim(cli::sim::SimArgs),
    /// Evaluate a controller from each of the six belt bases.
    Eval(cli::sim::EvalArgs),
    /// Draw one rollout: an animated GIF and a PNG film strip beside it.
    Render(cli::render::RenderArgs),
    /// Rebuild the punctuated-rolling lookup table by search in the simulator.
    HandTable(cli::sim::HandTableArgs),
    /// Train: start the learner and N workers, supervise them, evaluate the result.
    Up(cli::up::UpArgs),
    /// (internal) The learner process of a run.
    #[command(hide = true)]
    Learner(cli::cluster::LearnerArgs),
    /// (internal) A worker process of a run.
    #[command(hide = true)]
    Worker(cli::cluster::WorkerArgs),
    /// Take part in a run on another host (`up --listen`) with this host's workers.
    Join(cli::net::JoinArgs),
    /// (internal) The host bridge of a run that listens for other hosts.
    #[command(hide = true)]
    Bridge(cli::net::BridgeArgs),
    /// The paper's studies: observation spaces, and PIGPS vs MDGPS on rough terrain.
    #[command(subcommand)]
    Study(cli::study::StudyCommand),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(cli::bench::BenchCommand),
    /// Drive the TT-4 (or its emulator) over UDP with a policy, a run's policy, or the hand gait.
    Gateway(cli::gateway::GatewayArgs),
    /// A robot's cable offsets from its readings at rest on the eight closed faces.
    Calibrate(cli::calibrate::CalibrateArgs),
    /// Whether a policy is safe to deploy, measured run by run on robots that are not its model;
    /// written into the policy file.
    Certify(cli::certify::CertifyArgs),
    /// The simulator behind the robot protocol, with latency, loss and motor faults.
    EmulateRobot(cli::gateway::EmulateArgs),
    /// Write a new random pre-shared key for the robot link (hex, mode 600).
    Keygen(cli::gateway::KeygenArgs),
}

fn main() -> ExitCode {
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        // Colour for a person at a terminal; plain text for a log file or a pipe.
        .with_ansi(std::io::stderr().is_terminal())
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(a) => cli::sim::sim(a),
        Command::Eval(a) => cli::sim::eval(a),
        Command::Render(a) => cli::render::render(a),
        Command::HandTable(a) => cli::sim::hand_table(a),
        Command::Bench(b) => cli::bench::run(b),
        Command::Up(a) => cli::up::up(a),
        Command::Study(s) => cli::study::study(s),
        Command::Learner(a) => cli::cluster::learner(a),
        Command::Worker(a) => cli::cluster::worker(a),
        Command::Join(a) => cli::net::join(a),
        Command::Bridge(a) => cli::net::bridge(a),
        Command::Gateway(a) => cli::gateway::gateway(a),
        Command::Calibrate(a) => cli::calibrate::calibrate(a),
        Command::Certify(a) => cli::certify::certify(a),
        Command::EmulateRobot(a) => cli::gateway::emulate_robot(a),
        Command::Keygen(a) => cli::gateway::keygen(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            // The supervisor tells an unloadable checkpoint from a crash by the exit code.
            use tt4_learner::process::{CheckpointUnloadable, EXIT_CHECKPOINT_UNLOADABLE};
            if e.downcast_ref::<CheckpointUnloadable>().is_some() {
                ExitCode::from(EXIT_CHECKPOINT_UNLOADABLE)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
