//! The samples of one condition in one iteration, in the layout every step of [`crate::mdgps`]
//! reads: contiguous row-major x, u and o, row n·T + t for step t of sample n.
//!
//! With `dynamics.previous_command` the store also holds the planning state of every row,
//! x̃_t = [x_t; u_{t−1}] (u_{−1}: the start rest lengths, which the motors hold before the first
//! command), which the dynamics fit, the policy linearisation and the C-step's controllers read;
//! the cost still reads x_t.
//!
//! A sample is copied into its condition's store once, as it arrives — from shared memory in
//! [`crate::process`], from an in-process [`tt4_shared::trajectory::Trajectory`] in
//! [`crate::inprocess`] — and its source is dropped at once: the learner holds no shared-memory
//! chunk while it learns, and the iteration's steps borrow the store instead of copying again.

use crate::cost_expansion::Samples;
use anyhow::{Result, ensure};
use faer::MatRef;
use tt4_shared::config::DynamicsParams;
use tt4_shared::state::{ACTION_DIM as DU, REST_OFFSET, STATE_DIM as DX};
use tt4_shared::trajectory::TrajectoryView;

/// One condition's samples of an iteration; see the module documentation.
#[derive(Clone, Debug)]
pub struct SampleStore {
    horizon: usize,
    dim_o: usize,
    n: usize,
    x: Vec<f64>,
    u: Vec<f64>,
    o: Vec<f64>,
    /// Dimension of the planning state: DX, or DX + DU with the previous command.
    dim_plan: usize,
    /// The planning states (empty when they are the states).
    x_plan: Vec<f64>,
}

impl SampleStore {
    /// An empty store for samples of `horizon` steps with `dim_o`-dimensional observations.
    pub fn new(horizon: usize, dim_o: usize) -> Self {
        Self {
            horizon,
            dim_o,
            n: 0,
            x: Vec::new(),
            u: Vec::new(),
            o: Vec::new(),
            dim_plan: DX,
            x_plan: Vec::new(),
        }
    }

    /// The planning state of `dynamics` (empty stores only): x̃_t = [x_t; u_{t−1}] with
    /// `previous_command`, else x_t.
    pub fn planning(mut self, dynamics: &DynamicsParams) -> Self {
        assert!(
            self.is_empty(),
            "the planning state is chosen before any sample"
        );
        self.dim_plan = dynamics.plan_dim();
        self
    }

    /// Dimension of the planning state (the dynamics' and the local controllers' x).
    pub fn plan_dim(&self) -> usize {
        self.dim_plan
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }
    pub fn dim_o(&self) -> usize {
        self.dim_o
    }
    /// Sample positions, including any [`Self::put`] left unfilled.
    pub fn len(&self) -> usize {
        self.n
    }
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Copies `sample` in after the last position.
    pub fn push(&mut self, sample: &dyn TrajectoryView) -> Result<()> {
        self.put(self.n, sample)
    }

    /// Copies `sample` in at `position`, first growing the store to hold it. Samples arrive out
    /// of order from the workers but are learned from in sample order, so each goes straight to
    /// its own place; positions never filled (rejected rollouts) are dropped by [`Self::retain`].
    pub fn put(&mut self, position: usize, sample: &dyn TrajectoryView) -> Result<()> {
        let (t_, d_o) = (self.horizon, self.dim_o);
        let lens = (sample.x().len(), sample.u().len(), sample.o().len());
        ensure!(
            lens == (t_ * DX, t_ * DU, t_ * d_o),
            "sample {position}: (x, u, o) lengths {lens:?} do not match T = {t_}, dO = {d_o}"
        );
        if position >= self.n {
            self.n = position + 1;
            self.x.resize(self.n * t_ * DX, 0.0);
            self.u.resize(self.n * t_ * DU, 0.0);
            self.o.resize(self.n * t_ * d_o, 0.0);
        }
        let at = |d: usize| position * t_ * d..(position + 1) * t_ * d;
        self.x[at(DX)].copy_from_slice(sample.x());
        self.u[at(DU)].copy_from_slice(sample.u());
        self.o[at(d_o)].copy_from_slice(sample.o());
        if self.dim_plan != DX {
            let dp = self.dim_plan;
            self.x_plan.resize(self.n * t_ * dp, 0.0);
            let (x, u) = (sample.x(), sample.u());
            for (t, row) in self.x_plan[at(dp)].chunks_exact_mut(dp).enumerate() {
                row[..DX].copy_from_slice(&x[t * DX..(t + 1) * DX]);
                row[DX..].copy_from_slice(match t {
                    0 => &x[REST_OFFSET..REST_OFFSET + DU],
                    _ => &u[(t - 1) * DU..t * DU],
                });
            }
        }
        Ok(())
    }

