//! Rod spin and hand-gait advance under both cable-anchor models: settled statics, the hand gait
//! for 60 s from every belt base (distance, transitions, advance per transition), and the largest
//! rod axial spin and twist seen at any physics step.
//!
//! `cargo run --release -p tt4-shared --example rod_spin [seconds]`

use tt4_shared::controller::Controller;
use tt4_shared::controller::hand::HandEngineered;
use tt4_shared::controller::policy::PolicyController;
use tt4_shared::geometry::{self, BELT, RODS_NODES};
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::mlp::checkpoint::CheckpointExpectation;
use tt4_shared::obs::{ObservationSpace, Observe};
use tt4_shared::params::SimConfig;
use tt4_shared::sim::Simulator;
use tt4_shared::state::STATE_DIM;

fn main() {
    let seconds: f64 = std::env::args().nth(1).map_or(60.0, |s| s.parse().unwrap());
    let radii: Vec<f64> = std::env::args()
        .skip(2)
        .map(|s| s.parse().unwrap())
        .collect();
    for anchor in radii {
        let mut cfg = SimConfig::default();
        cfg.robot.cable_anchor_radius_m = anchor;
        let s = tt4_shared::sim::statics::Statics::settled_on(&cfg, 0).unwrap();
        println!(
            "anchor radius {anchor} m: l0 {:.4} m, CoM z {:.4} m, spacing {:.4} m, tension mean {:.2} N ({:.2}-{:.2})",
            cfg.robot.nominal_rest_length_m(),
            s.com_height_m,
            s.rod_spacing_m,
            s.tension_n[1],
            s.tension_n[0],
            s.tension_n[2],
        );
        let steps = (seconds / cfg.sim.control_period_s).round() as usize;
        for base in BELT {
            let mut sim = Simulator::settled_on(&cfg, base).unwrap();
            let policy_path = std::env::var("POLICY").ok();
            let obs = ObservationSpace::parse(if policy_path.is_some() {
                "rods"
            } else {
                "acc6"
            })
            .unwrap();
            let mut o = vec![0.0; obs.dim()];
            let mut hand: Box<dyn Controller> = match &policy_path {
                Some(p) => Box::new(PolicyController::new(
                    MlpPolicy::load(
                        p,
                        &CheckpointExpectation {
                            obs_space: obs.clone(),
                            action_dim: 24,
                        },
                    )
                    .unwrap(),
                )),
                None => Box::new(HandEngineered::new(&cfg)),
            };
            let mut spins = Vec::new();
            let start = sim.com();
            let mut x = [0.0; STATE_DIM];
            let mut u = [0.0; 24];
            let (mut spin, mut twist, mut body, mut rel) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
            let mut faces = vec![sim.ground_face()];
            for k in 0..steps {
                sim.write_state(&mut x);
                obs.observe(&sim, &mut o);
                hand.act(k, &x, &o, &[0.0; 24], &mut u);
                sim.set_targets(&u);
                for _ in 0..cfg.sim.substeps() {
                    sim.step_physics();
                    spin = sim
                        .rod_axial_spin()
                        .iter()
                        .fold(spin, |m, s| m.max(s.abs()));
                    spins.extend(sim.rod_axial_spin().map(f64::abs));
                    let wb = body_rate(sim.nodes(), sim.node_velocities());
                    body = body.max((wb[0] * wb[0] + wb[1] * wb[1] + wb[2] * wb[2]).sqrt());
                    let n = sim.nodes();
                    for (r, s) in sim.rod_axial_spin().iter().enumerate() {
                        let (a, b) = RODS_NODES[r];
                        let ax = [0, 1, 2].map(|k| n[a][k] - n[b][k]);
                        let l = (ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2]).sqrt();
                        let wa = (wb[0] * ax[0] + wb[1] * ax[1] + wb[2] * ax[2]) / l;
                        rel = rel.max((s - wa).abs());
                    }
                    twist = sim.rod_twist().iter().fold(twist, |m, s| m.max(s.abs()));
                }
                let f = sim.ground_face();
                if geometry::is_closed(f) && faces.last() != Some(&f) {
                    faces.push(f);
                }
            }
            spins.sort_by(f64::total_cmp);
            let q = |f: f64| spins[((spins.len() - 1) as f64 * f) as usize];
            println!(
                "    spin quantiles 50% {:.2} 90% {:.2} 99% {:.2} 99.9% {:.2}",
                q(0.5),
                q(0.9),
                q(0.99),
                q(0.999)
            );
            let d = sim.com()[0] - start[0];
            let tr = faces.len() - 1;
            println!(
                "  base {base:2}: {d:6.2} m, {tr:2} transitions, {:.3} m/transition, max |spin| {spin:6.2} rad/s, max |twist| {:7.1} deg, max |w_body| {body:5.2}, max |spin - w_body.a| {rel:6.2}, invalid {:?}",
                d / tr.max(1) as f64,
                twist.to_degrees(),
                sim.invalid()
            );
        }
    }
}

/// Least-squares rigid angular velocity of the node cloud (rad/s).
fn body_rate(p: &[[f64; 3]; 12], v: &[[f64; 3]; 12]) -> [f64; 3] {
    let c = geometry::centroid(p);
    let vc = geometry::centroid(v);
    let mut a = [[0.0; 3]; 3];
    let mut b = [0.0; 3];
    for i in 0..12 {
        let r = [0, 1, 2].map(|k| p[i][k] - c[k]);
        let dv = [0, 1, 2].map(|k| v[i][k] - vc[k]);
        let rr = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
        for j in 0..3 {
            for k in 0..3 {
                a[j][k] += if j == k { rr } else { 0.0 } - r[j] * r[k];
            }
        }
        let x = [
            r[1] * dv[2] - r[2] * dv[1],
            r[2] * dv[0] - r[0] * dv[2],
            r[0] * dv[1] - r[1] * dv[0],
        ];
        for j in 0..3 {
            b[j] += x[j];
        }
    }
    // Cramer's rule on the 3 x 3 inertia-like matrix.
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    [0, 1, 2].map(|col| {
        let mut m = a;
        for row in 0..3 {
            m[row][col] = b[row];
        }
        det(m) / d
    })
}
