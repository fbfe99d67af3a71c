//! Whether a policy is safe to deploy, judged as the robot judges it: run by run.
//!
//! On the robot every run starts from one base, lasts 60 s and is judged alone; one robot's run
//! varies by a third between repeats. So the bar is a distribution of runs, not a mean over a
//! robot's bases: for each cell of robots that are not the model (100 ms loop, ±20 % motors,
//! 5 % cable asymmetry, the three together), at most [`BAR_SHARE_BELOW`] of its runs may fall
//! below [`BAR_FRACTION`] of the nominal robot's mean run and none below [`FLOOR_FRACTION`];
//! the nominal mean must be at least [`BAR_HAND_RATIO`] times the hand-engineered gait's.
//! [`Certificate::judge`] turns the runs' distances into that verdict; `measure` ([`certify`]) makes the
//! runs as the gateway runs a policy (calibrated, sampling at its default noise, its targets
//! rate-limited as the policy's deployment says, on a jittered link), on robots drawn from the run seed on a stream that training never draws from
//! ([`RobotSet`] draws and runs them). [`validation`] runs the same kind of runs on another stream
//! for every iterate of a training run, and chooses the iterate `up` hands over.

mod measure;
mod robots;
pub mod validation;

pub use measure::{CertificateConfig, bar_cells, certify, certify_runs, measure_runs, robot_seed};
pub use robots::{DrawnRobot, RobotSet};
pub use tt4_policy::verdict::*;
pub use validation::{Selection, ValidationConfig, ValidationSet, ValidationSummary};
