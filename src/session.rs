//! session: above train/eval, the optimum bounds, `run` and `report` — one call turns a config
//! into a run folder. It drives [`train`] and turns its [`Event`]s into files (the CSVs, the
//! checkpoints, the training-progress plots), evaluates the agent on held-out starts and writes
//! `summary.json`. The CLI, `pickplace experiment` and the Python binding all produce their run
//! folders through [`run`]; what else watches a run (a progress display, the live monitor, an
//! experiment's learning curves, a Python callback) is an [`Observer`] passed in by the caller.
//! The library never installs signal handlers: a caller that wants Ctrl-C to stop a run raises
//! the [`StopFlag`] in [`RunOptions`].

use std::io::{IsTerminal as _, Write as _};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::config::{EnvKind, TrainConfig};
use crate::env::{BitFlip, Env as _};
use crate::eval::{EvalSummary, HOLDOUT_SEED_BASE, evaluate, holdout_seeds};
use crate::optimum::{StopBound, optimality_gap, stop_bound, unreachable_warning};
use crate::plan::{Objective, Planner};
use crate::policy::Greedy;
use crate::run::{Agent, RunDir};
use crate::train::{EvaluationRecord, Event, StopFlag, StopReason, TrainOutcome, train};

/// How a run is carried out, besides its config.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// The run folder.
    pub root: PathBuf,
    /// Greedy episodes on held-out starts after training (reset seeds 10⁹ + i; 0: none).
    pub holdout: usize,
    /// Raised to stop at the next episode boundary; the run then ends as interrupted, with its
    /// checkpoint, CSVs and summary written.
    pub stop: StopFlag,
}

impl RunOptions {
    /// A run into `root` with the CLI's default of 1,000 held-out starts and nobody to stop it.
    pub fn new(root: impl Into<PathBuf>) -> RunOptions {
        RunOptions {
            root: root.into(),
            holdout: 1000,
            stop: StopFlag::new(),
        }
    }
}

/// Something that watches a run besides its folder: it sees every training event after the
/// run folder has recorded it, and the finished run.
pub trait Observer {
    /// A training event (an episode, an evaluation, a save-criterion checkpoint).
    fn on_event(&mut self, event: &Event<'_>) -> Result<()>;

    /// The run has ended and its folder is complete.
    fn on_finish(&mut self, _report: &RunReport) -> Result<()> {
        Ok(())
    }
}

/// `summary.json`: what a finished run reports about itself.
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    /// The config's name.
    pub name: String,
    /// The run seed.
    pub seed: u64,
    /// Episodes run.
    pub episodes: u64,
    /// Environment steps.
    pub total_steps: u64,
    /// Gradient updates.
    pub updates: u64,
    /// Why training ended.
    pub stop: StopReason,
    /// Wall time of the training loop.
    pub wall_seconds: f64,
    /// Time inside gradient updates.
    pub update_seconds: f64,
    /// Mean time of one update.
    pub mean_update_us: f64,
    /// Environment steps per second of wall time, updates included.
    pub env_steps_per_second: f64,
    /// Wall time ÷ time inside updates: the overhead outside the network.
    pub wall_over_update_time: f64,
    /// The last evaluation, if any.
    pub last_evaluation: Option<EvaluationRecord>,
    /// The best value the stop criterion could reach (return criteria only).
    pub stop_bound: Option<StopBound>,
    /// The unreachable-goal warning, if the stop value is above that bound.
    pub warning: Option<String>,
    /// Which agent `agent/` holds (the best evaluation so far, or the final one); the held-out
    /// evaluation measures it. `agent-final/` always holds the last one.
    pub agent: AgentChoice,
    /// The greedy evaluation on held-out starts after training.
    pub holdout: Option<HoldoutSummary>,
}

/// The held-out evaluation of `summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct HoldoutSummary {
    /// Reset seed of the first held-out start (start i uses it + i).
    pub first_seed: u64,
    /// Step limit of each episode.
    pub max_steps: u32,
    /// The figures.
    #[serde(flatten)]
    pub summary: EvalSummary,
    /// The shortest plans' mean steps over the same starts (noise-free PickPlace tasks; the
    /// planner's figure), and the optimality gap against it (`optimum::optimality_gap`).
    #[serde(skip_serializing_if = "Option::is_none", flatten)]
    pub optimum: Option<HoldoutOptimum>,
}

