use super::cluster::Whitening;
use super::*;
use rand_distr::{Distribution, StandardNormal};

const MEANS: [[f64; 3]; 3] = [[0.0, 0.0, 0.0], [8.0, 0.0, 2.0], [0.0, -9.0, 5.0]];
const SDS: [f64; 3] = [1.0, 0.5, 0.8];
const COUNTS: [usize; 3] = [1000, 600, 400];

/// `counts[c]` rows from N(MEANS[c], SDS[c]²·I) for each c in `clusters`.
fn sample(clusters: &[usize], counts: &[usize], seed: u64) -> Mat<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let labels: Vec<usize> = clusters
        .iter()
        .zip(counts)
        .flat_map(|(&c, &n)| vec![c; n])
        .collect();
    Mat::from_fn(labels.len(), 3, |i, j| {
        let e: f64 = StandardNormal.sample(&mut rng);
        MEANS[labels[i]][j] + SDS[labels[i]] * e
    })
}

fn fitted() -> Gmm {
    let mut gmm = Gmm::new(3, 11);
    let report = gmm
        .update(sample(&[0, 1, 2], &COUNTS, 7).as_ref(), EM_MAX_ITERATIONS)
        .unwrap();
    assert!(report.initialised && report.converged);
    gmm
}

/// Index of the fitted cluster nearest to `mean`.
fn nearest(gmm: &Gmm, mean: &[f64]) -> usize {
    let dist = |m: ColRef<'_, f64>| {
        (0..m.nrows())
            .map(|j| (m[j] - mean[j]).powi(2))
            .sum::<f64>()
    };
    let d: Vec<f64> = gmm.means().map(dist).collect();
    (0..d.len()).min_by(|&a, &b| d[a].total_cmp(&d[b])).unwrap()
}

/// A 1-D mixture with the given means, variances and weights.
fn mixture_1d(means: &[f64], vars: &[f64], weights: &[f64], n: usize) -> Gmm {
    let means: Vec<_> = means.iter().map(|&m| Col::from_fn(1, |_| m)).collect();
    let covs: Vec<_> = vars.iter().map(|&v| Mat::from_fn(1, 1, |_, _| v)).collect();
    Gmm::from_parts(&means, &covs, weights, n, 0).unwrap()
}

fn pdf(x: f64, m: f64, v: f64) -> f64 {
    (-(x - m) * (x - m) / (2.0 * v)).exp() / (2.0 * std::f64::consts::PI * v).sqrt()
}

#[test]
fn recovers_means_weights_and_covariances_of_separated_clusters() {
    let gmm = fitted();
    let (means, covs, weights): (Vec<_>, Vec<_>, _) = (
        gmm.means().collect(),
        gmm.covariances().collect(),
        gmm.weights(),
    );
    let mut seen = [false; 3];
    for c in 0..3 {
        let k = nearest(&gmm, &MEANS[c]);
        assert!(!seen[k], "two true clusters share fitted cluster {k}");
        seen[k] = true;
        for j in 0..3 {
            assert!(
                (means[k][j] - MEANS[c][j]).abs() < 0.15,
                "mean {c},{j}: {}",
                means[k][j]
            );
            let var = covs[k][(j, j)];
            assert!(
                (var / (SDS[c] * SDS[c]) - 1.0).abs() < 0.2,
                "var {c},{j}: {var}"
            );
        }
        assert!(
            (weights[k] - COUNTS[c] as f64 / 2000.0).abs() < 0.01,
            "weight {c}"
        );
    }
}

#[test]
fn inference_on_one_cluster_returns_its_moments() {
    let gmm = fitted();
    let k = nearest(&gmm, &MEANS[2]);
    let prior = gmm.inference(sample(&[2], &[40], 99).as_ref()).unwrap();
    let (mean, cov) = (
        gmm.means().nth(k).unwrap(),
        gmm.covariances().nth(k).unwrap(),
    );
    assert!((&prior.mu0 - mean).norm_max() < 1e-8);
    assert!((&prior.phi - cov).norm_max() < 1e-8);
    assert_eq!(prior.m, 1.0);
    assert!((prior.n0 - (2000.0 - 2.0 - 3.0) / 2000.0).abs() < 1e-15);
}

