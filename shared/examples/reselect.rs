//! Selection again on a finished run with a validation set of another size: every iterate from
//! the run's `[validation] from_iteration` on (`RUN/policies/policy-KKK.safetensors`) on
//! `ROBOTS` robots per cell × `RUNS` runs (the run's own validation stream, seed and deployment),
//! judged and chosen by the rule `up` uses. Prints each iterate's nominal run and shortfall and
//! the iterate chosen: how much the choice depends on the size of the set.
//!
//! `cargo run --release -p tt4-shared --example reselect -- RUN ROBOTS RUNS`

use rayon::prelude::*;
use std::path::Path;
use tt4_shared::certificate::validation::select;
use tt4_shared::certificate::{ValidationConfig, ValidationSet};
use tt4_shared::config::TrainConfig;
use tt4_shared::evaluation::hand_gait_mean_m;
use tt4_shared::mlp::MlpPolicy;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 4 {
        eprintln!("usage: reselect RUN ROBOTS RUNS");
        std::process::exit(2);
    }
    let run = Path::new(&a[1]);
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("run.json")).expect("run.json"))
            .expect("a run manifest");
    let config: TrainConfig =
        serde_json::from_value(manifest["config"].clone()).expect("the run's configuration");
    let validation = ValidationConfig {
        robots_per_cell: a[2].parse().expect("ROBOTS: a count"),
        runs_per_robot: a[3].parse().expect("RUNS: a count"),
        ..config.validation.clone()
    };
    let set = ValidationSet::new(
        &config.sim,
        &validation,
        &config.certificate,
        &config.deployment,
        config.seed,
    )
    .expect("valid settings");
    let last = config.iterations - 1;
    let mut candidates = Vec::new();
    for k in validation.from_iteration..=last {
        let path = run.join(format!("policies/policy-{k:03}.safetensors"));
        let policy = MlpPolicy::load_saved(&path).expect("a saved iterate");
        let d: Vec<f64> = (0..set.jobs().len())
            .into_par_iter()
            .map(|j| set.run(&policy, j).expect("runs"))
            .collect();
        let s = set.judge(k, &d);
        let low: Vec<usize> = s.cells.iter().map(|c| c.runs_below).collect();
        println!(
            "iterate {k}: nominal {:.2} m, shortfall {:.4}, low runs per cell {low:?} of {}",
            s.nominal_m, s.shortfall, s.cells[0].runs
        );
        candidates.push(s);
    }
    let hand = hand_gait_mean_m(&config.sim, validation.seconds, config.seed).expect("hand gait");
    let chosen = select(candidates, hand, last);
    println!(
        "chosen {} (eligible {}), hand gait {hand:.2} m",
        chosen.chosen, chosen.eligible
    );
}