/// The optimum over the held-out starts.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct HoldoutOptimum {
    /// Mean steps of shortest plans from the held-out starts.
    pub optimal_mean_steps: f64,
    /// Mean steps (failures counted at the step limit) ÷ `optimal_mean_steps`.
    pub optimality_gap: f64,
}

/// What one run produced.
pub struct RunReport {
    /// Its folder.
    pub root: PathBuf,
    /// The training loop's result (the final agent among it).
    pub outcome: TrainOutcome,
    /// `summary.json`.
    pub summary: RunSummary,
}

/// Trains `config` into the run folder `options.root` — CSVs, checkpoints, training-progress
/// plots, `summary.json` — then evaluates the agent on held-out starts. Every event goes to
/// `observers` too, after the folder has recorded it.
pub fn run(
    config: &TrainConfig,
    options: &RunOptions,
    observers: &mut [&mut dyn Observer],
) -> Result<RunReport> {
    config.validate()?;
    let bound = stop_bound(config)?;
    let warning = bound.as_ref().and_then(|b| unreachable_warning(config, b));
    if let Some(w) = &warning {
        eprintln!("warning: {w}");
    }
    let mut folder = Folder::create(&options.root, config)?;
    let outcome = train::<anyhow::Error>(config, &options.stop, |event| {
        folder.record(&event)?;
        observers.iter_mut().try_for_each(|o| o.on_event(&event))
    })?;
    let (agent, agent_choice) = folder.finish(&outcome)?;

    let holdout = (options.holdout > 0).then(|| {
        let summary = evaluate_holdout(config, &agent, options.holdout);
        HoldoutSummary {
            first_seed: HOLDOUT_SEED_BASE,
            max_steps: config.training.max_steps_per_episode,
            optimum: holdout_optimum(config, options.holdout).map(|optimal_mean_steps| {
                HoldoutOptimum {
                    optimal_mean_steps,
                    optimality_gap: optimality_gap(summary.mean_steps, optimal_mean_steps),
                }
            }),
            summary,
        }
    });
    let (wall, update) = (
        outcome.wall.as_secs_f64(),
        outcome.update_time.as_secs_f64(),
    );
    let summary = RunSummary {
        name: config.name.clone(),
        seed: config.seed,
        episodes: outcome.episodes,
        total_steps: outcome.total_steps,
        updates: outcome.updates,
        stop: outcome.stop.clone(),
        wall_seconds: wall,
        update_seconds: update,
        mean_update_us: 1e6 * update / outcome.updates.max(1) as f64,
        env_steps_per_second: outcome.total_steps as f64 / wall.max(1e-12),
        wall_over_update_time: wall / update.max(1e-12),
        last_evaluation: outcome.last_evaluation.clone(),
        stop_bound: bound,
        warning,
        agent: agent_choice,
        holdout,
    };
    folder.dir.write_summary(&summary)?;
    let report = RunReport {
        root: options.root.clone(),
        outcome,
        summary,
    };
    for o in observers.iter_mut() {
        o.on_finish(&report)?;
    }
    Ok(report)
}

/// Greedy episodes of `agent` from `count` held-out starts, with the training step limit.
fn evaluate_holdout(config: &TrainConfig, agent: &Agent, count: usize) -> EvalSummary {
    let seeds = holdout_seeds(None, count);
    let max_steps = config.training.max_steps_per_episode;
    let mut policy = Greedy::new(&agent.net, agent.mask_invalid_actions());
    match config.env.kind {
        EnvKind::PickPlace => {
            let mut env = agent.pick_place().expect("a PickPlace config");
            evaluate(&mut env, &mut policy, &seeds, max_steps)
        }
        EnvKind::BitFlip => {
            let mut env = BitFlip::new(config.env.bits).expect("validated bit count");
            evaluate(&mut env, &mut policy, &seeds, max_steps)
        }
    }
}

