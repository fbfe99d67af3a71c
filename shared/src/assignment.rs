//! Who samples what. Conditions are dealt to workers round robin; with more workers than
//! conditions, each condition's rollouts are split among the workers that own it. Every process
//! computes the same split from (number of workers, conditions, samples), and every rollout's seed
//! comes from (run seed, iteration, condition, sample), so results never depend on the split.

/// Workers that own condition index `m` (of `conditions`), ascending.
pub fn owners(m: usize, workers: usize, conditions: usize) -> Vec<usize> {
    assert!(workers > 0 && conditions > 0);
    if workers <= conditions {
        vec![m % workers]
    } else {
        (0..workers).filter(|w| w % conditions == m).collect()
    }
}

/// The (condition index, sample) pairs worker `w` must roll out in one iteration, in order.
pub fn items(w: usize, workers: usize, conditions: usize, samples: usize) -> Vec<(usize, usize)> {
    items_in(w, workers, conditions, 0..samples)
}

/// The same for the sample indices `samples` (a replacement round asks for N more, from N·r).
pub fn items_in(
    w: usize,
    workers: usize,
    conditions: usize,
    samples: std::ops::Range<usize>,
) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for m in 0..conditions {
        let own = owners(m, workers, conditions);
        if let Some(k) = own.iter().position(|&o| o == w) {
            let mine = samples.clone().filter(|s| s % own.len() == k);
            out.extend(mine.map(|s| (m, s)));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all(workers: usize, conditions: usize, samples: usize) -> Vec<(usize, usize)> {
        let mut v: Vec<_> = (0..workers)
            .flat_map(|w| items(w, workers, conditions, samples))
            .collect();
        v.sort();
        v
    }

    #[test]
    fn every_rollout_is_assigned_exactly_once() {
        for workers in 1..=14 {
            for conditions in 1..=7 {
                let expected: Vec<_> = (0..conditions)
                    .flat_map(|m| (0..5).map(move |s| (m, s)))
                    .collect();
                assert_eq!(
                    all(workers, conditions, 5),
                    expected,
                    "{workers} workers, {conditions} conditions"
                );
            }
        }
    }

    #[test]
    fn few_workers_own_whole_conditions_and_many_split_them() {
        assert_eq!(
            items(1, 2, 6, 2),
            vec![(1, 0), (1, 1), (3, 0), (3, 1), (5, 0), (5, 1)]
        );
        assert_eq!(owners(0, 12, 6), vec![0, 6]);
        assert_eq!(items(6, 12, 6, 4), vec![(0, 1), (0, 3)]);
    }

    #[test]
    fn a_replacement_round_splits_its_indices_like_the_first() {
        assert_eq!(items_in(6, 12, 6, 4..8), vec![(0, 5), (0, 7)]);
        assert_eq!(
            items_in(0, 1, 2, 3..5),
            vec![(0, 3), (0, 4), (1, 3), (1, 4)]
        );
        // Every index of the round is owned exactly once.
        let mut all: Vec<_> = (0..4).flat_map(|w| items_in(w, 4, 3, 6..9)).collect();
        all.sort();
        let expected: Vec<_> = (0..3).flat_map(|m| (6..9).map(move |s| (m, s))).collect();
        assert_eq!(all, expected);
    }
}
