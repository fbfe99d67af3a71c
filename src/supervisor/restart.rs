//! The restart policy: which child that died is started again, after how long, and when the
//! supervisor gives up.
//!
//! A worker that dies is restarted at once: the learner re-assigns its work, so a crash costs one
//! round. Restarts are counted over the run; more than `4 × workers + 8` is a bug (a worker that
//! dies at once every time), not a fault, and ends the run. The gateway's robot link may fail at
//! once every time (robot off, wrong address): it is restarted after 1, 2 and 4 s, and after the
//! third failure training goes on without it.

use super::Role;
use anyhow::{Result, bail};
use std::time::Duration;

/// Gateway failures after which training goes on without the gateway.
pub const GATEWAY_ATTEMPTS: u32 = 3;

/// What to do with a child that died.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decision {
    /// Start it again once `after` has passed.
    Restart { after: Duration },
    /// Leave it dead; the run goes on without it.
    Abandon,
}

/// Counts the run's restarts and decides each one.
#[derive(Debug)]
pub struct RestartPolicy {
    max_restarts: usize,
    gateway_failures: u32,
}

impl RestartPolicy {
    /// The policy of a run with `workers` worker processes in all.
    pub fn for_workers(workers: usize) -> Self {
        Self {
            max_restarts: 4 * workers + 8,
            gateway_failures: 0,
        }
    }

    /// Decides what to do with `role`, which died; `restarts` is the number recorded so far
    /// (this one included). An error ends the run.
    pub fn on_crash(&mut self, role: Role, restarts: usize) -> Result<Decision> {
        if role == Role::Gateway {
            if self.gateway_failures >= GATEWAY_ATTEMPTS {
                return Ok(Decision::Abandon);
            }
            self.gateway_failures += 1;
        }
        if restarts > self.max_restarts {
            bail!(
                "more than {} worker restarts: giving up (see the logs/ of the run directory)",
                self.max_restarts
            );
        }
        let after = match role {
            // A robot link that fails at once should not spin.
            Role::Gateway => Duration::from_millis(500 << self.gateway_failures),
            _ => Duration::ZERO,
        };
        Ok(Decision::Restart { after })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn workers_restart_at_once_until_the_budget_is_spent() {
        let mut p = RestartPolicy::for_workers(1);
        for n in 1..=12 {
            assert_eq!(
                p.on_crash(Role::Worker(0), n).unwrap(),
                Decision::Restart {
                    after: Duration::ZERO
                }
            );
        }
        let e = p.on_crash(Role::Worker(1), 13).unwrap_err();
        assert!(
            e.to_string().contains("more than 12 worker restarts"),
            "{e}"
        );
    }

    #[test]
    fn the_gateway_backs_off_then_is_abandoned() {
        let mut p = RestartPolicy::for_workers(6);
        let waits: Vec<Decision> = (1..=4)
            .map(|n| p.on_crash(Role::Gateway, n).unwrap())
            .collect();
        let restart = |ms| Decision::Restart {
            after: Duration::from_millis(ms),
        };
        assert_eq!(
            waits,
            [
                restart(1000),
                restart(2000),
                restart(4000),
                Decision::Abandon
            ]
        );
    }
}