/// The planner's mean shortest-plan length over the `count` held-out starts of a noise-free
/// PickPlace task (`None` for other tasks, or when a start's search outgrows the planner).
fn holdout_optimum(config: &TrainConfig, count: usize) -> Option<f64> {
    if config.env.kind != EnvKind::PickPlace || !config.env.noise.is_zero() {
        return None;
    }
    let mut env = config.env.pick_place().ok()?;
    let planner = Planner::new(env.task, config.env.reward);
    let seeds = holdout_seeds(None, count);
    let mut total = 0usize;
    for seed in &seeds {
        let start = env.reset(Some(*seed));
        total += planner.plan(&start, Objective::Steps).ok()?.steps();
    }
    Some(total as f64 / seeds.len() as f64)
}

/// How often the run folder's files are refreshed while training: at an evaluation once this
/// long has passed since the last refresh (fsync'd writes cost milliseconds; a run with an
/// evaluation every few episodes would spend its time on them), and the pictures at every
/// [`PLOT_EVERY`]-th refresh, so a user can open them mid-run.
const REFRESH: Duration = Duration::from_secs(2);
/// Refreshes per redraw of the training-progress plots.
const PLOT_EVERY: u64 = 4;
/// Episodes between CSV flushes when no evaluation refreshes them.
const FLUSH_EPISODES: u64 = 100;

/// The run folder's writers: the CSV rows; the checkpoints, refreshed with the CSVs — the
/// latest agent in `agent-final/` and, with an evaluator, the best one so far in `agent/`
/// (without one `agent/` holds the latest too); the plots; and the save criterion's
/// `saved/episode-<k>/` checkpoints.
struct Folder<'a> {
    config: &'a TrainConfig,
    dir: RunDir,
    last_refresh: Instant,
    refreshes: u64,
    best: Option<Best>,
}

/// The agent with the best evaluation so far: the highest success rate, then the highest
/// statistic; a tie goes to the later evaluation (SB3's `EvalCallback` keeps the best model
/// the same way). Chosen on the evaluator's starts only, never on held-out ones.
struct Best {
    success_rate: f64,
    statistic: f64,
    episode: u64,
    net: crate::learner::qnet::Mlp,
    written: bool,
}

/// Which agent a run folder's `agent/` holds, as `summary.json` says.
#[derive(Clone, Debug, Serialize)]
pub struct AgentChoice {
    /// `best` (the best evaluation so far) or `final` (the last agent: no evaluator ran).
    pub kind: &'static str,
    /// The training episode after which it was saved.
    pub episode: u64,
    /// Its evaluation on the evaluator's starts (best agents).
    pub success_rate: Option<f64>,
    /// Its evaluator statistic (best agents).
    pub statistic: Option<f64>,
}

impl<'a> Folder<'a> {
    fn create(root: &Path, config: &'a TrainConfig) -> Result<Folder<'a>> {
        Ok(Folder {
            config,
            dir: RunDir::create(root, config)?,
            last_refresh: Instant::now(),
            refreshes: 0,
            best: None,
        })
    }

    fn record(&mut self, event: &Event<'_>) -> Result<()> {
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
            Event::SaveAgent { episode, agent } => {
                Agent::new(self.config, agent.clone(), episode).save_whole(
                    &self
                        .dir
                        .root
                        .join("saved")
                        .join(format!("episode-{episode:06}")),
                )?;
            }
        }
        Ok(())
    }

    /// The checkpoints and CSVs as they stand after `episode`, and the pictures at every
    /// [`PLOT_EVERY`]-th refresh.
    fn refresh(&mut self, latest: &crate::learner::qnet::Mlp, episode: u64) -> Result<()> {
        self.last_refresh = Instant::now();
        self.dir.flush()?;
        self.save_agents(latest, episode)?;
        self.refreshes += 1;
        if self.refreshes % PLOT_EVERY == 1 {
            plots(&self.dir.root);
        }
        Ok(())
    }

    /// Writes `agent-final/` (the latest critic) and `agent/` (the best, or the latest without
    /// an evaluator); returns the agent `agent/` now holds and which it is.
    fn save_agents(
        &mut self,
        latest: &crate::learner::qnet::Mlp,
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
                    kind: "best",
                    episode: best.episode,
                    success_rate: Some(best.success_rate),
                    statistic: Some(best.statistic),
                };
                Ok((agent, choice))
            }
            None => {
                last.save(&root.join("agent"))?;
                let choice = AgentChoice {
                    kind: "final",
                    episode,
                    success_rate: None,
                    statistic: None,
                };
                Ok((last, choice))
            }
        }
    }

    /// Writes the final CSVs, plots and checkpoints; returns the agent of `agent/`.
    fn finish(&mut self, outcome: &TrainOutcome) -> Result<(Agent, AgentChoice)> {
        self.dir.flush()?;
        plots(&self.dir.root);
        self.save_agents(&outcome.agent, outcome.episodes)
    }
}

