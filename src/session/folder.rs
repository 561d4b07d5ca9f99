//! session › folder: the writers of a run folder while it trains — the CSV rows, the
//! checkpoints (`agent-final/` the latest, `agent/` the best evaluated so far), the save
//! criterion's `saved/episode-<k>/`, the training state on its schedule and `summary.json`.

use std::time::{Duration, Instant};

use anyhow::{Result, bail};

use super::RunOptions;
use crate::config::TrainConfig;
use crate::learner::critic::Critic;
use crate::run::{
    Agent, AgentChoice, AgentKind, BestAgent, RunDir, RunLock, RunState, RunSummary, STATE_FILE,
};
use crate::train::{Event, StopReason, TrainOutcome, TrainSnapshot};

/// How often the run folder's files are refreshed while training: at an evaluation once this
/// long has passed since the last refresh (fsync'd writes cost milliseconds; a run with an
/// evaluation every few episodes would spend its time on them). Observers hear of each
/// refresh ([`Observer::on_refresh`](super::Observer::on_refresh)), so pictures drawn from the
/// folder can follow it.
const REFRESH: Duration = Duration::from_secs(2);
/// A training-state write waits at least this many times as long as the last one took.
const STATE_THROTTLE: u32 = 10;
/// Episodes between CSV flushes when no evaluation refreshes them.
const FLUSH_EPISODES: u64 = 100;

/// The run folder's writers: the CSV rows; the checkpoints, refreshed with the CSVs — the
/// latest agent in `agent-final/` and, with an evaluator, the best one so far in `agent/`
/// (without one `agent/` holds the latest too); the save criterion's `saved/episode-<k>/`
/// checkpoints; the training state on its schedule; and `summary.json`.
pub(super) struct Folder<'a> {
    config: &'a TrainConfig,
    dir: RunDir,
    last_refresh: Instant,
    refreshes: u64,
    best: Option<Best>,
    /// When the training state was last written, and how long that took.
    last_state: Instant,
    state_cost: Duration,
    state_every: Duration,
    state_every_episodes: Option<u64>,
    /// Episodes done at the last write of the training state.
    last_state_episodes: u64,
    keep_state: bool,
    /// Held while the folder is written.
    _lock: RunLock,
}

/// The agent with the best evaluation so far: the highest success rate, then the highest
/// statistic; a tie goes to the later evaluation (SB3's `EvalCallback` keeps the best model
/// the same way). Chosen on the evaluator's starts only, never on held-out ones.
pub(super) struct Best {
    success_rate: f64,
    statistic: f64,
    episode: u64,
    net: crate::learner::critic::Critic,
    written: bool,
}

