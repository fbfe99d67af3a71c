//! Every motor capped at a share of its nominal speed, behind docs/results/low-runs.md ("Slower
//! motors"): a deployment that caps the motors' speed (on the robot, its motor controllers' speed
//! limit) runs each motor at min(its own speed, CAP × nominal) — the nominal robot's too, and a
//! cap at or below the slowest motor of a ±20 % spread makes every motor of it alike. The
//! certificate's kind of runs (calibrated, 0.25 σ, 60 s, RUNS per robot and base) on robots drawn
//! from SEED on a stream of their own; prints, per bar cell, the runs below 70 % of the capped
//! nominal robot's mean run and of the uncapped one's, and the median share of the capped one.
//!
//! With `lead` after SEED the motors keep their own speeds and the cap is what a gateway could
//! impose without a motor limit: each target held within CAP × one control period's travel at
//! the nominal speed of the motor's position (its true rest length: an ideal encoder). With
//! `rate` it is the deployment's target limit (`[deployment] target_speed_share = CAP`): each
//! target within that travel of the previous target.
//!
//! `cargo run --release -p tt4-shared --example motor_cap -- POLICY ROBOTS CAP RUNS [SEED [lead|rate]]`

use rayon::prelude::*;
use tt4_shared::certificate::{CertificateConfig, RobotSet, bar_cells};
use tt4_shared::config::TrainConfig;
use tt4_shared::controller::Controller;
use tt4_shared::evaluation::{controller_on_robot, policy_on_robot};
use tt4_shared::geometry::BELT;
use tt4_shared::mlp::{DeploymentConfig, MlpPolicy};
use tt4_shared::seed::rollout_seed;
use tt4_shared::state::REST_OFFSET;

/// Holds each target within `lead_m` of its motor's position.
struct LeadLimited {
    inner: Box<dyn Controller>,
    lead_m: f64,
}

impl Controller for LeadLimited {
    fn name(&self) -> &str {
        "lead-limited"
    }
    fn reset(&mut self) {
        self.inner.reset();
    }
    fn act(&mut self, t: usize, x: &[f64], o: &[f64], noise: &[f64], u: &mut [f64]) {
        self.inner.act(t, x, o, noise, u);
        for (j, uj) in u.iter_mut().enumerate() {
            let at = x[REST_OFFSET + j];
            *uj = uj.clamp(at - self.lead_m, at + self.lead_m);
        }
    }
}

/// Keys this example's robots apart from every other draw.
const STREAM: u64 = 0x6361_7000;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 5 {
        eprintln!("usage: motor_cap POLICY ROBOTS CAP RUNS [SEED [lead|rate]]");
        std::process::exit(2);
    }
    let policy = MlpPolicy::load_saved(&a[1]).expect("a saved policy");
    let robots: usize = a[2].parse().expect("ROBOTS: a count");
    let cap: f64 = a[3]
        .parse()
        .expect("CAP: a share of the nominal motor speed");
    let runs: u64 = a[4].parse().expect("RUNS: a count");
    let seed: u64 = a.get(5).map_or(1, |s| s.parse().expect("SEED: an integer"));
    let mode = a.get(6).map(String::as_str);
    let (lead, rate) = (mode == Some("lead"), mode == Some("rate"));
    // Without a mode the motors themselves are capped; with one they keep their speeds.
    let motors_capped = !lead && !rate;
    let free = TrainConfig::default().sim;
    let mut capped = free.clone();
    if motors_capped {
        capped.robot.motor_speed_m_per_s *= cap;
    }
    let lead_m = cap * free.robot.motor_speed_m_per_s * free.sim.control_period_s;
    let deployment = if rate {
        DeploymentConfig {
            target_speed_share: cap,
        }
    } else {
        DeploymentConfig::none()
    };
    let settings = CertificateConfig::default();
    let set = RobotSet::draw(&capped, &settings, &deployment, seed, STREAM, robots)
        .expect("valid settings");
    // (robot, base, run, capped?)
    let mut jobs: Vec<(usize, usize, u64, bool)> = (0..set.robots().len())
        .flat_map(|i| {
            BELT.iter()
                .flat_map(move |&b| (0..runs).map(move |r| (i, b, r, true)))
        })
        .collect();
    jobs.extend(
        BELT.iter()
            .flat_map(|&b| (0..runs).map(move |r| (0, b, r, false))),
    );
    let out: Vec<(Option<usize>, bool, f64)> = jobs
        .par_iter()
        .map(|&(i, base, r, is_capped)| {
            let drawn = &set.robots()[i];
            let mut robot = drawn.robot.run(r);
            let sim = if is_capped && motors_capped {
                // min(f v₀, cap v₀) relative to the capped speed cap v₀.
                for f in &mut robot.motor_speed_factor {
                    *f = (*f / cap).min(1.0);
                }
                &capped
            } else {
                &free
            };
            let mut deployment = set.deployment(i).expect("calibrates").clone();
            if !is_capped {
                deployment.target_rate = None;
            }
            let c = drawn.cell.map_or(0, |c| 1 + c as u64);
            let noise_seed = rollout_seed(seed ^ STREAM, c, drawn.k as u64, 1 + r);
            let s = if is_capped && lead {
                let inner = deployment.controller(&policy);
                let mut limited = LeadLimited { inner, lead_m };
                let obs = policy.obs_space();
                controller_on_robot(sim, &mut limited, obs, base, 60.0, noise_seed, &robot)
            } else {
                policy_on_robot(sim, &policy, base, 60.0, noise_seed, &robot, &deployment)
            }
            .expect("runs");
            (drawn.cell, is_capped, s.distance_m)
        })
        .collect();
    let of = |c: Option<usize>, k: bool| -> Vec<f64> {
        out.iter()
            .filter(|r| r.0 == c && r.1 == k)
            .map(|r| r.2)
            .collect()
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (nominal_capped, nominal_free) = (mean(&of(None, true)), mean(&of(None, false)));
    println!(
        "cap {cap}: nominal robot {nominal_capped:.2} m a run capped, {nominal_free:.2} m free"
    );
    let cells = bar_cells();
    let rows = std::iter::once((None, "nominal robot".to_string())).chain(
        cells
            .iter()
            .enumerate()
            .map(|(c, (_, name, _))| (Some(c), name.to_string())),
    );
    for (c, name) in rows {
        let mut runs = of(c, true);
        runs.sort_by(f64::total_cmp);
        let below = |nominal: f64| runs.iter().filter(|&&d| d < 0.7 * nominal).count();
        println!(
            "{name}: {} runs; below 70 % of the capped nominal {}, of the free nominal {}; \
             worst {:.0} %, median {:.0} % of the capped nominal",
            runs.len(),
            below(nominal_capped),
            below(nominal_free),
            100.0 * runs[0] / nominal_capped,
            100.0 * runs[runs.len() / 2] / nominal_capped
        );
    }
}