/// Writes the run's training-progress plots; a failure is a warning, never the end of a run.
fn plots(root: &Path) {
    if let Err(e) = crate::report::write_run_plots(root) {
        eprintln!("warning: training-progress plot not written: {e}");
    }
}

/// What a [`Progress`] display shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProgressMode {
    /// Nothing.
    Quiet,
    /// A progress bar on a terminal (stderr), and about twenty evaluation lines per run.
    Bar,
    /// MATLAB's `Verbose` line for every episode (stdout), and the evaluation lines.
    Verbose,
}

/// The terminal display of a run: a progress bar with the average reward, ε and the last
/// evaluation, or MATLAB's verbose lines; plus about twenty evaluation lines per run.
pub struct Progress {
    mode: ProgressMode,
    bar: Option<ProgressBar>,
    max_episodes: u64,
    last_eval: String,
    evaluations: u64,
    every: u64,
}

impl Progress {
    /// The display of a run of `config` (a bar only when stderr is a terminal).
    pub fn new(config: &TrainConfig, mode: ProgressMode) -> Progress {
        let max_episodes = config.training.max_episodes;
        let bar = (mode == ProgressMode::Bar && std::io::stderr().is_terminal()).then(|| {
            let bar = ProgressBar::new(max_episodes);
            bar.set_style(
                ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} episodes [{elapsed_precise} < {eta_precise}] {msg}",
                )
                .expect("a valid template"),
            );
            bar
        });
        let expected_evaluations = config
            .evaluator
            .as_ref()
            .map_or(0, |ev| max_episodes / ev.evaluation_frequency);
        Progress {
            mode,
            bar,
            max_episodes,
            last_eval: String::new(),
            evaluations: 0,
            every: (expected_evaluations / 20).max(1),
        }
    }
}

impl Observer for Progress {
    fn on_event(&mut self, event: &Event<'_>) -> Result<()> {
        match *event {
            Event::Episode { record: r, .. } => {
                if self.mode == ProgressMode::Verbose {
                    writeln!(
                        std::io::stdout(),
                        "Episode: {:>3}/{} | Episode reward: {:>7.2} | Episode steps: {:>4} | Average reward: {:>7.2} | Step Count: {:>6} | Episode Q0: {:>7.2}",
                        r.episode,
                        self.max_episodes,
                        r.reward,
                        r.steps,
                        r.average_reward,
                        r.total_steps,
                        r.q0
                    )?;
                }
                if let Some(bar) = &self.bar {
                    bar.set_position(r.episode);
                    bar.set_message(format!(
                        "avg reward {:.2} | eps {:.3}{}",
                        r.average_reward, r.epsilon, self.last_eval
                    ));
                }
            }
            Event::Evaluation { record: r, .. } => {
                self.evaluations += 1;
                self.last_eval = format!(" | eval success {} %", percent(r.success_rate));
                if self.mode != ProgressMode::Quiet && self.evaluations % self.every == 0 {
                    let line = format!(
                        "Evaluation after episode {}: statistic {:.3}, success {} %, mean steps {:.2}",
                        r.episode,
                        r.statistic,
                        percent(r.success_rate),
                        r.mean_steps
                    );
                    match &self.bar {
                        Some(bar) => bar.println(line),
                        None => eprintln!("{line}"),
                    }
                }
            }
            Event::SaveAgent { .. } => {}
        }
        Ok(())
    }

    fn on_finish(&mut self, _report: &RunReport) -> Result<()> {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
        Ok(())
    }
}