    /// Keeps the positions for which `keep` holds, in order, closing the gaps in place.
    pub fn retain(&mut self, mut keep: impl FnMut(usize) -> bool) {
        let (t_, d_o) = (self.horizon, self.dim_o);
        let mut kept = 0;
        for i in 0..self.n {
            if !keep(i) {
                continue;
            }
            if kept != i {
                let dp = self.dim_plan;
                for (v, d) in [
                    (&mut self.x, DX),
                    (&mut self.u, DU),
                    (&mut self.o, d_o),
                    (&mut self.x_plan, dp),
                ] {
                    if !v.is_empty() {
                        v.copy_within(i * t_ * d..(i + 1) * t_ * d, kept * t_ * d);
                    }
                }
            }
            kept += 1;
        }
        self.n = kept;
        self.x.truncate(kept * t_ * DX);
        self.u.truncate(kept * t_ * DU);
        self.o.truncate(kept * t_ * d_o);
        if !self.x_plan.is_empty() {
            self.x_plan.truncate(kept * t_ * self.dim_plan);
        }
    }

    /// States of every sample (n·T × dX).
    pub fn x(&self) -> &[f64] {
        &self.x
    }
    /// Actions of every sample (n·T × dU).
    pub fn u(&self) -> &[f64] {
        &self.u
    }
    /// Observations of every sample (n·T × dO).
    pub fn o(&self) -> &[f64] {
        &self.o
    }
    /// Planning states of every sample (n·T × [`Self::plan_dim`]).
    pub fn x_plan(&self) -> &[f64] {
        if self.dim_plan == DX {
            &self.x
        } else {
            &self.x_plan
        }
    }
    /// Each sample's planning states as a T × [`Self::plan_dim`] matrix.
    pub fn x_plan_refs(&self) -> Vec<MatRef<'_, f64>> {
        let (t_, dp) = (self.horizon, self.dim_plan);
        (0..self.n)
            .map(|i| MatRef::from_row_major_slice(&self.x_plan()[i * t_ * dp..][..t_ * dp], t_, dp))
            .collect()
    }
    /// States of sample `i` (T × dX).
    pub fn x_of(&self, i: usize) -> &[f64] {
        &self.x[i * self.horizon * DX..(i + 1) * self.horizon * DX]
    }
    /// Actions of sample `i` (T × dU).
    pub fn u_of(&self, i: usize) -> &[f64] {
        &self.u[i * self.horizon * DU..(i + 1) * self.horizon * DU]
    }

    /// The states and actions as the cost expansion and PI² take them.
    pub fn xu(&self) -> Samples<'_> {
        Samples::new(self.n, self.horizon, DX, DU, &self.x, &self.u)
    }
    /// Each sample's actions as a T × dU matrix.
    pub fn u_refs(&self) -> Vec<MatRef<'_, f64>> {
        (0..self.n)
            .map(|i| MatRef::from_row_major_slice(self.u_of(i), self.horizon, DU))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tt4_shared::trajectory::Trajectory;

    fn trajectory(horizon: usize, dim_o: usize, value: f64) -> Trajectory {
        let mut t = Trajectory::zeros(horizon, dim_o);
        for v in [&mut t.x, &mut t.u, &mut t.o] {
            v.fill(value);
        }
        t
    }

    #[test]
    fn samples_put_out_of_order_are_kept_in_position_order_without_the_gaps() {
        let (t_, d_o) = (3, 2);
        let mut store = SampleStore::new(t_, d_o);
        store.put(3, &trajectory(t_, d_o, 3.0)).unwrap();
        store.put(0, &trajectory(t_, d_o, 0.0)).unwrap();
        store.put(2, &trajectory(t_, d_o, 2.0)).unwrap();
        assert_eq!(store.len(), 4);
        store.retain(|i| i != 1);
        assert_eq!(store.len(), 3);
        for (i, want) in [0.0, 2.0, 3.0].into_iter().enumerate() {
            assert!(store.x_of(i).iter().all(|&v| v == want));
            assert!(store.u_of(i).iter().all(|&v| v == want));
        }
        assert_eq!(store.o().len(), 3 * t_ * d_o);
        assert_eq!(store.o()[2 * t_ * d_o], 3.0);
        assert!(store.put(0, &trajectory(t_ + 1, d_o, 0.0)).is_err());
    }

    #[test]
    fn the_planning_state_appends_the_previous_command_and_follows_retain() {
        let (t_, d_o) = (3, 1);
        let dynamics = DynamicsParams {
            previous_command: true,
            ..Default::default()
        };
        let mut store = SampleStore::new(t_, d_o).planning(&dynamics);
        assert_eq!(store.plan_dim(), DX + DU);
        for (position, value) in [(1, 1.0), (0, 0.0)] {
            let mut t = trajectory(t_, d_o, value);
            for (k, u) in t.u.iter_mut().enumerate() {
                *u = value + 10.0 + (k / DU) as f64;
            }
            store.put(position, &t).unwrap();
        }
        store.retain(|i| i == 1);
        let p = store.x_plan_refs()[0];
        for t in 0..t_ {
            assert!((0..DX).all(|i| p[(t, i)] == 1.0));
            // Step 0: the start rest lengths; then the command of the step before.
            let want = if t == 0 { 1.0 } else { 11.0 + (t - 1) as f64 };
            assert!((DX..DX + DU).all(|i| p[(t, i)] == want), "step {t}");
        }
        let plain = SampleStore::new(t_, d_o);
        assert_eq!(plain.plan_dim(), DX);
    }
}
