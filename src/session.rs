//! session: above train/eval, the optimum bounds, `run` and `report` — one call turns a config
//! into a run folder. It drives [`train`] and turns its [`Event`]s into files (the CSVs, the
//! checkpoints, the training-progress plots), evaluates the agent on held-out starts and writes
//! `summary.json`. The CLI, `pickplace experiment` and the Python binding all produce their run
//! folders through [`run`], and [`resume`] continues one from its training state to the results
//! it would have reached uninterrupted; what else watches a run (a progress display, the live
//! monitor, an experiment's learning curves, a Python callback) is an [`Observer`] passed in by
//! the caller.
//! The library never installs signal handlers: a caller that wants Ctrl-C to stop a run raises
//! the [`StopFlag`] in [`RunOptions`].

use std::io::{IsTerminal as _, Write as _};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::config::{EnvKind, TrainConfig};
use crate::env::{BitFlip, Env as _};
use crate::eval::{EvalSummary, HOLDOUT_SEED_BASE, evaluate, holdout_seeds};
use crate::optimum::{StopBound, optimality_gap, stop_bound, unreachable_warning};
use crate::plan::{Objective, Planner};
use crate::policy::Greedy;
use crate::run::{Agent, BestAgent, RunDir, RunLock, RunState, STATE_FILE, clean_leftovers};
use crate::train::{
    EvaluationRecord, Event, StopFlag, StopReason, TrainOutcome, TrainSnapshot, train,
};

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
    /// How often the training state (`training-state.bin`, what [`resume`] continues from) is
    /// written: at the first episode boundary this long after the last write, but never sooner
    /// than 10 × the time the last write took (a large replay memory takes a while to write);
    /// and always at the end and on an interrupt.
    pub state_every: Duration,
    /// Also write the training state at the first episode boundary this many episodes after
    /// the last write (the same throttle applies); `None`: by time only.
    pub state_every_episodes: Option<u64>,
    /// Keep the training state of a run that ends by its episode count or its stop criterion,
    /// so that it can be trained on (`pickplace train` keeps it); without, it is deleted then
    /// (the agents stay), so that many runs (`pickplace experiment`) do not fill the disk. An
    /// interrupted run always keeps it.
    pub keep_state: bool,
}

impl RunOptions {
    /// A run into `root` with the CLI's default of 1,000 held-out starts, nobody to stop it, the
    /// training state written every 2 s and deleted when the run is done.
    pub fn new(root: impl Into<PathBuf>) -> RunOptions {
        RunOptions {
            root: root.into(),
            holdout: 1000,
            stop: StopFlag::new(),
            state_every: STATE_EVERY,
            state_every_episodes: None,
            keep_state: false,
        }
    }
}

/// The default [`RunOptions::state_every`].
pub const STATE_EVERY: Duration = Duration::from_secs(2);
/// A training-state write waits at least this many times as long as the last one took.
const STATE_THROTTLE: u32 = 10;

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
/// plots, the training state, `summary.json` — then evaluates the agent on held-out starts.
/// Every event goes to `observers` too, after the folder has recorded it.
pub fn run(
    config: &TrainConfig,
    options: &RunOptions,
    observers: &mut [&mut dyn Observer],
) -> Result<RunReport> {
    config.validate()?;
    let folder = Folder::create(&options.root, config, options)?;
    carry_out(config, options, folder, None, None, observers)
}

/// A run folder's training state, verified and ready to continue (see [`Resume::open`]).
pub struct Resume {
    /// The resumed run's config: the run folder's, with its new episode count.
    pub config: TrainConfig,
    /// Episodes done before the break.
    pub done: u64,
    /// The run folder.
    pub root: PathBuf,
    state: RunState<'static>,
    lock: RunLock,
    /// How the run ended, when it had ended but was killed before writing its summary.
    completed: Option<StopReason>,
}

