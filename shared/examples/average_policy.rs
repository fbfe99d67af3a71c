//! The average of several iterates of one run, behind docs/results/low-runs.md ("Averaged
//! iterates"): their network weights averaged (the iterates share the observation normalisation
//! frozen at the first S-step, which is checked), the variance and metadata of the last, no
//! certificate. The S-step warm-starts from the previous iterate, so late iterates lie close
//! together in weight space, as stochastic weight averaging assumes.
//!
//! `cargo run --release -p tt4-shared --example average_policy -- OUT IN...`
use tt4_shared::mlp::MlpPolicy;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let ins: Vec<MlpPolicy> = a[2..]
        .iter()
        .map(|p| MlpPolicy::load_saved(p).expect("a saved policy"))
        .collect();
    let mut out = ins.last().unwrap().clone();
    for p in &ins {
        assert_eq!(p.obs_mean(), out.obs_mean(), "same normalisation");
        assert_eq!(p.obs_std(), out.obs_std(), "same normalisation");
    }
    let n = ins.len() as f32;
    let len = out.network_len();
    for i in 0..len {
        out.network_params_mut()[i] = ins.iter().map(|p| p.network_params()[i]).sum::<f32>() / n;
    }
    out.certificate = None;
    out.save(&a[1]).expect("saved");
}
