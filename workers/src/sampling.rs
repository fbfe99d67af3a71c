//! One training rollout as a worker runs it: the controller the iteration samples from, and the
//! rollout written into a loaned trajectory.

use tt4_shared::controller::Controller;
use tt4_shared::controller::policy::{LinearGaussianController, PolicyController};
use tt4_shared::cost::StepCost;
use tt4_shared::ipc::{SamplingMode, TrajectoryViewsMut};
use tt4_shared::linear_gaussian::LinearGaussian;
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::obs::ObservationSpace;
use tt4_shared::rollout::{self, RolloutOptions, RolloutSummary, SampleId, TrajectoryBuffers};
use tt4_shared::sim::Simulator;

/// The controller of one rollout: the noisy global policy (on-policy) or a local controller.
pub fn controller_for(
    mode: SamplingMode,
    policy: &MlpPolicy,
    policy_noise_scale: f64,
    local: Option<&LinearGaussian>,
) -> Option<Box<dyn Controller>> {
    match mode {
        SamplingMode::OnPolicy => Some(Box::new(PolicyController::with_noise(
            policy.clone(),
            policy_noise_scale,
        ))),
        SamplingMode::LocalController => local.map(|law| {
            Box::new(LinearGaussianController { law: law.clone() }) as Box<dyn Controller>
        }),
    }
}

/// Everything a rollout needs besides its controller.
pub struct RolloutContext<'a> {
    pub start: &'a Simulator,
    pub obs: &'a ObservationSpace,
    pub cost: &'a StepCost,
    pub opts: RolloutOptions,
}

/// Runs one rollout straight into `views` (a loaned shared-memory sample).
pub fn roll_into(
    ctx: &RolloutContext<'_>,
    controller: &mut dyn Controller,
    id: SampleId,
    views: TrajectoryViewsMut<'_>,
) -> RolloutSummary {
    let out = TrajectoryBuffers {
        x: views.x,
        u: views.u,
        o: views.o,
        cost: views.cost,
    };
    rollout::sample_into(ctx.start, controller, ctx.obs, ctx.cost, ctx.opts, id, out)
}