#[test]
fn inference_mixes_moments_by_responsibility() {
    // The query points sit at the two centres; responsibilities computed by hand.
    let gmm = mixture_1d(&[-5.0, 5.0], &[1.0, 4.0], &[0.5, 0.5], 10);
    let grouped = gmm
        .inference_grouped(
            Mat::from_fn(4, 1, |i, _| [-5.0, 5.0, 5.0, 5.0][i]).as_ref(),
            2,
        )
        .unwrap();
    let r = |x: f64| pdf(x, -5.0, 1.0) / (pdf(x, -5.0, 1.0) + pdf(x, 5.0, 4.0));
    let mut prior = NiwPrior::zeros(1);
    for (g, w0) in [0.5 * (r(-5.0) + r(5.0)), r(5.0)].into_iter().enumerate() {
        grouped.prior_into(g, &mut prior);
        let mu = -5.0 * w0 + 5.0 * (1.0 - w0);
        let phi = w0 * (1.0 + (-5.0 - mu).powi(2)) + (1.0 - w0) * (4.0 + (5.0 - mu).powi(2));
        assert!((prior.mu0[0] - mu).abs() < 1e-12 && (prior.phi[(0, 0)] - phi).abs() < 1e-12);
        assert!((prior.n0 - 7.0 / 10.0).abs() < 1e-15);
    }
    // Fitted to N = 2 < D + 2 points: n0 = −1/2 is floored at 0.
    let few = mixture_1d(&[-5.0, 5.0], &[1.0, 4.0], &[0.5, 0.5], 2);
    assert_eq!(
        few.inference(Mat::from_fn(1, 1, |_, _| 0.0).as_ref())
            .unwrap()
            .n0,
        0.0
    );
}

#[test]
fn one_em_step_matches_hand_computation() {
    let mut gmm = mixture_1d(&[0.0, 10.0], &[1.0, 1.0], &[0.5, 0.5], 4);
    let xs = [-1.0, 1.0, 9.0, 12.0];
    let report = gmm
        .update(Mat::from_fn(4, 1, |i, _| xs[i]).as_ref(), 1)
        .unwrap();
    let ll: f64 = xs
        .iter()
        .map(|&x| (0.5 * pdf(x, 0.0, 1.0) + 0.5 * pdf(x, 10.0, 1.0)).ln())
        .sum();
    assert!(!report.initialised && report.iterations == 1);
    assert!((report.log_likelihood - ll).abs() < 1e-10);
    // M-step with responsibilities r_n = P(cluster 0 | x_n).
    let r: Vec<f64> = xs
        .iter()
        .map(|&x| pdf(x, 0.0, 1.0) / (pdf(x, 0.0, 1.0) + pdf(x, 10.0, 1.0)))
        .collect();
    let n0: f64 = r.iter().sum();
    let m0 = r.iter().zip(&xs).map(|(r, x)| r * x).sum::<f64>() / n0;
    let v0 = r
        .iter()
        .zip(&xs)
        .map(|(r, x)| r * (x - m0).powi(2))
        .sum::<f64>()
        / n0
        + 1e-6;
    let k = nearest(&gmm, &[0.0]);
    assert!((gmm.means().nth(k).unwrap()[0] - m0).abs() < 1e-12);
    assert!((gmm.covariances().nth(k).unwrap()[(0, 0)] - v0).abs() < 1e-12);
    assert!((gmm.weights()[k] - n0 / 4.0).abs() < 1e-12);
}