impl Resume {
    /// Opens the run folder `root` to continue it up to `episodes` episodes in all (default:
    /// its config's `max_episodes`). Takes the folder's lock (a stale one left by a killed
    /// process is taken over, with a note), removes temporary files left by interrupted writes
    /// (saying what), reads `config.toml` and verifies the training state against it. An error
    /// when the folder holds no run or no training state, the state is corrupt or belongs to
    /// another config, `episodes` is not above what is done, or the run is complete and no
    /// `episodes` is given.
    pub fn open(root: &Path, episodes: Option<u64>) -> Result<Resume> {
        if !root.join("config.toml").is_file() {
            bail!(
                "--resume {}: no run there (no config.toml); give a run folder",
                root.display()
            );
        }
        crate::run::run_format(root).map_err(anyhow::Error::msg)?;
        let lock = take_folder(root)?;
        let path = root.join("config.toml");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let mut config = TrainConfig::from_toml(&text)
            .with_context(|| format!("in the run's config {}", path.display()))?;
        let state_path = root.join(STATE_FILE);
        if !state_path.exists() {
            bail!(
                "--resume {}: the run has no training state ({STATE_FILE}): it was deleted when \
                 the run finished, or the run was written by an older build; train anew",
                root.display()
            );
        }
        let state = RunState::read(&state_path, &config)?;
        let normalised = |c: &TrainConfig| {
            let mut c = c.clone();
            c.training.max_episodes = 1;
            c.to_toml()
        };
        let saved = TrainConfig::from_toml(&state.config).map_err(|e| {
            anyhow::anyhow!(
                "{}: its stored config does not load: {e}",
                state_path.display()
            )
        })?;
        if normalised(&saved) != normalised(&config) {
            bail!(
                "{} differs from the config the training state {} was written with (other than \
                 training.max_episodes): the run cannot resume under another config",
                path.display(),
                state_path.display()
            );
        }
        let done = state.train.episodes;
        let finished = state.finished.as_deref().map(|f| {
            serde_json::from_str::<serde_json::Value>(f)
                .ok()
                .and_then(|v| v.get("kind").and_then(|k| k.as_str()).map(String::from))
                .unwrap_or_else(|| f.to_string())
        });
        // A run killed after its last training state but before its summary: resuming it
        // trains no further and writes what the folder still lacks.
        let completed = match (&state.finished, episodes) {
            (Some(json), None)
                if finished.as_deref() != Some("interrupted")
                    && !root.join("summary.json").is_file() =>
            {
                serde_json::from_str::<StopReason>(json).ok()
            }
            _ => None,
        };
        let total = match episodes {
            Some(n) => n,
            None if completed.is_some() => done,
            None if finished.as_deref().is_some_and(|k| k != "interrupted") => bail!(
                "--resume {}: the run is complete ({done} episodes, stopped: {}); give \
                 --episodes N above {done} to train on",
                root.display(),
                finished.unwrap_or_default()
            ),
            None => config.training.max_episodes,
        };
        if total <= done && completed.is_none() {
            bail!(
                "--episodes {total} is not above the {done} episodes the run has done: give the \
                 new total, above {done}"
            );
        }
        config.training.max_episodes = total;
        config.validate()?;
        Ok(Resume {
            config,
            done,
            root: root.to_path_buf(),
            state,
            lock,
            completed,
        })
    }
}

/// Continues the run `from` opened into `options.root` (the folder it was opened from):
/// truncates its CSVs to the episodes the training state covers, continues its wall clock,
/// and trains on to the config's episode count, ending as [`run`] does. The run ends with the
/// records and agents the same run would have ended with had it never stopped.
pub fn resume(
    from: Resume,
    options: &RunOptions,
    observers: &mut [&mut dyn Observer],
) -> Result<RunReport> {
    let Resume {
        config,
        done,
        root,
        state,
        lock,
        completed,
    } = from;
    if root != options.root {
        bail!(
            "the run opened from {} cannot continue into another folder, {}",
            root.display(),
            options.root.display()
        );
    }
    let dir = RunDir::resume(&root, &config, done)?;
    let net = |params: &[f32]| {
        let mut net = crate::learner::qnet::Mlp::zeros(&expected_sizes(&config)?);
        if net.params.len() != params.len() {
            bail!(
                "the training state's best agent has {} parameters, expected {}",
                params.len(),
                net.params.len()
            );
        }
        net.params.copy_from_slice(params);
        Ok(net)
    };
    let best = match &state.best {
        Some(b) => Some(Best {
            success_rate: b.success_rate,
            statistic: b.statistic,
            episode: b.episode,
            net: net(&b.params)?,
            written: false,
        }),
        None => None,
    };
    let folder = Folder::new(dir, &config, options, lock, best);
    carry_out(
        &config,
        options,
        folder,
        Some(state.train),
        completed,
        observers,
    )
}

