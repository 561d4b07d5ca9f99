//! session: above train/eval, the optimum bounds and `run` — one call turns a config into a
//! run folder. It drives [`train`] and turns its [`Event`]s into files (the CSVs, the
//! checkpoints, the training state), evaluates the agent on held-out starts and writes
//! `summary.json`. The CLI, `pickplace experiment` and the Python binding all produce their run
//! folders through [`run`], and [`resume`] continues one from its training state to the results
//! it would have reached uninterrupted. What else watches a run — a progress display, the
//! training-progress plots, the live monitor, an experiment's learning curves, a Python
//! callback — is an [`Observer`] passed in by the caller; what the session has to say besides
//! its files (a warning, a note on cleanup) goes to the observers as a [`Note`], never to a
//! terminal. The library never installs signal handlers: a caller that wants Ctrl-C to stop a
//! run raises the [`StopFlag`] in [`RunOptions`].

mod folder;

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context as _, Result, bail};

use crate::config::{EnvKind, TrainConfig};
use crate::env::Env as _;
use crate::eval::{EvalSummary, HOLDOUT_SEED_BASE, evaluate_split, holdout_seeds};
use crate::optimum::split::{ExactSplit, GapSplit, exact_split};
use crate::optimum::{optimality_gap, seeded_starts, stop_bound, unreachable_warning};
use crate::plan::{Objective, Planner};
use crate::run::{
    Agent, FolderContents, HoldoutOptimum, HoldoutSummary, RunDir, RunFolder, RunLock, RunState,
    RunSummary, STATE_FILE, clean_leftovers,
};
use crate::train::{Event, StopFlag, StopReason, TrainOutcome, train};

use folder::{Best, Folder};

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
    /// A run folder (of format 1 or later) already at `root` is cleared first (`--force`, and
    /// an experiment's unfinished or other-config runs); without, it is refused. A folder that
    /// is not a run, or a run of an older build, is always refused (see
    /// [`RunFolder::prepare`]).
    pub replace: bool,
}

impl RunOptions {
    /// A run into `root` with the CLI's default of 1,000 held-out starts, nobody to stop it, the
    /// training state written every 2 s and deleted when the run is done, and a run already in
    /// `root` cleared (an experiment's default).
    pub fn new(root: impl Into<PathBuf>) -> RunOptions {
        RunOptions {
            root: root.into(),
            holdout: 1000,
            stop: StopFlag::new(),
            state_every: STATE_EVERY,
            state_every_episodes: None,
            keep_state: false,
            replace: true,
        }
    }
}

/// The default [`RunOptions::state_every`].
pub const STATE_EVERY: Duration = Duration::from_secs(2);

/// Something the session says about a run besides its files.
#[derive(Clone, Debug, PartialEq)]
pub enum Note {
    /// Something that may not be what was meant (a stop value that can never be reached).
    Warning(String),
    /// Something done on the way (leftovers of interrupted writes removed, a run restarted).
    Info(String),
}

impl fmt::Display for Note {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Note::Warning(text) => write!(f, "warning: {text}"),
            Note::Info(text) => write!(f, "note: {text}"),
        }
    }
}

