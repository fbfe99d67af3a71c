//! The follow mode's IPC thread: the run's policy subscriber and the hardware-trajectory
//! publisher, and the trajectory being assembled from the control loop's rows.

use super::{FollowStatus, GATEWAY_WORKER_ID, HARDWARE_CONDITION, PolicySlot, Row};
use crate::gateway::CycleKind;
use anyhow::Result;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;
use std::time::Duration;
use tt4_shared::ipc::{
    IpcNode, PolicySubscriber, RunDomain, TrajectoryHeader, TrajectoryPublisher, TrajectoryStream,
};
use tt4_shared::state::{ACTION_DIM, REST_OFFSET, STATE_DIM};
use tt4_shared::trajectory::Invalid;

/// The IPC thread's ports and the trajectory being assembled. Ports drop before the node.
pub(super) struct Ipc {
    policy: PolicySubscriber,
    trajectories: TrajectoryPublisher,
    _node: IpcNode,
    horizon: usize,
    dim_o: usize,
    rows: Vec<Row>,
    sample: u32,
}

impl Ipc {
    pub(super) fn open(domain: &RunDomain, dim_o: usize, horizon: usize) -> Result<Self> {
        let node = domain.create_node("tt4-gateway")?;
        let policy = PolicySubscriber::new(&node, domain)?;
        let trajectories =
            TrajectoryPublisher::on(&node, domain, TrajectoryStream::Hardware, horizon, dim_o)?;
        Ok(Self {
            policy,
            trajectories,
            _node: node,
            horizon,
            dim_o,
            rows: Vec::with_capacity(horizon),
            sample: 0,
        })
    }

    pub(super) fn serve(
        &mut self,
        rows: Receiver<Row>,
        slot: &Mutex<Option<PolicySlot>>,
        stop: &AtomicBool,
        status: &FollowStatus,
    ) -> Result<()> {
        loop {
            let stopping = stop.load(Ordering::Relaxed);
            // Sleeps on the policy event, so rows wait at most this long.
            if let Some(p) = self
                .policy
                .receive_latest_timeout(Duration::from_millis(20))?
            {
                let update = PolicySlot {
                    version: p.version(),
                    iteration: p.header().iteration,
                    params: p.params().to_vec(),
                };
                *slot.lock().unwrap_or_else(|e| e.into_inner()) = Some(update);
                status.policies_received.fetch_add(1, Ordering::Relaxed);
            }
            while let Ok(row) = rows.try_recv() {
                self.push(row, status);
            }
            if stopping {
                self.flush(Some(Invalid::Aborted), status);
                return Ok(());
            }
        }
    }

    fn push(&mut self, row: Row, status: &FollowStatus) {
        match row.kind {
            CycleKind::Command | CycleKind::PilotRelax => {
                if self
                    .rows
                    .last()
                    .is_some_and(|last| last.policy_version != row.policy_version)
                {
                    self.flush(None, status);
                }
                self.rows.push(row);
                if self.rows.len() == self.horizon {
                    self.flush(None, status);
                }
            }
            // A hold repeats a command without a new measurement: not a row.
            CycleKind::Hold => {}
            CycleKind::LinkLost => self.flush(Some(Invalid::Aborted), status),
        }
    }

    /// Publishes the rows held as one trajectory; failures are logged, never fatal.
    fn flush(&mut self, invalid: Option<Invalid>, status: &FollowStatus) {
        let Some(first) = self.rows.first() else {
            return;
        };
        let header = TrajectoryHeader {
            policy_version: first.policy_version,
            iteration: first.iteration,
            condition: HARDWARE_CONDITION,
            sample: self.sample,
            worker_id: GATEWAY_WORKER_ID,
            horizon: self.rows.len() as u32,
            ..TrajectoryHeader::default()
        };
        let sent = self.trajectories.loan(header).and_then(|mut loan| {
            loan.set_validity(invalid);
            let v = loan.buffers();
            let d = self.dim_o;
            for (t, row) in self.rows.iter().enumerate() {
                let x = &mut v.x[t * STATE_DIM..(t + 1) * STATE_DIM];
                x[..row.timing.len()].copy_from_slice(&row.timing);
                for (xi, &e) in x[REST_OFFSET..].iter_mut().zip(&row.encoders) {
                    *xi = e as f64;
                }
                for (ui, &c) in v.u[t * ACTION_DIM..(t + 1) * ACTION_DIM]
                    .iter_mut()
                    .zip(&row.u)
                {
                    *ui = c as f64;
                }
                v.o[t * d..(t + 1) * d].copy_from_slice(&row.obs[..d]);
            }
            loan.send()
        });
        match sent {
            Ok(_) => {
                status.trajectories_sent.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => tracing::warn!("publishing a hardware trajectory: {e}"),
        }
        self.sample = self.sample.wrapping_add(1);
        self.rows.clear();
    }
}
