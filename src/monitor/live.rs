//! monitor › live: the monitor as an observer of a training session — every episode and
//! evaluation goes onto the board, with the lesson's figure of one greedy episode of the
//! evaluated agent (at most once a second, and of the final agent at the end); the optimum's
//! reference lines are computed on a thread of their own so training never waits for them.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Result;

use crate::config::TrainConfig;
use crate::session::{Observer, RunReport};
use crate::train::{Event, StopFlag};

use super::describe::{greedy_frames, reference};
use super::{Monitor, RunFeed, RunStatus};

/// Least time between two figures drawn from evaluations (a greedy episode costs up to
/// `max_steps` forward passes; runs that evaluate every episode should not pay it each time).
const FRAMES_EVERY: Duration = Duration::from_secs(1);

/// A training run shown live on a [`Monitor`]'s page.
pub struct LiveRun {
    feed: RunFeed,
    config: TrainConfig,
    stop: StopFlag,
    last_frames: Option<Instant>,
}

impl LiveRun {
    /// Adds a run of `config` into the folder `root` to `monitor`'s page.
    pub fn new(monitor: &Monitor, config: &TrainConfig, root: &Path) -> LiveRun {
        let feed = monitor.add_run(&config.name);
        feed.set_config(config);
        feed.set_dir(&root.display().to_string());
        let (background, c) = (feed.clone(), config.clone());
        // The planner's figures are for the page only; a failure to spawn just leaves them out.
        let _ = std::thread::Builder::new()
            .name("pickplace-monitor-reference".into())
            .spawn(move || background.set_reference(reference(&c)));
        LiveRun {
            feed,
            config: config.clone(),
            stop: monitor.stop_flag(),
            last_frames: None,
        }
    }
}

impl Observer for LiveRun {
    fn on_event(&mut self, event: &Event<'_>) -> Result<()> {
        match *event {
            Event::Episode { record, .. } => {
                self.feed.on_episode(record);
                if self.stop.is_requested() {
                    self.feed.mark_stopping();
                }
            }
            Event::Evaluation { record, agent } => {
                let due = self.last_frames.is_none_or(|t| t.elapsed() >= FRAMES_EVERY);
                let frames = due
                    .then(|| greedy_frames(&self.config, agent, record.episode))
                    .flatten();
                if frames.is_some() {
                    self.last_frames = Some(Instant::now());
                }
                self.feed.on_evaluation(record, frames);
            }
            Event::SaveAgent { .. }
            | Event::Boundary { .. }
            | Event::StageEvaluation { .. }
            | Event::Promoted(_) => {}
        }
        Ok(())
    }

    fn on_finish(&mut self, report: &RunReport) -> Result<()> {
        let agent = &report.outcome.agent;
        if let Some(f) = greedy_frames(&self.config, agent, report.outcome.episodes) {
            self.feed.set_frames(Some(f));
        }
        self.feed
            .set_summary(serde_json::to_value(&report.summary).ok());
        self.feed
            .finish(RunStatus::Finished(report.summary.stop.kind().to_string()));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::monitor::MonitorOptions;
    use crate::session::{RunOptions, run};

    /// A run observed live that the page's flag stops after its fifth episode ends as an
    /// interrupt, and the board shows what the run folder holds.
    #[test]
    fn a_live_run_is_fed_and_stopped_through_the_flag() {
        let root = std::env::temp_dir().join(format!("pickplace-live-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.training.stop_training_criteria = crate::config::Criterion::None;
        let options = RunOptions {
            holdout: 0,
            ..RunOptions::new(&root)
        };
        let monitor = Monitor::start(MonitorOptions {
            port: 0,
            stop: options.stop.clone(),
            ..Default::default()
        })
        .unwrap();
        let mut live = LiveRun::new(&monitor, &config, &root);

        /// Presses Stop (raises the monitor's flag) once episode 5 has ended.
        struct Press(StopFlag);
        impl Observer for Press {
            fn on_event(&mut self, event: &Event<'_>) -> Result<()> {
                if let Event::Episode { record, .. } = event
                    && record.episode == 5
                {
                    self.0.request();
                }
                Ok(())
            }
        }
        let mut press = Press(monitor.stop_flag());
        let report = run(&config, &options, &mut [&mut live, &mut press]).unwrap();
        assert_eq!(report.outcome.episodes, 5);
        assert!(config.training.max_episodes > 5);

        let mut board = super::super::lock(&monitor.board);
        let s = board.snapshot(0);
        let r = &s.runs[0];
        let meta = r.meta.as_ref().unwrap();
        assert_eq!(meta.status, RunStatus::Finished("interrupted".into()));
        assert_eq!(meta.summary.as_ref().unwrap()["episodes"], 5);
        assert_eq!(r.episodes.len(), 5);
        let frames = r.frames.as_ref().expect("the final agent's episode");
        assert_eq!(frames.after_episode, 5);
        assert!(!s.can_stop);
        drop(board);
        std::fs::remove_dir_all(root).unwrap();
    }
}
