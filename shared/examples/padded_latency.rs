//! A fixed control delay for every robot, behind docs/results/low-runs.md ("What the low runs
//! are"): the certificate's kind of runs (calibrated, 0.25 σ, 60 s, one run per robot and base) with each
//! robot's latency raised to at least PAD ms — the nominal robot's too —, as a deployment that
//! holds every command until PAD after the frame it answers would run them. Prints, per bar cell,
//! the runs below 70 % of the nominal robot's mean run and the median share.
//!
//! `cargo run --release -p tt4-shared --example padded_latency -- POLICY ROBOTS PAD_MS [SEED]`
//! (robots drawn from SEED on a stream of their own, neither the certificate's nor validation's).

use rayon::prelude::*;
use tt4_shared::certificate::{CertificateConfig, RobotSet};
use tt4_shared::config::TrainConfig;
use tt4_shared::evaluation::policy_on_robot;
use tt4_shared::geometry::BELT;
use tt4_shared::mlp::{DeploymentConfig, MlpPolicy};

/// Keys this example's robots apart from every other draw.
const STREAM: u64 = 0x5157;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 4 {
        eprintln!("usage: padded_latency POLICY ROBOTS PAD_MS [SEED]");
        std::process::exit(2);
    }
    let policy = MlpPolicy::load_saved(&a[1]).expect("a saved policy");
    let robots: usize = a[2].parse().expect("ROBOTS: a count");
    let pad_ms: f64 = a[3].parse().expect("PAD_MS: milliseconds");
    let seed: u64 = a.get(4).map_or(1, |s| s.parse().expect("SEED: an integer"));
    let sim = TrainConfig::default().sim;
    let set = RobotSet::draw(
        &sim,
        &CertificateConfig::default(),
        &DeploymentConfig::none(),
        seed,
        STREAM,
        robots,
    )
    .expect("valid settings");
    let jobs: Vec<(usize, usize)> = (0..set.robots().len())
        .flat_map(|i| BELT.iter().map(move |&b| (i, b)))
        .collect();
    let runs: Vec<(Option<usize>, f64)> = jobs
        .par_iter()
        .map(|&(i, base)| {
            let mut robot = set.robots()[i].robot.run(0);
            robot.latency_ms = robot.latency_ms.max(pad_ms);
            let deployment = set.deployment(i).expect("calibrates");
            let noise_seed = 1000 * i as u64 + base as u64;
            let s = policy_on_robot(&sim, &policy, base, 60.0, noise_seed, &robot, deployment)
                .expect("runs");
            (set.robots()[i].cell, s.distance_m)
        })
        .collect();
    let of =
        |c: Option<usize>| -> Vec<f64> { runs.iter().filter(|r| r.0 == c).map(|r| r.1).collect() };
    let nominal = of(None).iter().sum::<f64>() / BELT.len() as f64;
    println!("pad {pad_ms} ms: nominal robot {nominal:.2} m a run");
    for (c, (_, name, _)) in tt4_shared::certificate::bar_cells().iter().enumerate() {
        let mut shares: Vec<f64> = of(Some(c)).iter().map(|d| d / nominal).collect();
        shares.sort_by(f64::total_cmp);
        let below = shares.iter().filter(|&&f| f < 0.7).count();
        let median = shares[shares.len() / 2];
        println!(
            "{name}: {below} of {} below 70 %, median {:.0} %",
            shares.len(),
            100.0 * median
        );
    }
}