/// Something that watches a run besides its folder: it sees every training event after the
/// run folder has recorded it, every refresh of the folder's files, the session's notes and
/// the finished run.
pub trait Observer {
    /// A training event (an episode, an evaluation, a save-criterion checkpoint).
    fn on_event(&mut self, event: &Event<'_>) -> Result<()>;

    /// The folder's CSVs and checkpoints were rewritten, as they are every couple of seconds
    /// while training, and once more when training has ended (before `summary.json`, which
    /// is the folder's last file): pictures drawn from the folder can be redrawn now.
    fn on_refresh(&mut self, _root: &Path, _refresh: Refresh) -> Result<()> {
        Ok(())
    }

    /// The session has something to say (a warning, a note).
    fn on_note(&mut self, _note: &Note) {}

    /// The run has ended and its folder is complete.
    fn on_finish(&mut self, _report: &RunReport) -> Result<()> {
        Ok(())
    }
}

/// Which refresh of a run folder's files [`Observer::on_refresh`] is told of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refresh {
    /// The `n`-th while training, from 1.
    During(u64),
    /// The last: training has ended, the CSVs and agents are final, `summary.json` is next.
    Final,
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

/// Trains `config` into the run folder `options.root` — CSVs, checkpoints, the training state,
/// `summary.json` — then evaluates the agent on held-out starts. Every event goes to
/// `observers` too, after the folder has recorded it. The folder is prepared under its lock
/// first ([`RunFolder::prepare`], with [`RunOptions::replace`]).
pub fn run(
    config: &TrainConfig,
    options: &RunOptions,
    observers: &mut [&mut dyn Observer],
) -> Result<RunReport> {
    config.validate()?;
    let (lock, removed) = RunFolder::prepare(&options.root, options.replace)
        .with_context(|| format!("cannot start a run in {}", options.root.display()))?;
    let mut notes = leftover_notes(&removed);
    let dir = RunDir::create(&options.root, config)?;
    let folder = Folder::new(dir, config, options, lock, None);
    notes.extend(stop_warning(config)?);
    carry_out(config, options, folder, None, None, notes, observers)
}

/// A run folder's training state, verified and ready to continue (see [`Resume::open`]).
pub struct Resume {
    /// The resumed run's config: the run folder's, with its new episode count.
    pub config: TrainConfig,
    /// Episodes done before the break.
    pub done: u64,
    /// The run folder.
    pub root: PathBuf,
    /// What there is to continue from.
    from: From,
    lock: RunLock,
    /// What opening the folder found to say.
    notes: Vec<Note>,
}

/// What a resume continues from.
enum From {
    /// The training state, and how the run ended when it had ended but was killed before
    /// writing its summary.
    State {
        state: Box<RunState<'static>>,
        completed: Option<StopReason>,
    },
    /// Nothing: the run was killed before its first training state (its first couple of
    /// seconds). Training is deterministic, so it is run again from the start.
    Start,
}

impl Resume {
    /// Opens the run folder `root` to continue it up to `episodes` episodes in all (default:
    /// its config's `max_episodes`). Takes the folder's lock, removes temporary files left by
    /// interrupted writes (with a note), reads `config.toml` and verifies the training state
    /// against it. A run killed before it wrote its first training state is trained again
    /// from the start (with a note: the same seed gives the same run). An error when the folder
    /// holds no run, the state is corrupt or belongs to another config, `episodes` is not
    /// above what is done, or the run is complete and no `episodes` is given.
    pub fn open(root: &Path, episodes: Option<u64>) -> Result<Resume> {
        let folder = RunFolder::open(root)
            .with_context(|| format!("--resume {}: no run there", root.display()))?;
        let lock = RunLock::acquire(root)?;
        let mut notes = leftover_notes(&clean_leftovers(root)?);
        let mut config = folder
            .config()
            .with_context(|| format!("--resume {}: the run's config", root.display()))?;
        let from = if folder.has_state() {
            let state_path = root.join(STATE_FILE);
            let state = RunState::read(&state_path, &config)?;
            check_state_config(&state, &config, root)?;
            let finished = finished_reason(&state, &state_path)?;
            let completed = match (&finished, episodes) {
                // Killed after its last training state but before its summary: resuming trains
                // no further and writes what the folder still lacks.
                (Some(reason), None)
                    if *reason != StopReason::Interrupted && folder.summary()?.is_none() =>
                {
                    Some(reason.clone())
                }
                _ => None,
            };
            From::State {
                state: Box::new(state),
                completed,
            }
        } else if let Some(summary) = folder.summary()? {
            bail!(
                "--resume {}: the run is complete ({} episodes, stopped: {}) and has no \
                 training state ({STATE_FILE}; experiments delete it when a run finishes): it \
                 cannot be trained on; train anew",
                root.display(),
                summary.episodes,
                summary.stop.kind()
            );
        } else if folder.format() == 0 {
            bail!(
                "--resume {}: a run folder of an older build (no run.json) with no training \
                 state: it cannot be resumed; train anew into another folder",
                root.display()
            );
        } else {
            notes.push(Note::Info(format!(
                "{} has no training state: the run was stopped before it wrote its first one \
                 (within its first {} s); training it again from the start, which gives the \
                 same results",
                root.display(),
                crate::session::STATE_EVERY.as_secs()
            )));
            From::Start
        };
        let (done, finished) = match &from {
            From::State { state, .. } => (
                state.train.episodes,
                finished_reason(state, &root.join(STATE_FILE))?,
            ),
            From::Start => (0, None),
        };
        let completed = matches!(
            &from,
            From::State {
                completed: Some(_),
                ..
            }
        );
        let total = match (episodes, &finished) {
            (Some(n), _) => n,
            (None, _) if completed => done,
            (None, Some(reason)) if *reason != StopReason::Interrupted => bail!(
                "--resume {}: the run is complete ({done} episodes, stopped: {}); give \
                 --episodes N above {done} to train on",
                root.display(),
                reason.kind()
            ),
            (None, _) => config.training.max_episodes,
        };
        if total <= done && !completed {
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
            from,
            lock,
            notes,
        })
    }
}