impl<'a> Folder<'a> {
    pub(super) fn new(
        dir: RunDir,
        config: &'a TrainConfig,
        options: &RunOptions,
        lock: RunLock,
        best: Option<Best>,
    ) -> Folder<'a> {
        Folder {
            config,
            dir,
            last_refresh: Instant::now(),
            refreshes: 0,
            best,
            last_state: Instant::now(),
            state_cost: Duration::ZERO,
            state_every: options.state_every,
            state_every_episodes: options.state_every_episodes,
            last_state_episodes: 0,
            keep_state: options.keep_state,
            _lock: lock,
        }
    }

    /// Writes the training state: the CSVs first (so they hold every row the state covers),
    /// then `training-state.bin`, with the best agent and, at the end, why the run ended.
    fn write_state(
        &mut self,
        train: &TrainSnapshot<'_>,
        stopping: Option<&StopReason>,
    ) -> Result<()> {
        let started = Instant::now();
        self.dir.flush()?;
        let state = RunState {
            config: self.config.to_toml().into(),
            train: train.clone(),
            best: self.best.as_ref().map(|b| BestAgent {
                success_rate: b.success_rate,
                statistic: b.statistic,
                episode: b.episode,
                params: b.net.params().into(),
            }),
            finished: stopping.map(|r| serde_json::to_string(r).expect("a stop reason serialises")),
        };
        state.write(&self.dir.root.join(STATE_FILE))?;
        self.last_state = Instant::now();
        self.last_state_episodes = train.episodes;
        self.state_cost = started.elapsed();
        Ok(())
    }

    /// Records `event`; returns the refresh count when the folder's files were refreshed.
    pub(super) fn record(&mut self, event: &Event<'_>) -> Result<Option<u64>> {
        let before = self.refreshes;
        match *event {
            Event::Episode { record, agent } => {
                self.dir.record_episode(record);
                if record.episode % FLUSH_EPISODES == 0 {
                    self.dir.flush()?;
                }
                if self.config.evaluator.is_none() && self.last_refresh.elapsed() >= REFRESH {
                    self.refresh(agent, record.episode)?;
                }
            }
            Event::Evaluation { record, agent } => {
                self.dir.record_evaluation(record);
                let better = self.best.as_ref().is_none_or(|b| {
                    (record.success_rate, record.statistic) >= (b.success_rate, b.statistic)
                });
                if better {
                    self.best = Some(Best {
                        success_rate: record.success_rate,
                        statistic: record.statistic,
                        episode: record.episode,
                        net: agent.clone(),
                        written: false,
                    });
                }
                if self.last_refresh.elapsed() >= REFRESH {
                    self.refresh(agent, record.episode)?;
                }
            }
            // A curriculum's stages before its last are not the run's task: their evaluations
            // are not its records (the progress line shows them).
            Event::StageEvaluation { .. } | Event::Promoted(_) => {}
            Event::SaveAgent { episode, agent } => {
                Agent::new(self.config, agent.clone(), episode).save_whole(
                    &self
                        .dir
                        .root
                        .join("saved")
                        .join(format!("episode-{episode:06}")),
                )?;
            }
            Event::Boundary { state, stopping } => {
                let due = match stopping {
                    // The end: a run that is done and keeps no state needs none.
                    Some(StopReason::Interrupted) => true,
                    Some(_) => self.keep_state,
                    None => {
                        let throttle = self.state_cost * STATE_THROTTLE;
                        let since = self.last_state.elapsed();
                        let by_episodes = self.state_every_episodes.is_some_and(|k| {
                            state.episodes >= self.last_state_episodes.saturating_add(k)
                        });
                        since >= throttle && (since >= self.state_every || by_episodes)
                    }
                };
                if due {
                    self.write_state(state, stopping)?;
                }
            }
        }
        Ok((self.refreshes > before).then_some(self.refreshes))
    }

    /// The checkpoints and CSVs as they stand after `episode`.
    fn refresh(&mut self, latest: &crate::learner::critic::Critic, episode: u64) -> Result<()> {
        self.last_refresh = Instant::now();
        self.dir.flush()?;
        self.save_agents(latest, episode)?;
        self.refreshes += 1;
        Ok(())
    }

    /// Writes `summary.json`.
    pub(super) fn write_summary(&self, summary: &RunSummary) -> Result<()> {
        Ok(self.dir.write_summary(summary)?)
    }

    /// Writes `agent-final/` (the latest critic) and `agent/` (the best, or the latest without
    /// an evaluator); returns the agent `agent/` now holds and which it is.
    fn save_agents(
        &mut self,
        latest: &crate::learner::critic::Critic,
        episode: u64,
    ) -> Result<(Agent, AgentChoice)> {
        let root = self.dir.root.clone();
        let last = Agent::new(self.config, latest.clone(), episode);
        last.save(&root.join("agent-final"))?;
        match &mut self.best {
            Some(best) => {
                let agent = Agent::new(self.config, best.net.clone(), best.episode);
                if !best.written {
                    agent.save(&root.join("agent"))?;
                    best.written = true;
                }
                let choice = AgentChoice {
                    kind: AgentKind::Best,
                    episode: best.episode,
                    success_rate: Some(best.success_rate),
                    statistic: Some(best.statistic),
                };
                Ok((agent, choice))
            }
            None => {
                last.save(&root.join("agent"))?;
                let choice = AgentChoice {
                    kind: AgentKind::Final,
                    episode,
                    success_rate: None,
                    statistic: None,
                };
                Ok((last, choice))
            }
        }
    }

    /// Writes the final CSVs, plots and checkpoints; returns the agent of `agent/`. A run that
    /// is done and keeps no training state deletes the one written along the way.
    pub(super) fn finish(&mut self, outcome: &TrainOutcome) -> Result<(Agent, AgentChoice)> {
        self.dir.flush()?;
        let agents = self.save_agents(&outcome.agent, outcome.episodes)?;
        let done = matches!(
            outcome.stop,
            StopReason::MaxEpisodes | StopReason::Criterion { .. }
        );
        if done && !self.keep_state {
            let path = self.dir.root.join(STATE_FILE);
            match std::fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(source) => {
                    return Err(crate::error::WriteError {
                        path: path.display().to_string(),
                        source,
                    }
                    .into());
                }
            }
        }
        Ok(agents)
    }
}

impl Best {
    /// The best agent a training state kept, as the folder carries it on.
    pub(super) fn restore(config: &TrainConfig, kept: &BestAgent<'_>) -> Result<Best> {
        let mut net = Critic::zeros(&config.critic_spec()?);
        if net.params().len() != kept.params.len() {
            bail!(
                "the training state's best agent has {} parameters, expected {}",
                kept.params.len(),
                net.params().len()
            );
        }
        net.params_mut().copy_from_slice(&kept.params);
        Ok(Best {
            success_rate: kept.success_rate,
            statistic: kept.statistic,
            episode: kept.episode,
            net,
            written: false,
        })
    }
}
