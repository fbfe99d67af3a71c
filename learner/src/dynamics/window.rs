//! The trajectories the dynamics prior is fitted to: the most recent `max_samples` of each
//! condition, kept across iterations. This is the only copy of them that outlives an
//! iteration's [`crate::samples::SampleStore`]s, and the only place the cap applies:
//! [`super::DynamicsPrior::update`] reads the window in place and keeps none of it.

use faer::{Mat, MatRef};
use std::collections::VecDeque;

/// Per condition, (x: T × dX, u: T × dU) of its last `max_samples` trajectories, oldest first.
#[derive(Clone, Debug)]
pub struct SampleWindow {
    max_samples: usize,
    kept: Vec<VecDeque<(Mat<f64>, Mat<f64>)>>,
}

impl SampleWindow {
    /// An empty window over `conditions` conditions.
    pub fn new(conditions: usize, max_samples: usize) -> Self {
        Self {
            max_samples,
            kept: vec![VecDeque::new(); conditions],
        }
    }

    pub fn conditions(&self) -> usize {
        self.kept.len()
    }

    /// Trajectories kept for `condition`.
    pub fn count(&self, condition: usize) -> usize {
        self.kept.get(condition).map_or(0, VecDeque::len)
    }

    /// Appends a trajectory of `condition` (growing the window to that many conditions), then
    /// drops the condition's oldest beyond `max_samples`.
    pub fn push(&mut self, condition: usize, x: Mat<f64>, u: Mat<f64>) {
        if self.kept.len() <= condition {
            self.kept.resize_with(condition + 1, VecDeque::new);
        }
        let kept = &mut self.kept[condition];
        kept.push_back((x, u));
        while kept.len() > self.max_samples {
            kept.pop_front();
        }
    }

    /// The trajectories of `condition`, oldest first.
    pub fn trajectories(
        &self,
        condition: usize,
    ) -> impl ExactSizeIterator<Item = (&Mat<f64>, &Mat<f64>)> {
        self.kept[condition].iter().map(|(x, u)| (x, u))
    }

    /// Every trajectory, condition by condition, oldest first.
    pub fn all(&self) -> impl Iterator<Item = (MatRef<'_, f64>, MatRef<'_, f64>)> {
        self.kept
            .iter()
            .flatten()
            .map(|(x, u)| (x.as_ref(), u.as_ref()))
    }
}