/// How the run of a training state ended, when it is the run's last state.
fn finished_reason(state: &RunState<'_>, path: &Path) -> Result<Option<StopReason>> {
    state
        .finished
        .as_deref()
        .map(|json| {
            serde_json::from_str(json).with_context(|| {
                format!("{}: its stop reason {json:?} does not read", path.display())
            })
        })
        .transpose()
}

/// Refuses a training state written under another config than the folder's (other than the
/// episode count, which a resume may raise).
fn check_state_config(state: &RunState<'_>, config: &TrainConfig, root: &Path) -> Result<()> {
    let normalised = |c: &TrainConfig| {
        let mut c = c.clone();
        c.training.max_episodes = 1;
        c.to_toml()
    };
    let state_path = root.join(STATE_FILE);
    let saved = TrainConfig::from_toml(&state.config).map_err(|e| {
        anyhow::anyhow!(
            "{}: its stored config does not load: {e}",
            state_path.display()
        )
    })?;
    if normalised(&saved) != normalised(config) {
        bail!(
            "{} differs from the config the training state {} was written with (other than \
             training.max_episodes): the run cannot resume under another config",
            root.join("config.toml").display(),
            state_path.display()
        );
    }
    Ok(())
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
        from,
        lock,
        mut notes,
    } = from;
    if root != options.root {
        bail!(
            "the run opened from {} cannot continue into another folder, {}",
            root.display(),
            options.root.display()
        );
    }
    notes.extend(stop_warning(&config)?);
    match from {
        From::Start => {
            // Nothing of it is kept: the folder is a run of format 1 or older whose files are
            // all rewritten from the start.
            if let FolderContents::Run(run) = RunFolder::inspect(&root)? {
                run.clear_under(&lock)?;
            }
            let dir = RunDir::create(&root, &config)?;
            let folder = Folder::new(dir, &config, options, lock, None);
            carry_out(&config, options, folder, None, None, notes, observers)
        }
        From::State { state, completed } => {
            let dir = RunDir::resume(&root, &config, done)?;
            let best = state
                .best
                .as_ref()
                .map(|b| Best::restore(&config, b))
                .transpose()?;
            let folder = Folder::new(dir, &config, options, lock, best);
            let state = *state;
            carry_out(
                &config,
                options,
                folder,
                Some(state.train),
                completed,
                notes,
                observers,
            )
        }
    }
}