/// The layer sizes of `config`'s critic.
fn expected_sizes(config: &TrainConfig) -> Result<Vec<usize>> {
    let obs = config.env.obs_len()?;
    let actions = match config.env.kind {
        EnvKind::PickPlace => config.task()?.num_actions(),
        EnvKind::BitFlip => config.env.bits as usize,
    };
    Ok(std::iter::once(obs)
        .chain(config.agent.hidden.iter().copied())
        .chain(std::iter::once(actions))
        .collect())
}

/// Takes the run folder's lock and removes what interrupted writes left there, saying so.
fn take_folder(root: &Path) -> Result<RunLock> {
    let (lock, note) = RunLock::acquire(root)?;
    if let Some(note) = note {
        eprintln!("note: {note}");
    }
    let removed = clean_leftovers(root)?;
    if !removed.is_empty() {
        let names: Vec<String> = removed.iter().map(|p| p.display().to_string()).collect();
        eprintln!(
            "note: removed {} temporary file(s) left by an interrupted write: {}",
            removed.len(),
            names.join(", ")
        );
    }
    Ok(lock)
}

/// Trains (fresh, or on from `snapshot`) into `folder`, then the held-out evaluation and
/// `summary.json`.
fn carry_out(
    config: &TrainConfig,
    options: &RunOptions,
    mut folder: Folder<'_>,
    snapshot: Option<crate::train::TrainSnapshot<'static>>,
    completed: Option<StopReason>,
    observers: &mut [&mut dyn Observer],
) -> Result<RunReport> {
    let bound = stop_bound(config)?;
    let warning = bound.as_ref().and_then(|b| unreachable_warning(config, b));
    if let Some(w) = &warning {
        eprintln!("warning: {w}");
    }
    let on = |event: Event<'_>| {
        folder.record(&event)?;
        if matches!(event, Event::Boundary { .. }) {
            return Ok(());
        }
        observers.iter_mut().try_for_each(|o| o.on_event(&event))
    };
    let mut outcome = match snapshot {
        None => train::<anyhow::Error>(config, &options.stop, on)?,
        Some(snapshot) => {
            crate::train::resume::<anyhow::Error>(config, snapshot, &options.stop, on)?
        }
    };
    if let Some(stop) = completed {
        // Nothing was trained: the run ends as it had ended before the kill.
        outcome.stop = stop;
    }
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
    /// A new run folder at `root` (locked, cleaned of leftovers) with `config`.
    fn create(root: &Path, config: &'a TrainConfig, options: &RunOptions) -> Result<Folder<'a>> {
        let lock = take_folder(root)?;
        let dir = RunDir::create(root, config)?;
        Ok(Folder::new(dir, config, options, lock, None))
    }

    fn new(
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
                params: (&b.net.params[..]).into(),
            }),
            finished: stopping.map(|r| serde_json::to_string(r).expect("a stop reason serialises")),
        };
        state.write(&self.dir.root.join(STATE_FILE))?;
        self.last_state = Instant::now();
        self.last_state_episodes = train.episodes;
        self.state_cost = started.elapsed();
        Ok(())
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

    /// Writes the final CSVs, plots and checkpoints; returns the agent of `agent/`. A run that
    /// is done and keeps no training state deletes the one written along the way.
    fn finish(&mut self, outcome: &TrainOutcome) -> Result<(Agent, AgentChoice)> {
        self.dir.flush()?;
        plots(&self.dir.root);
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
                if self.mode != ProgressMode::Quiet && self.evaluations.is_multiple_of(self.every) {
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
            Event::SaveAgent { .. } | Event::Boundary { .. } => {}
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

    /// Notes, at each episode, whether a training state is on disk.
    struct StateWatch {
        root: PathBuf,
        seen: Vec<bool>,
    }

    impl Observer for StateWatch {
        fn on_event(&mut self, event: &Event<'_>) -> Result<()> {
            if let Event::Episode { .. } = event {
                self.seen.push(self.root.join(STATE_FILE).is_file());
            }
            Ok(())
        }
    }

    /// With the time schedule out of reach (an hour), `state_every_episodes = 5` writes the
    /// state at the boundary after episode 5: it is on disk from episode 6's event on, and
    /// never before; without it, no state appears during the run.
    #[test]
    fn the_training_state_is_written_every_k_episodes_when_asked() {
        for every in [Some(5), None] {
            let root = tmp(&format!("state-every-{every:?}"));
            let mut config = TrainConfig::preset("fast-1obj").unwrap();
            config.training.stop_training_criteria = crate::config::Criterion::None;
            config.training.max_episodes = 8;
            let options = RunOptions {
                holdout: 0,
                state_every: Duration::from_secs(3600),
                state_every_episodes: every,
                ..RunOptions::new(&root)
            };
            let mut watch = StateWatch {
                root: root.clone(),
                seen: Vec::new(),
            };
            run(&config, &options, &mut [&mut watch]).unwrap();
            let first = watch.seen.iter().position(|&s| s);
            assert_eq!(first, every.map(|_| 5), "{every:?}: {:?}", watch.seen);
            std::fs::remove_dir_all(root).unwrap();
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

    /// A run folder's CSVs without the wall-time column, and its agents' weights.
    fn results(root: &Path) -> (String, String, Vec<f32>, Vec<f32>) {
        let episodes = std::fs::read_to_string(root.join("episodes.csv")).unwrap();
        let timeless: Vec<&str> = episodes
            .lines()
            .map(|l| &l[..l.rfind(',').unwrap()])
            .collect();
        (
            timeless.join("\n"),
            std::fs::read_to_string(root.join("evaluations.csv")).unwrap(),
            Agent::load(&root.join("agent")).unwrap().net.params,
            Agent::load(&root.join("agent-final")).unwrap().net.params,
        )
    }

    /// Training 40 episodes, then resuming the folder to 75 gives the CSVs (wall times aside)
    /// and agents of training 75 straight; the resumed run's wall clock goes on from the first
    /// part's; a complete run is not resumed without a new total, nor to fewer episodes.
    #[test]
    fn a_run_killed_between_its_last_state_and_its_summary_resumes_to_its_summary() {
        let root = tmp("no-summary");
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.training.max_episodes = 200;
        let options = RunOptions {
            holdout: 5,
            keep_state: true,
            ..RunOptions::new(&root)
        };
        let first = run(&config, &options, &mut []).unwrap();
        let summary = std::fs::read_to_string(root.join("summary.json")).unwrap();
        std::fs::remove_file(root.join("summary.json")).unwrap();
        let from = Resume::open(&root, None).unwrap();
        assert_eq!(from.config.training.max_episodes, first.outcome.episodes);
        let again = resume(from, &options, &mut []).unwrap();
        assert_eq!(again.outcome.stop, first.outcome.stop);
        assert_eq!(again.outcome.episodes, first.outcome.episodes);
        let read = |s: &str| {
            let mut v: serde_json::Value = serde_json::from_str(s).unwrap();
            for k in [
                "wall_seconds",
                "update_seconds",
                "mean_update_us",
                "env_steps_per_second",
                "wall_over_update_time",
            ] {
                v.as_object_mut().unwrap().remove(k);
            }
            v
        };
        let rewritten = std::fs::read_to_string(root.join("summary.json")).unwrap();
        assert_eq!(read(&rewritten), read(&summary));
        // Complete with its summary: refused as before.
        let e = Resume::open(&root, None).err().unwrap().to_string();
        assert!(e.contains("the run is complete"), "{e}");
        std::fs::remove_dir_all(root).unwrap();
    }

    #[test]
    fn a_run_resumed_to_more_episodes_is_the_longer_run() {
        let (straight, split) = (tmp("straight"), tmp("split"));
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.training.stop_training_criteria = crate::config::Criterion::None;
        config.training.max_episodes = 75;
        let options = |root: &Path| RunOptions {
            holdout: 5,
            keep_state: true,
            ..RunOptions::new(root)
        };
        run(&config, &options(&straight), &mut []).unwrap();
        let mut first = config.clone();
        first.training.max_episodes = 40;
        run(&first, &options(&split), &mut []).unwrap();
        assert!(split.join(STATE_FILE).is_file());
        let e = Resume::open(&split, None).err().unwrap().to_string();
        assert!(e.contains("the run is complete (40 episodes"), "{e}");
        let e = Resume::open(&split, Some(40)).err().unwrap().to_string();
        assert!(
            e.contains("--episodes 40 is not above the 40 episodes"),
            "{e}"
        );
        let from = Resume::open(&split, Some(75)).unwrap();
        assert_eq!(from.done, 40);
        let tail = resume(from, &options(&split), &mut []).unwrap();
        assert_eq!(results(&split), results(&straight));
        // The wall clock continues from the state's (taken at episode 40's end): the resumed
        // run's total is past the first part's last row. (Not compared with the first part's
        // own total, which also counts the time after its last boundary.)
        let rows = crate::records::read_episodes(&split.join("episodes.csv")).unwrap();
        assert!(tail.outcome.wall.as_secs_f64() > rows[39].wall_seconds);
        assert!(rows[40].wall_seconds >= rows[39].wall_seconds);
        // The resumed config is the straight run's, new total included.
        assert_eq!(
            std::fs::read_to_string(split.join("config.toml")).unwrap(),
            std::fs::read_to_string(straight.join("config.toml")).unwrap()
        );
        for root in [straight, split] {
            std::fs::remove_dir_all(root).unwrap();
        }
    }

    /// A resume truncates CSV rows written after the training state (here: the state of
    /// episode 20 put back after the run went on to 30), and a state that was changed after it
    /// was written is refused, naming the file.
    #[test]
    fn resuming_drops_later_rows_and_refuses_a_changed_state() {
        let (straight, split) = (tmp("straight-rows"), tmp("split-rows"));
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.training.stop_training_criteria = crate::config::Criterion::None;
        config.training.max_episodes = 30;
        let options = |root: &Path| RunOptions {
            holdout: 0,
            keep_state: true,
            ..RunOptions::new(root)
        };
        run(&config, &options(&straight), &mut []).unwrap();
        let mut first = config.clone();
        first.training.max_episodes = 20;
        run(&first, &options(&split), &mut []).unwrap();
        let state_20 = std::fs::read(split.join(STATE_FILE)).unwrap();
        resume(
            Resume::open(&split, Some(30)).unwrap(),
            &options(&split),
            &mut [],
        )
        .unwrap();
        // As if killed after rows of episodes 21–30 reached the CSVs but not the state.
        std::fs::write(split.join(STATE_FILE), &state_20).unwrap();
        let mut flipped = state_20.clone();
        flipped[state_20.len() / 2] ^= 0x10;
        std::fs::write(split.join(STATE_FILE), &flipped).unwrap();
        let e = Resume::open(&split, Some(30)).err().unwrap();
        let e = format!("{e:#}");
        assert!(
            e.contains("training-state.bin is not a valid training state")
                && e.contains("checksum does not match"),
            "{e}"
        );
        std::fs::write(split.join(STATE_FILE), &state_20[..state_20.len() - 7]).unwrap();
        let e = format!("{:#}", Resume::open(&split, Some(30)).err().unwrap());
        assert!(e.contains("checksum does not match"), "{e}");
        std::fs::write(split.join(STATE_FILE), &state_20).unwrap();
        let from = Resume::open(&split, Some(30)).unwrap();
        assert_eq!(from.done, 20);
        resume(from, &options(&split), &mut []).unwrap();
        assert_eq!(results(&split), results(&straight));
        for root in [straight, split] {
            std::fs::remove_dir_all(root).unwrap();
        }
    }

    /// Without `keep_state` a finished run deletes its training state (the agents stay); an
    /// interrupted one keeps it.
    #[test]
    fn a_finished_run_that_keeps_no_state_deletes_it() {
        let root = tmp("nostate");
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.training.max_episodes = 5;
        let options = RunOptions {
            holdout: 0,
            state_every: Duration::ZERO,
            ..RunOptions::new(&root)
        };
        run(&config, &options, &mut []).unwrap();
        assert!(!root.join(STATE_FILE).exists());
        assert!(root.join("agent/agent.safetensors").is_file());
        std::fs::remove_dir_all(&root).unwrap();
        config.training.stop_training_criteria = crate::config::Criterion::None;
        config.training.max_episodes = 50;
        let mut stopper = Stopper {
            stop: options.stop.clone(),
            episodes: 0,
            finished: false,
        };
        run(&config, &options, &mut [&mut stopper]).unwrap();
        assert!(stopper.finished);
        let from = Resume::open(&root, None).unwrap();
        assert_eq!((from.done, from.config.training.max_episodes), (3, 50));
        drop(from);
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