/// A rate as a percentage with one decimal, rounded down, so that it never shows 100 % for
/// less than 100 % (0.9995 is "99.9", not "100.0").
pub fn percent(rate: f64) -> String {
    format!("{:.1}", (rate * 1000.0).floor() / 10.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentages_never_round_up_to_a_whole() {
        assert_eq!(percent(0.9995), "99.9");
        assert_eq!(percent(0.995), "99.5");
        assert_eq!(percent(1.0), "100.0");
        assert_eq!(percent(0.0), "0.0");
    }

    fn tmp(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("pickplace-session-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    /// Counts what it sees; raises the stop flag after episode 3.
    struct Stopper {
        stop: StopFlag,
        episodes: u64,
        finished: bool,
    }

    impl Observer for Stopper {
        fn on_event(&mut self, event: &Event<'_>) -> Result<()> {
            if let Event::Episode { record, .. } = event {
                self.episodes += 1;
                if record.episode == 3 {
                    self.stop.request();
                }
            }
            Ok(())
        }
        fn on_finish(&mut self, report: &RunReport) -> Result<()> {
            self.finished = report.summary.stop == StopReason::Interrupted;
            Ok(())
        }
    }

    #[test]
    fn a_stop_request_ends_the_run_at_the_episode_boundary_with_its_folder_complete() {
        let root = tmp("stop");
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.training.stop_training_criteria = crate::config::Criterion::None;
        let options = RunOptions {
            holdout: 10,
            ..RunOptions::new(&root)
        };
        let mut stopper = Stopper {
            stop: options.stop.clone(),
            episodes: 0,
            finished: false,
        };
        let report = run(&config, &options, &mut [&mut stopper]).unwrap();
        assert_eq!(report.outcome.episodes, 3);
        assert_eq!(stopper.episodes, 3);
        assert!(stopper.finished);
        for f in [
            "config.toml",
            "episodes.csv",
            "evaluations.csv",
            "summary.json",
            "agent/agent.safetensors",
        ] {
            assert!(root.join(f).is_file(), "{f} missing");
        }
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(root.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(summary["stop"]["kind"], "interrupted");
        assert_eq!(summary["episodes"], 3);
        assert_eq!(summary["holdout"]["episodes"], 10);
        // On (1,3) a shortest plan takes 3 steps (the arm starts at the object) or 4.
        let h = &summary["holdout"];
        let optimal = h["optimal_mean_steps"].as_f64().unwrap();
        assert!((3.0..=4.0).contains(&optimal), "{optimal}");
        assert_eq!(
            h["optimality_gap"].as_f64().unwrap(),
            h["mean_steps"].as_f64().unwrap() / optimal
        );
        let rows = std::fs::read_to_string(root.join("episodes.csv")).unwrap();
        assert_eq!(rows.lines().count(), 1 + 3);
        std::fs::remove_dir_all(root).unwrap();
    }

    /// `agent/` holds the agent of the best evaluation (highest success, then statistic; ties
    /// to the later), `agent-final/` the last; the summary says which, and the held-out
    /// evaluation measures the best.
    #[test]
    fn the_best_evaluated_agent_is_kept_beside_the_final_one() {
        let root = tmp("best");
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.training.stop_training_criteria = crate::config::Criterion::None;
        config.training.max_episodes = 60;
        let mut evaluations = Vec::new();
        struct Evals<'a>(&'a mut Vec<EvaluationRecord>);
        impl Observer for Evals<'_> {
            fn on_event(&mut self, event: &Event<'_>) -> Result<()> {
                if let Event::Evaluation { record, .. } = event {
                    self.0.push((*record).clone());
                }
                Ok(())
            }
        }
        let options = RunOptions {
            holdout: 20,
            ..RunOptions::new(&root)
        };
        let report = run(&config, &options, &mut [&mut Evals(&mut evaluations)]).unwrap();
        let best = evaluations
            .iter()
            .fold(None::<&EvaluationRecord>, |b, e| match b {
                Some(b) if (e.success_rate, e.statistic) < (b.success_rate, b.statistic) => Some(b),
                _ => Some(e),
            })
            .unwrap();
        let choice = &report.summary.agent;
        assert_eq!(choice.kind, "best");
        assert_eq!(choice.episode, best.episode);
        assert_eq!(choice.success_rate, Some(best.success_rate));
        let kept = Agent::load(&root).unwrap();
        assert_eq!(kept.meta.episode, best.episode);
        let last = Agent::load(&root.join("agent-final")).unwrap();
        assert_eq!(last.meta.episode, 60);
        assert_eq!(last.net.params, report.outcome.agent.params);
        std::fs::remove_dir_all(root).unwrap();
    }
}
