//! Who samples what. Conditions are dealt to workers round robin; with more workers than
//! conditions, each condition's rollouts are split among the workers that own it. Every process
//! computes the same split from (number of workers, conditions, samples), and every rollout's seed
//! comes from (run seed, iteration, condition, sample), so results never depend on the split.
//!
//! The workers of a round are a [`Roster`] of worker ids: the host's own workers, plus those of
//! joined hosts while they are connected. The split is made over the roster's members in
//! ascending id order, so it is the same whichever host each id lives on.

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

/// The worker ids taking part in a round: bit w is worker w (ids below 64, the width of
/// [`crate::Command`]'s condition mask).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Roster(pub u64);

impl Roster {
    /// Workers `first .. first + count`.
    pub fn range(first: usize, count: usize) -> Self {
        assert!(
            first + count <= 64,
            "worker ids {first}..{} exceed 63",
            first + count
        );
        Self((first..first + count).fold(0, |bits, w| bits | 1 << w))
    }

    /// Worker `w`'s share of jobs 0..n: the members in id order take consecutive blocks of
    /// as equal sizes as can be (neighbouring jobs, such as one robot's runs, stay together);
    /// none if `w` is not a member.
    pub fn share(&self, w: usize, n: usize) -> Vec<usize> {
        let Some(rank) = self.ids().iter().position(|&m| m == w) else {
            return Vec::new();
        };
        let len = self.len();
        (rank * n / len..(rank + 1) * n / len).collect()
    }

    /// The members, ascending.
    pub fn ids(&self) -> Vec<usize> {
        (0..64).filter(|w| self.0 >> w & 1 == 1).collect()
    }

    pub fn len(&self) -> usize {
        self.0.count_ones() as usize
    }

    pub fn is_empty(&self) -> bool {
        self.0 == 0
    }

    pub fn contains(&self, w: usize) -> bool {
        w < 64 && self.0 >> w & 1 == 1
    }

    pub fn union(self, other: Self) -> Self {
        Self(self.0 | other.0)
    }

    /// Members of `self` that `other` lacks.
    pub fn without(self, other: Self) -> Self {
        Self(self.0 & !other.0)
    }

    /// The members that own condition `m` (of `conditions`), ascending.
    pub fn owners(&self, m: usize, conditions: usize) -> Vec<usize> {
        let ids = self.ids();
        owners(m, ids.len(), conditions)
            .into_iter()
            .map(|k| ids[k])
            .collect()
    }

    /// The (condition, sample) pairs of `samples` that member `w` rolls out (none if `w` is not
    /// a member).
    pub fn items_in(
        &self,
        w: usize,
        conditions: usize,
        samples: std::ops::Range<usize>,
    ) -> Vec<(usize, usize)> {
        let ids = self.ids();
        match ids.iter().position(|&id| id == w) {
            Some(k) => items_in(k, ids.len(), conditions, samples),
            None => Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_share_deals_consecutive_blocks_of_jobs_over_the_members() {
        let r = Roster(0b110_0001); // workers 0, 5, 6
        assert_eq!(r.share(0, 7), [0, 1]);
        assert_eq!(r.share(5, 7), [2, 3]);
        assert_eq!(r.share(6, 7), [4, 5, 6]);
        assert!(r.share(1, 7).is_empty());
        let mut all: Vec<usize> = r.ids().iter().flat_map(|&w| r.share(w, 7)).collect();
        all.sort_unstable();
        assert_eq!(all, (0..7).collect::<Vec<_>>());
    }

    #[test]
    fn a_roster_splits_like_the_same_number_of_local_workers() {
        // Workers {0, 5, 6} (one local, two on a joined host) split as workers {0, 1, 2} do.
        let roster = Roster(1 | 1 << 5 | 1 << 6);
        let dense = Roster::range(0, 3);
        for (w, k) in [(0, 0), (5, 1), (6, 2)] {
            assert_eq!(roster.items_in(w, 6, 0..5), dense.items_in(k, 6, 0..5));
        }
        assert_eq!(roster.owners(4, 6), vec![5]);
        assert!(roster.items_in(1, 6, 0..5).is_empty());
        assert_eq!(roster.without(Roster::range(5, 2)), Roster(1));
        assert_eq!(Roster::range(0, 64).len(), 64);
    }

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