#[test]
fn starved_clusters_are_rebooted_to_global_moments() {
    let mut gmm = mixture_1d(&[0.0, 1e3, 2e3], &[1.0; 3], &[1.0; 3], 4);
    let data = Mat::from_fn(4, 1, |i, _| [-1.0, 0.0, 1.0, 2.0][i]);
    assert_eq!(gmm.update(data.as_ref(), 1).unwrap().reboots, 2);
    // The rebooted clusters have the global moments (mean ½, variance 5/4), keep tiny masses.
    let (w, means, covs) = (
        gmm.weights(),
        gmm.means().collect::<Vec<_>>(),
        gmm.covariances().collect::<Vec<_>>(),
    );
    for k in 1..3 {
        assert!((means[k][0] - 0.5).abs() < 1e-12 && w[k] < 1e-4 / 3.0);
        assert!((covs[k][(0, 0)] - (1.25 + 1e-6)).abs() < 1e-12);
    }
    // The E-step reuses the first rebooted cluster's densities: same as without sharing.
    assert_eq!(
        (gmm.clusters[1].same_as, gmm.clusters[2].same_as),
        (None, Some(1))
    );
    let mut plain = gmm.clone();
    plain.clusters.iter_mut().for_each(|c| c.same_as = None);
    let xt = Mat::from_fn(1, 3, |_, j| [0.3, 5.0, -7.0][j]);
    let (mut a, mut b) = (Mat::zeros(3, 3), Mat::zeros(3, 3));
    log_obs(&gmm.clusters, &xt, a.as_mut(), false);
    log_obs(&plain.clusters, &xt, b.as_mut(), false);
    assert!((&a - &b).norm_max() < 1e-9, "{a:?} vs {b:?}");
}

#[test]
fn low_rank_whitening_matches_dense_cholesky() {
    let (d, n) = (10, 7);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let xt = Mat::from_fn(d, n, |_, _| StandardNormal.sample(&mut rng));
    // Three points carry the weight: Σ = ZZᵀ + εI with r = 3 < D/2.
    let w = [0.5, 0.0, 0.3, 0.0, 0.0, 0.2, 0.0];
    let mut scratch = Scratch::new(d, n);
    let mut low = Cluster::empty(d, 0.3f64.ln());
    low.fit(&xt, &w, M_STEP_JITTER, &mut scratch).unwrap();
    assert!(matches!(low.whitening, Whitening::LowRank { .. }));
    let dense = Cluster::dense(low.mean.clone(), low.cov.clone(), low.log_mass, 0).unwrap();
    assert!((low.half_log_det - dense.half_log_det).abs() < 1e-9 * dense.half_log_det.abs());
    let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
    low.log_density_into(&xt, 0, &mut scratch, &mut a);
    dense.log_density_into(&xt, 0, &mut scratch, &mut b);
    for (a, b) in a.iter().zip(&b) {
        assert!(
            (a - b).abs() < 1e-7 * b.abs().max(1.0),
            "low rank {a}, dense {b}"
        );
    }
}

#[test]
fn log_sum_exp_is_shifted_and_handles_minus_infinity() {
    assert!((log_sum_exp(&[1000.0, 1000.0]) - (1000.0 + 2f64.ln())).abs() < 1e-12);
    assert!((log_sum_exp(&[-1000.0, f64::NEG_INFINITY]) + 1000.0).abs() < 1e-12);
    assert_eq!(log_sum_exp(&[f64::NEG_INFINITY; 2]), f64::NEG_INFINITY);
}

#[test]
fn seeded_fit_is_deterministic_and_warm_start_stays_put() {
    let data = sample(&[0, 1, 2], &COUNTS, 7);
    let (mut a, mut b) = (Gmm::new(3, 5), Gmm::new(3, 5));
    a.update(data.as_ref(), 20).unwrap();
    b.update(data.as_ref(), 20).unwrap();
    assert!(a.means().zip(b.means()).all(|(ma, mb)| ma == mb));
    let before: Vec<Col<f64>> = a.means().map(|m| m.to_owned()).collect();
    let report = a.update(data.as_ref(), EM_MAX_ITERATIONS).unwrap();
    assert!(!report.initialised && report.converged);
    assert!(
        a.means()
            .zip(&before)
            .all(|(m, m0)| (m - m0).norm_max() < 1e-3)
    );
}
