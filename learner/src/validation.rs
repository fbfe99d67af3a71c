//! The learner's side of validation ([`tt4_shared::certificate::validation`]): it asks the
//! workers of its host for the validation runs of the policy each iteration samples (they make
//! them while it computes), gathers them, and before it logs iteration k waits until policy
//! version k's are all in, so `metrics.jsonl` carries each iterate's validation figures. After
//! the last iteration it has the last policy validated, chooses the iterate by the documented
//! rule and writes `policy.safetensors` (the choice), `policy-last.safetensors` and
//! `selection.json`.
//!
//! Validation runs only on this host's workers (joined hosts sample but do not validate). It
//! never changes training: its runs draw from streams no training rollout draws from, the
//! workers make them only once their rollouts are delivered, and the learner reads them
//! between steps it takes anyway.

use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use tracing::{info, warn};
use tt4_shared::assignment::Roster;
use tt4_shared::certificate::validation::select;
use tt4_shared::certificate::{ValidationSet, ValidationSummary};
use tt4_shared::config::TrainConfig;
use tt4_shared::ipc::{
    Command, CommandPublisher, EventWaiter, ValidationRunSubscriber, Wake, Wakeable,
};
use tt4_shared::mlp::MlpPolicy;
use tt4_shared::run::{RunDir, write_atomic};
use tt4_shared::supervision::supervisor_gone;

/// The validation runs gathered so far, per policy version.
pub struct Validations {
    set: ValidationSet,
    subscriber: ValidationRunSubscriber,
    /// The workers the runs are dealt over.
    roster: Roster,
    runs: BTreeMap<u64, Vec<Option<f64>>>,
    /// The workers' time on the runs received since [`Self::take_worked`] last took it.
    worked: Duration,
}

/// What waiting for validation runs needs of the learner: its wait set, its command channel
/// (to ask again) and how long runs may take to arrive.
pub struct Asking<'a> {
    pub waiter: &'a EventWaiter,
    pub commands: &'a CommandPublisher,
    pub timeout: Duration,
}

/// The learner was asked to stop while it waited for validation runs.
#[derive(Debug, thiserror::Error)]
#[error("stopped on signal")]
pub struct Stopped;

impl Validations {
    /// None when `[validation]` is off.
    pub fn new(
        config: &TrainConfig,
        subscriber: ValidationRunSubscriber,
        roster: Roster,
    ) -> Result<Option<Self>> {
        if !config.validation.is_on() {
            return Ok(None);
        }
        let set = ValidationSet::new(
            &config.sim,
            &config.validation,
            &config.certificate,
            &config.deployment,
            config.seed,
        )?;
        Ok(Some(Self {
            set,
            subscriber,
            roster,
            runs: BTreeMap::new(),
            worked: Duration::ZERO,
        }))
    }

    /// Whether iteration `k` (whose samples use policy version k, the policy after iteration
    /// k − 1) asks for that policy's validation runs.
    pub fn asks(config: &TrainConfig, k: usize) -> bool {
        k > 0 && config.validation.validates(k - 1, config.iterations)
    }

    /// Version `version`'s runs are asked for: gather them.
    pub fn expect(&mut self, version: u64) {
        self.runs
            .entry(version)
            .or_insert_with(|| vec![None; self.set.jobs().len()]);
    }

    /// The workers the runs are dealt over.
    pub fn roster(&self) -> Roster {
        self.roster
    }

    /// Takes in every run that arrived.
    pub fn receive(&mut self) -> Result<()> {
        while let Some(r) = self.subscriber.receive()? {
            self.worked += Duration::from_nanos(r.run_ns);
            let Some(slots) = self.runs.get_mut(&r.version) else {
                continue;
            };
            let Some(slot) = slots.get_mut(r.job as usize) else {
                continue;
            };
            if r.failed != 0 {
                warn!(
                    version = r.version,
                    job = r.job,
                    "a validation run failed: counted as 0 m"
                );
            }
            slot.get_or_insert(if r.failed != 0 { 0.0 } else { r.distance_m });
        }
        Ok(())
    }

