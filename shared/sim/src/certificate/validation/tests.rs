use super::*;
use crate::certificate::{CellVerdict, CertificateConfig, robot_seed};
use crate::params::SimConfig;

/// The run seed of the embedded defaults' headline run.
const SEED: u64 = 1;

fn summary(k: usize, nominal_m: f64, shortfall: f64) -> ValidationSummary {
    ValidationSummary {
        policy_iteration: k,
        nominal_m,
        nominal_runs: 6,
        shortfall,
        cells: vec![CellVerdict::judge("c", &[nominal_m], nominal_m)],
    }
}

#[test]
fn the_default_set_runs_the_nominal_robot_from_every_base_and_each_cell_from_every_base() {
    let set = ValidationSet::new(
        &SimConfig::tt4_hardware(),
        &ValidationConfig::default(),
        &CertificateConfig::default(),
        &DeploymentConfig::default(),
        SEED,
    )
    .unwrap();
    let jobs = set.jobs();
    assert_eq!(jobs.len(), 6 + 4 * 2 * 2);
    for cell in std::iter::once(None).chain((0..4).map(Some)) {
        let mut bases: Vec<usize> = jobs
            .iter()
            .filter(|j| j.cell == cell)
            .map(|j| j.base)
            .collect();
        bases.sort_unstable();
        bases.dedup();
        let want = if cell.is_none() { 6 } else { 4 };
        assert_eq!(bases.len(), want, "cell {cell:?}: distinct bases {bases:?}");
    }
    // Robot k of cell c is not the certificate's robot k of cell c.
    let cert = robot_seed(SEED, 0, 0);
    let val = super::super::robots::stream_robot_seed(VALIDATION_STREAM, SEED, 0, 0);
    assert_ne!(cert, val);
}

#[test]
fn every_iterate_from_the_first_validated_and_always_the_last() {
    let v = ValidationConfig::default();
    let validated: Vec<usize> = (0..15).filter(|&k| v.validates(k, 15)).collect();
    assert_eq!(validated, (9..15).collect::<Vec<_>>());
    assert_eq!(
        (0..5).filter(|&k| v.validates(k, 5)).collect::<Vec<_>>(),
        [4]
    );
    let off = ValidationConfig {
        robots_per_cell: 0,
        ..v
    };
    assert!((0..15).all(|k| !off.validates(k, 15)));
}

#[test]
fn selection_takes_the_smallest_shortfall_among_the_fast_enough_and_the_later_on_a_tie() {
    let hand = 5.0;
    let candidates = vec![
        summary(8, 10.0, 0.0), // 2× the hand gait: not eligible, however steady
        summary(9, 20.0, 0.05),
        summary(10, 20.0, 0.02),
        summary(11, 21.0, 0.02),
        summary(14, 22.0, 0.09),
    ];
    let s = select(candidates.clone(), hand, 14);
    assert_eq!((s.chosen, s.last, s.eligible), (11, 14, true));
    let slow: Vec<ValidationSummary> = candidates
        .into_iter()
        .map(|c| ValidationSummary {
            nominal_m: 10.0,
            ..c
        })
        .collect();
    let s = select(slow, hand, 14);
    assert_eq!((s.chosen, s.eligible), (14, false));
}

#[test]
fn a_job_repeats_bit_for_bit_and_the_summary_judges_runs_against_the_nominal_mean() {
    let validation = ValidationConfig {
        robots_per_cell: 1,
        runs_per_robot: 1,
        seconds: 1.0,
        from_iteration: 0,
    };
    let set = ValidationSet::new(
        &SimConfig::tt4_hardware(),
        &validation,
        &CertificateConfig::default(),
        &DeploymentConfig::default(),
        SEED,
    )
    .unwrap();
    let policy = crate::mlp::MlpPolicy::new(crate::obs::ObservationSpace::acc6(), &[8], 24, 3);
    let last = set.jobs().len() - 1;
    let a = set.run(&policy, last).unwrap();
    let b = set.run(&policy, last).unwrap();
    assert_eq!(a.to_bits(), b.to_bits());
    // Nominal runs of 2 m; cell runs of 2, 1.6, 1.0 and 0.4 m.
    let distances = [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 1.6, 1.0, 0.4];
    let s = set.judge(7, &distances);
    assert_eq!((s.policy_iteration, s.nominal_runs), (7, 6));
    assert_eq!(s.nominal_m, 2.0);
    let want = (0.0 + 0.05 + 0.35 + 0.65) / 4.0;
    assert!((s.shortfall - want).abs() < 1e-12, "{}", s.shortfall);
    let below: Vec<usize> = s.cells.iter().map(|c| c.runs_below).collect();
    assert_eq!(below, [0, 0, 1, 1]);
}