/// The note saying which leftovers of interrupted writes were removed, if any.
fn leftover_notes(removed: &[PathBuf]) -> Vec<Note> {
    if removed.is_empty() {
        return Vec::new();
    }
    let names: Vec<String> = removed.iter().map(|p| p.display().to_string()).collect();
    vec![Note::Info(format!(
        "removed {} temporary file(s) left by an interrupted write: {}",
        removed.len(),
        names.join(", ")
    ))]
}

/// The warning that `config`'s stop value can never be reached, if it cannot.
fn stop_warning(config: &TrainConfig) -> Result<Option<Note>> {
    let bound = stop_bound(config)?;
    Ok(bound
        .as_ref()
        .and_then(|b| unreachable_warning(config, b))
        .map(Note::Warning))
}

/// Trains (fresh, or on from `snapshot`) into `folder`, then the held-out evaluation and
/// `summary.json`.
fn carry_out(
    config: &TrainConfig,
    options: &RunOptions,
    mut folder: Folder<'_>,
    snapshot: Option<crate::train::TrainSnapshot<'static>>,
    completed: Option<StopReason>,
    notes: Vec<Note>,
    observers: &mut [&mut dyn Observer],
) -> Result<RunReport> {
    for note in &notes {
        observers.iter_mut().for_each(|o| o.on_note(note));
    }
    let bound = stop_bound(config)?;
    let warning = bound.as_ref().and_then(|b| unreachable_warning(config, b));
    let on = |event: Event<'_>| {
        let refreshed = folder.record(&event)?;
        if let Some(count) = refreshed {
            for o in observers.iter_mut() {
                o.on_refresh(&options.root, Refresh::During(count))?;
            }
        }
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
    for o in observers.iter_mut() {
        o.on_refresh(&options.root, Refresh::Final)?;
    }
    let holdout = (options.holdout > 0).then(|| holdout_summary(config, &agent, options.holdout));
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
    folder.write_summary(&summary)?;
    // The exact split comes after every other file is written: a run killed while it is
    // computed is finished all the same.
    let mut summary = summary;
    if let Some(h) = summary.holdout.as_mut()
        && let Some(split) = holdout_split(config, &agent, options.holdout)?
    {
        h.exact = Some(split);
        folder.write_summary(&summary)?;
    }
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

/// The held-out evaluation of `agent` for `summary.json`: greedy episodes from `count`
/// held-out starts with the training step limit, and for a noise-free PickPlace task the
/// planner's optimum on the same starts.
fn holdout_summary(config: &TrainConfig, agent: &Agent, count: usize) -> HoldoutSummary {
    let summary = evaluate_holdout(config, agent, count);
    HoldoutSummary {
        first_seed: HOLDOUT_SEED_BASE,
        max_steps: config.training.max_steps_per_episode,
        optimum: holdout_optimum(config, count).map(|optimal_mean_steps| HoldoutOptimum {
            optimal_mean_steps,
            optimality_gap: optimality_gap(summary.mean_steps, optimal_mean_steps),
        }),
        summary,
        exact: None,
    }
}

/// The exact gap split of `agent` over the `count` held-out starts, for a PickPlace task under
/// non-zero, fully observed noise whose tables fit (`None` otherwise): the split `eval --agent`
/// gives ([`crate::optimum::split::exact_split`]).
fn holdout_split(config: &TrainConfig, agent: &Agent, count: usize) -> Result<Option<GapSplit>> {
    let noise = &config.env.noise;
    if config.env.kind != EnvKind::PickPlace || noise.is_zero() || noise.has_sensor() {
        return Ok(None);
    }
    let mut env = config.env.pick_place()?;
    let starts = seeded_starts(&mut env, &holdout_seeds(None, count));
    let max_steps = config.training.max_steps_per_episode;
    Ok(
        match exact_split(&env, &agent.critic(), &starts, max_steps)? {
            ExactSplit::Split(split) => Some(split),
            ExactSplit::NotAsked | ExactSplit::Unavailable(_) => None,
        },
    )
}

/// Greedy episodes of `agent` from `count` held-out starts, with the training step limit.
fn evaluate_holdout(config: &TrainConfig, agent: &Agent, count: usize) -> EvalSummary {
    let seeds = holdout_seeds(None, count);
    let max_steps = config.training.max_steps_per_episode;
    let env = config
        .env
        .build()
        .expect("a validated config builds its environment");
    crate::with_env!(env, |env| evaluate_split(
        &env,
        || agent.policy(),
        &seeds,
        max_steps,
        crate::eval::threads()
    ))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::AgentKind;
    use crate::train::EvaluationRecord;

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

    /// Under fully observed noise `summary.json` carries the exact split over the held-out
    /// starts, and it is the split `eval --agent` computes (the same function over the same
    /// starts): its three gaps add up to the whole gap and its agent is the held-out one.
    /// Sensor noise and no noise have none.
    #[test]
    fn a_noisy_run_summary_holds_the_exact_gap_split() {
        for (noise, split) in [("grasp=0.1", true), ("sensor=0.1", false), ("", false)] {
            let root = tmp(&format!("split-{noise}"));
            let mut config = TrainConfig::preset("noisy-1obj").unwrap();
            config.env.noise = noise.parse().unwrap();
            config.training.max_episodes = 20;
            let options = RunOptions {
                holdout: 50,
                ..RunOptions::new(&root)
            };
            let report = run(&config, &options, &mut []).unwrap();
            let h = report.summary.holdout.as_ref().unwrap();
            let read = RunFolder::open(&root).unwrap().summary().unwrap().unwrap();
            assert_eq!(read.holdout.as_ref().unwrap().exact, h.exact, "{noise}");
            assert_eq!(h.exact.is_some(), split, "{noise}");
            if let Some(x) = &h.exact {
                assert_eq!(x.starts, 50);
                let whole = x.task_optimum.mean_steps - x.agent.mean_steps;
                let parts = x.mask_gap.steps + x.objective_gap.steps + x.learning_gap.steps;
                assert!((whole + parts).abs() < 1e-9, "{whole} {parts}");
            }
            std::fs::remove_dir_all(root).unwrap();
        }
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
            Agent::load(&root.join("agent"))
                .unwrap()
                .net
                .params()
                .to_vec(),
            Agent::load(&root.join("agent-final"))
                .unwrap()
                .net
                .params()
                .to_vec(),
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

    /// The training state holds the replay memory's filled part, not its capacity: a memory of
    /// 10⁷ transitions after 20 episodes of (1,3) (a few hundred transitions) writes a state of
    /// well under a megabyte (format 1 wrote 1.07 GB of zeros).
    #[test]
    fn the_training_state_stores_the_filled_part_of_the_memory() {
        let root = tmp("big-memory");
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.agent.experience_buffer_length = 10_000_000;
        config.training.stop_training_criteria = crate::config::Criterion::None;
        config.training.max_episodes = 20;
        let options = RunOptions {
            holdout: 0,
            keep_state: true,
            ..RunOptions::new(&root)
        };
        let report = run(&config, &options, &mut []).unwrap();
        let size = std::fs::metadata(root.join(STATE_FILE)).unwrap().len();
        assert!(report.outcome.total_steps > 100);
        assert!(size < 1 << 20, "{size} bytes");
        let from = Resume::open(&root, Some(21)).unwrap();
        assert_eq!(from.done, 20);
        std::fs::remove_dir_all(root).unwrap();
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
        assert_eq!(choice.kind, AgentKind::Best);
        assert_eq!(choice.episode, best.episode);
        assert_eq!(choice.success_rate, Some(best.success_rate));
        let kept = Agent::load(&root).unwrap();
        assert_eq!(kept.meta.episode, best.episode);
        let last = Agent::load(&root.join("agent-final")).unwrap();
        assert_eq!(last.meta.episode, 60);
        assert_eq!(last.net.params(), report.outcome.agent.params());
        std::fs::remove_dir_all(root).unwrap();
    }
}