    /// The workers' time on the runs received since the last call (each run counts once it
    /// arrives, whatever its version), for the iteration's time budget.
    pub fn take_worked(&mut self) -> Duration {
        std::mem::take(&mut self.worked)
    }

    fn missing(&self, version: u64) -> usize {
        self.runs
            .get(&version)
            .map_or(0, |s| s.iter().filter(|d| d.is_none()).count())
    }

    /// Waits until every run of `version` (the policy after iteration `version − 1`) is in and
    /// returns its figures. A worker restarted meanwhile takes the request from the command
    /// history; if runs are still missing after `timeout`, they are asked for once more.
    pub fn wait_for(
        &mut self,
        version: u64,
        asking: &Asking,
        seq: &mut u64,
    ) -> Result<ValidationSummary> {
        let Asking {
            waiter,
            commands,
            timeout,
        } = *asking;
        let mut deadline = Instant::now() + timeout;
        let mut asked_again = false;
        loop {
            self.receive()?;
            if self.missing(version) == 0 {
                break;
            }
            if let Wake::Stop = waiter.wait(&[&self.subscriber], Duration::from_millis(500))? {
                return Err(Stopped.into());
            }
            if supervisor_gone() {
                bail!("the supervisor is gone: stopping");
            }
            commands.update_connections()?;
            if Instant::now() > deadline {
                if asked_again {
                    bail!(
                        "{} validation runs of policy version {version} never arrived",
                        self.missing(version)
                    );
                }
                warn!(
                    version,
                    missing = self.missing(version),
                    "validation runs asked again"
                );
                *seq += 1;
                commands.send(&Command::validate(*seq, version, self.roster))?;
                asked_again = true;
                deadline = Instant::now() + timeout;
            }
        }
        let distances: Vec<f64> = self.runs[&version].iter().map(|d| d.unwrap()).collect();
        Ok(self.set.judge(version as usize - 1, &distances))
    }
}

impl Wakeable for Validations {
    fn listener(&self) -> &iceoryx2::port::listener::Listener<tt4_shared::ipc::IpcService> {
        self.subscriber.listener()
    }
}

/// After the last iteration: validate the last policy (version `iterations`), choose the iterate
/// and write `policy.safetensors`, `policy-last.safetensors` and `selection.json`. `earlier`
/// are the validation figures of the iterates before it (from `metrics.jsonl`).
pub fn select_and_write(
    validations: Option<&mut Validations>,
    config: &TrainConfig,
    run_dir: &RunDir,
    last: &MlpPolicy,
    earlier: Vec<ValidationSummary>,
    asking: &Asking,
    seq: &mut u64,
) -> Result<()> {
    last.save(run_dir.last_policy())?;
    let Some(v) = validations else {
        last.save(run_dir.policy())?;
        return Ok(());
    };
    let version = config.iterations as u64;
    *seq += 1;
    v.expect(version);
    asking
        .commands
        .send(&Command::validate(*seq, version, v.roster))?;
    // The hand gait, the eligibility yardstick, while the workers validate.
    let hand_gait_m = tt4_shared::evaluation::hand_gait_mean_m(
        &config.sim,
        config.validation.seconds,
        config.seed,
    )?;
    let final_summary = v.wait_for(version, asking, seq)?;
    let mut candidates = earlier;
    candidates.push(final_summary);
    let selection = select(candidates, hand_gait_m, config.iterations - 1);
    info!(
        chosen = selection.chosen,
        last = selection.last,
        eligible = selection.eligible,
        "iterate selected on the validation set"
    );
    let chosen = run_dir.iterate_policy(selection.chosen);
    let bytes =
        std::fs::read(&chosen).with_context(|| format!("{}: cannot read", chosen.display()))?;
    let path = run_dir.policy();
    write_atomic(&path, &bytes).with_context(|| format!("{}: cannot write", path.display()))?;
    let json = serde_json::to_string_pretty(&selection)?;
    let path = run_dir.selection();
    write_atomic(&path, json.as_bytes())
        .with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(())
}
