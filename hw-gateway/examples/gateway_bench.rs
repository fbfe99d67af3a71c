//! Gateway cycle latency against the emulated robot on loopback, until `tt4-cluster bench
//! gateway` is wired: `cargo run --release -p tt4-hw-gateway --example gateway_bench -- [CYCLES]
//! [PERIOD_MS]` (default 600 cycles at 100 ms: one minute of 10 Hz control per pilot).

use std::time::Duration;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let cycles: u64 = args.next().map_or(Ok(600), |a| a.parse())?;
    let period_ms: f64 = args.next().map_or(Ok(100.0), |a| a.parse())?;
    let report = tt4_hw_gateway::bench::run(cycles, Duration::from_secs_f64(period_ms / 1e3))?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
