//! What a person sees of a training run: a progress bar over the iterations and one line per
//! iteration (cost, distance per rollout, seconds, rejected rollouts, restarts), read from the
//! learner's metrics lines on its stdout. Other messages print above the bar.

use indicatif::{ProgressBar, ProgressStyle};
use tt4_learner::metrics::MetricsLine;

pub struct Progress {
    bar: ProgressBar,
    /// Robot time of one training rollout (s), for the distance's unit.
    rollout_s: f64,
}

impl Progress {
    pub fn new(iterations: usize, rollout_s: f64) -> Self {
        let bar = ProgressBar::new(iterations as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}",
            )
            .expect("valid template"),
        );
        Self { bar, rollout_s }
    }

    /// One line of the learner's stdout; anything but a metrics line is ignored.
    pub fn learner_line(&self, line: &str) {
        let Ok(m) = serde_json::from_str::<MetricsLine>(line) else {
            return;
        };
        let (it, cost) = (m.iteration as u64, m.report.mean_cost);
        let text = format!(
            "iteration {it:>3}: cost {cost:>9.3} · {:>6.3} m per {:.0}-s rollout · {:.1} s · rejected {} · restarts {}",
            m.mean_sample_distance_m,
            self.rollout_s,
            m.iteration_s,
            m.rollouts_rejected,
            m.worker_restarts
        );
        self.bar.set_position(it + 1);
        self.bar.set_message(format!("cost {cost:.3}"));
        self.say(&text);
    }

    /// Prints `text` above the bar.
    pub fn say(&self, text: &str) {
        self.bar.suspend(|| eprintln!("{text}"));
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}
