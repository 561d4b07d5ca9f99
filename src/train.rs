//! train: the training half of the train/eval stage — MATLAB's `train(agent, env, trainOpts,
//! Evaluator=evaluator)`. It wires env, replay and learner together and reports every episode,
//! evaluation and save to an observer; it writes no files itself (the run folder does).

use std::borrow::Cow;
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rand::{Rng as _, RngCore as _};
use serde::{Deserialize, Serialize};

use crate::config::{Criterion, TrainConfig};
use crate::env::{Env, GoalEnv, TimeLimit};
use crate::error::{CheckpointError, ConfigError};
use crate::eval::{EvalSummary, evaluate_split};
use crate::learner::critic::Critic;
use crate::learner::dqn::Dqn;
use crate::policy::{Greedy, greedy_index, random_index};
use crate::replay::hindsight::{Memory, StateTransition};
use crate::replay::{Batch, ReplayBuffer, StoredReplay};
use crate::seed::{self, Stream};

pub mod starts;
use starts::{ExactEvaluator, StartPrioritizer, StoredStarts};

/// One row of `episodes.csv`: what MATLAB's training monitor shows, and a little more.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Episode number, from 1.
    pub episode: u64,
    /// Sum of rewards.
    pub reward: f64,
    /// Steps taken.
    pub steps: u32,
    /// The episode reached the goal.
    pub success: bool,
    /// Mean reward over the averaging window.
    pub average_reward: f64,
    /// Mean steps over the averaging window.
    pub average_steps: f64,
    /// Environment steps since training began.
    pub total_steps: u64,
    /// max_a Q(s0, a) at the episode's start (MATLAB's "Episode Q0").
    pub q0: f32,
    /// ε at the end of the episode.
    pub epsilon: f64,
    /// Mean loss of the episode's updates (NaN when there were none).
    pub mean_loss: f32,
    /// Seconds since training began (the only column that differs between identical runs).
    pub wall_seconds: f64,
}

/// One row of `evaluations.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvaluationRecord {
    /// Training episode after which the evaluation ran.
    pub episode: u64,
    /// Environment steps since training began.
    pub total_steps: u64,
    /// The evaluator's statistic (`evaluation_statistic_type` of the episode rewards).
    pub statistic: f64,
    /// Mean episode reward.
    pub mean_reward: f64,
    /// Share of evaluation episodes that reached the goal.
    pub success_rate: f64,
    /// Mean steps of the evaluation episodes.
    pub mean_steps: f64,
}

/// What the training loop tells its observer.
pub enum Event<'a> {
    /// An episode ended.
    Episode {
        /// Its figures.
        record: &'a EpisodeRecord,
        /// The online critic after it.
        agent: &'a Critic,
    },
    /// An evaluation ended.
    Evaluation {
        /// Its figures.
        record: &'a EvaluationRecord,
        /// The online critic it evaluated.
        agent: &'a Critic,
    },
    /// `save_agent_criteria` was met after `episode`: save this critic.
    SaveAgent {
        /// The episode that met the criterion.
        episode: u64,
        /// The online critic.
        agent: &'a Critic,
    },
    /// An evaluation of a curriculum's stage before its last (`training.curriculum`): it
    /// decides promotion, and is not one of the run's evaluations.
    StageEvaluation {
        /// Its figures (of the stage's task and step limit).
        record: &'a EvaluationRecord,
        /// The stage evaluated (0 first).
        stage: usize,
    },
    /// The curriculum moved to its next stage after an evaluation.
    Promoted(Promotion),
    /// An episode boundary, after the episode's other events: the whole training state as it
    /// stands, from which [`resume`] continues exactly as this run does. Emitted after every
    /// episode but one that diverged (borrowed, so it costs nothing unless written).
    Boundary {
        /// The state.
        state: &'a TrainSnapshot<'a>,
        /// Why training stops here, if it does (the last boundary of the run).
        stopping: Option<&'a StopReason>,
    },
}

/// A curriculum's move to its next stage ([`Event::Promoted`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Promotion {
    /// The episode after whose evaluation it moved.
    pub episode: u64,
    /// The new stage (0 first; the last is the env's own task).
    pub stage: usize,
    /// The new stage's N.
    pub objects: usize,
    /// The new stage's M.
    pub locations: usize,
    /// The new stage's step limit.
    pub max_steps: u32,
    /// The success rate of the evaluation that promoted it.
    pub success_rate: f64,
}

/// A request to stop training at the next episode boundary, shared between the loop and
/// whoever may ask (the CLI's signal handler, the monitor's Stop button, a Python callback).
/// The library never installs signal handlers: its caller decides what sets the flag.
#[derive(Clone, Debug, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// A flag nobody has raised yet.
    pub fn new() -> StopFlag {
        StopFlag::default()
    }

    /// Asks training to stop after the episode under way.
    pub fn request(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether a stop was asked for.
    pub fn is_requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// Why training ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum StopReason {
    /// `max_episodes` ran.
    MaxEpisodes,
    /// A stop was requested ([`StopFlag`]); the episode under way was finished first.
    Interrupted,
    /// Training diverged: a loss or a weight stopped being finite in `episode` at `step`. The
    /// outcome's agent is the last finite one, from the end of the episode before.
    Diverged {
        /// The episode it happened in.
        episode: u64,
        /// The step of that episode (1-based; 0: found at the episode's end).
        step: u32,
        /// What was found.
        detail: String,
    },
    /// The stop criterion was met.
    Criterion {
        /// Which.
        criterion: Criterion,
        /// The value that met it.
        value: f64,
    },
}

impl StopReason {
    /// Its `kind`, as `summary.json` writes it: `max-episodes`, `interrupted`, `diverged` or
    /// `criterion`.
    pub fn kind(&self) -> &'static str {
        match self {
            StopReason::MaxEpisodes => "max-episodes",
            StopReason::Interrupted => "interrupted",
            StopReason::Diverged { .. } => "diverged",
            StopReason::Criterion { .. } => "criterion",
        }
    }
}

/// The result of a training run.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// The trained online critic.
    pub agent: Critic,
    /// Episodes run (those of the run it resumed included).
    pub episodes: u64,
    /// Environment steps.
    pub total_steps: u64,
    /// Gradient updates.
    pub updates: u64,
    /// Why it stopped.
    pub stop: StopReason,
    /// The last evaluation, if any.
    pub last_evaluation: Option<EvaluationRecord>,
    /// Wall time of the whole run (a resumed run's continues the one it resumed).
    pub wall: Duration,
    /// Time inside `Dqn::update`.
    pub update_time: Duration,
}

/// Everything the training loop carries from one episode to the next: the environment (whose
/// generator draws the next starts), the learner (online and target critics, Adam), the
/// memory, the exploration and sampling generators, ε, the counters and the averaging window.
/// [`TrainState::new`] makes the state a run starts from; [`TrainState::restore`] rebuilds one
/// from a [`TrainSnapshot`], and training on from it gives what the run it was taken from gave.
pub struct TrainState<E: Env> {
    /// The training environment, under the step limit.
    pub env: TimeLimit<E>,
    /// The learner.
    pub dqn: Dqn,
    /// The replay memory (plain or hindsight).
    pub memory: Memory<E::State>,
    /// ε-greedy exploration's generator.
    pub explore: seed::Rng,
    /// The replay sampler's generator.
    pub sampler: seed::Rng,
    /// ε.
    pub epsilon: f64,
    /// (reward, steps) of the last episodes, for the averages.
    pub window: VecDeque<(f64, u32)>,
    /// Episodes done.
    pub episodes: u64,
    /// Environment steps done.
    pub total_steps: u64,
    /// Time spent inside updates.
    pub update_time: Duration,
    /// Wall time of the run before this process took it over (0 for a fresh run).
    pub wall_before: Duration,
    /// The last evaluation, if any.
    pub last_evaluation: Option<EvaluationRecord>,
    /// The critic at the end of the last episode whose weights were all finite: what a run that
    /// diverges keeps. A copy per episode, into a buffer allocated once.
    pub last_finite: Critic,
    /// Start prioritisation by exact regret (`training.start_prioritization`), if asked for.
    pub starts: Option<StartPrioritizer>,
    /// The exact evaluator (`evaluator.exact`), if asked for.
    pub exact_evaluator: Option<ExactEvaluator>,
}

/// A [`TrainState`] at an episode boundary, as a training-state checkpoint stores it (serde;
/// borrowed from the live state when written, owned when read). At a boundary the hindsight
/// memory holds no pending episode and the last finite critic is the online one, so neither is
/// stored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainSnapshot<'a> {
    /// Episodes done.
    pub episodes: u64,
    /// Environment steps done.
    pub total_steps: u64,
    /// Gradient updates done.
    pub updates: u64,
    /// Time spent inside updates.
    pub update_time: Duration,
    /// Wall time of the run so far.
    pub wall: Duration,
    /// ε.
    pub epsilon: f64,
    /// The averaging window.
    pub window: Cow<'a, VecDeque<(f64, u32)>>,
    /// The online critic's parameters.
    pub online: Cow<'a, [f32]>,
    /// The target critic's parameters.
    pub target: Cow<'a, [f32]>,
    /// Adam's step count.
    pub adam_steps: u64,
    /// Adam's first moments.
    pub adam_m: Cow<'a, [f32]>,
    /// Adam's second moments.
    pub adam_v: Cow<'a, [f32]>,
    /// The exploration generator.
    pub explore: Cow<'a, seed::Rng>,
    /// The replay sampler's generator.
    pub sampler: Cow<'a, seed::Rng>,
    /// The hindsight goal generator.
    pub hindsight: Cow<'a, seed::Rng>,
    /// The environment's own generator (the next starts), if it has one.
    pub env: Option<seed::Rng>,
    /// The replay buffer: its filled part and write position.
    pub replay: SnapshotReplay<'a>,
    /// The last evaluation, if any.
    pub last_evaluation: Option<EvaluationRecord>,
    /// The start prioritiser's generator and regrets, if the run has one.
    pub starts: Option<Cow<'a, StoredStarts>>,
    /// The curriculum's stage (`training.curriculum`; 0 without one).
    pub curriculum_stage: u32,
}

/// The replay buffer of a [`TrainSnapshot`]: the live buffer while a run is going (borrowed;
/// copied into its stored form only when written), or the stored form read from a file
/// ([`StoredReplay`]: the filled part, checked against the config when restored).
#[derive(Clone, Debug)]
pub enum SnapshotReplay<'a> {
    /// The running buffer.
    Live(&'a ReplayBuffer),
    /// As a training state stored it.
    Stored(Box<StoredReplay>),
}

impl SnapshotReplay<'_> {
    /// The stored form (a copy of the filled part when live).
    pub fn stored(&self) -> std::borrow::Cow<'_, StoredReplay> {
        match self {
            SnapshotReplay::Live(b) => std::borrow::Cow::Owned(b.stored()),
            SnapshotReplay::Stored(s) => std::borrow::Cow::Borrowed(&**s),
        }
    }
}

impl PartialEq for SnapshotReplay<'_> {
    fn eq(&self, other: &Self) -> bool {
        self.stored() == other.stored()
    }
}

impl Serialize for SnapshotReplay<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.stored().serialize(s)
    }
}

impl<'de> Deserialize<'de> for SnapshotReplay<'_> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        StoredReplay::deserialize(d).map(|s| SnapshotReplay::Stored(Box::new(s)))
    }
}

impl<E: GoalEnv> TrainState<E> {
    /// The state a run of `config` on `env` starts from: fresh critics from the run seed's
    /// init stream, an empty memory, every generator at the start of its named stream.
    pub fn new(config: &TrainConfig, env: E) -> TrainState<E> {
        let agent = &config.agent;
        let view = config.agent_view();
        let (obs_len, n) = (view.obs_len(&env), env.num_actions());
        let dqn = Dqn::new(
            config.dqn_settings(obs_len, n),
            agent.mini_batch_size,
            &mut seed::stream(config.seed, Stream::Init),
        );
        let mut replay = ReplayBuffer::new(
            agent.experience_buffer_length,
            obs_len,
            n,
            agent.mask_invalid_actions,
        );
        if let Some(p) = &agent.prioritized_replay {
            replay.prioritize(p.priority_exponent);
        }
        let memory = Memory::new(
            replay,
            agent.hindsight,
            seed::stream(config.seed, Stream::Hindsight),
            obs_len,
            n,
            agent.mask_invalid_actions,
        )
        .with_view(view)
        .with_n_step(agent.num_steps_to_look_ahead, agent.discount_factor)
        .with_shaping(agent.potential_shaping);
        let mut env = TimeLimit::new(env, config.training.max_steps_per_episode);
        if let Some(c) = env.as_curriculum() {
            env.max_steps = c.current().max_steps;
        }
        TrainState {
            env,
            last_finite: dqn.online.clone(),
            dqn,
            memory,
            explore: seed::stream(config.seed, Stream::Explore),
            sampler: seed::stream(config.seed, Stream::Replay),
            epsilon: agent.epsilon_greedy.epsilon,
            window: VecDeque::new(),
            episodes: 0,
            total_steps: 0,
            update_time: Duration::ZERO,
            wall_before: Duration::ZERO,
            last_evaluation: None,
            starts: None,
            exact_evaluator: None,
        }
    }

    /// The state `snapshot` was taken of, for a run of `config` on `env`; an error naming the
    /// first part that does not fit the config (array lengths, the replay buffer's shape and
    /// contents, the averaging window, a generator the environment lacks or misses).
    pub fn restore(
        config: &TrainConfig,
        env: E,
        snapshot: TrainSnapshot<'_>,
    ) -> Result<TrainState<E>, CheckpointError> {
        let bad = |detail: String| CheckpointError::Mismatch {
            path: "the training state".into(),
            detail,
        };
        let mut state = TrainState::new(config, env);
        let params = state.dqn.online.params().len();
        for (name, got) in [
            ("online critic", snapshot.online.len()),
            ("target critic", snapshot.target.len()),
            ("Adam first moments", snapshot.adam_m.len()),
            ("Adam second moments", snapshot.adam_v.len()),
        ] {
            if got != params {
                return Err(bad(format!(
                    "the {name} has {got} parameters, expected {params} for the {} critic of \
                     sizes {:?}",
                    state.dqn.settings.critic.kind(),
                    state.dqn.settings.critic.summary()
                )));
            }
        }
        if let Some(i) = snapshot.online.iter().position(|p| !p.is_finite()) {
            return Err(bad(format!(
                "online parameter {i} is {}, expected a finite weight",
                snapshot.online[i]
            )));
        }
        let agent = &config.agent;
        let (obs_len, n) = (
            config.agent_view().obs_len(&state.env),
            state.env.num_actions(),
        );
        let replay = ReplayBuffer::restore(
            &snapshot.replay.stored(),
            agent.experience_buffer_length,
            obs_len,
            n,
            agent.mask_invalid_actions,
            agent.num_steps_to_look_ahead > 1,
            agent.prioritized_replay.map(|p| p.priority_exponent),
        )
        .map_err(bad)?;
        let window = config.training.score_averaging_window_length;
        if snapshot.window.len() > window || snapshot.window.len() as u64 > snapshot.episodes {
            return Err(bad(format!(
                "the averaging window holds {} episodes, expected at most {} (the window \
                 length {window}, and no more than the {} episodes done)",
                snapshot.window.len(),
                window.min(snapshot.episodes.min(usize::MAX as u64) as usize),
                snapshot.episodes
            )));
        }
        if snapshot.episodes > config.training.max_episodes {
            return Err(bad(format!(
                "it is after episode {}, beyond the config's max_episodes {}",
                snapshot.episodes, config.training.max_episodes
            )));
        }
        if !(0.0..=1.0).contains(&snapshot.epsilon) {
            return Err(bad(format!("ε = {}, expected 0 to 1", snapshot.epsilon)));
        }
        // The curriculum's stage first: the generator restored is that stage's.
        match state.env.as_curriculum() {
            Some(c) => {
                if !c.set_stage(snapshot.curriculum_stage as usize) {
                    return Err(bad(format!(
                        "curriculum stage {}, expected 0 to {} (its config's stages)",
                        snapshot.curriculum_stage,
                        c.stages() - 1
                    )));
                }
                let max_steps = c.current().max_steps;
                state.env.max_steps = max_steps;
            }
            None if snapshot.curriculum_stage != 0 => {
                return Err(bad(format!(
                    "curriculum stage {}, but its config has no [training.curriculum]",
                    snapshot.curriculum_stage
                )));
            }
            None => {}
        }
        match (state.env.generator(), snapshot.env) {
            (Some(rng), Some(saved)) => *rng = saved,
            (None, None) => {}
            (has, _) => {
                return Err(bad(format!(
                    "it {} an environment generator, and the environment {}",
                    if has.is_some() { "holds no" } else { "holds" },
                    if has.is_some() { "has one" } else { "has none" }
                )));
            }
        }
        state
            .dqn
            .online
            .params_mut()
            .copy_from_slice(&snapshot.online);
        state
            .dqn
            .target
            .params_mut()
            .copy_from_slice(&snapshot.target);
        state.dqn.adam.t = snapshot.adam_steps;
        state.dqn.adam.m.copy_from_slice(&snapshot.adam_m);
        state.dqn.adam.v.copy_from_slice(&snapshot.adam_v);
        state.dqn.updates = snapshot.updates;
        state
            .last_finite
            .params_mut()
            .copy_from_slice(&snapshot.online);
        state.memory.replay = replay;
        state.memory.set_generator(snapshot.hindsight.into_owned());
        state.explore = snapshot.explore.into_owned();
        state.sampler = snapshot.sampler.into_owned();
        state.epsilon = snapshot.epsilon;
        state.window = snapshot.window.into_owned();
        state.episodes = snapshot.episodes;
        state.total_steps = snapshot.total_steps;
        state.update_time = snapshot.update_time;
        state.wall_before = snapshot.wall;
        state.last_evaluation = snapshot.last_evaluation;
        state.starts = StartPrioritizer::for_config(config)
            .map_err(|e| bad(format!("its config does not run: {e}")))?;
        state.exact_evaluator = ExactEvaluator::for_config(config)
            .map_err(|e| bad(format!("its config does not run: {e}")))?;
        match (&mut state.starts, snapshot.starts) {
            (Some(p), Some(stored)) => p.restore(stored.into_owned())?,
            (None, None) => {}
            (has, _) => {
                return Err(bad(format!(
                    "it {} start-prioritisation state, and the config {}",
                    if has.is_some() { "holds no" } else { "holds" },
                    if has.is_some() {
                        "asks for start prioritisation"
                    } else {
                        "does not"
                    }
                )));
            }
        }
        Ok(state)
    }

    /// The state at this episode boundary, borrowed, with `wall` the run's wall time so far.
    pub fn snapshot(&mut self, wall: Duration) -> TrainSnapshot<'_> {
        debug_assert!(self.memory.between_episodes());
        let env = self.env.generator().cloned();
        TrainSnapshot {
            episodes: self.episodes,
            total_steps: self.total_steps,
            updates: self.dqn.updates,
            update_time: self.update_time,
            wall,
            epsilon: self.epsilon,
            window: Cow::Borrowed(&self.window),
            online: Cow::Borrowed(self.dqn.online.params()),
            target: Cow::Borrowed(self.dqn.target.params()),
            adam_steps: self.dqn.adam.t,
            adam_m: Cow::Borrowed(&self.dqn.adam.m),
            adam_v: Cow::Borrowed(&self.dqn.adam.v),
            explore: Cow::Borrowed(&self.explore),
            sampler: Cow::Borrowed(&self.sampler),
            hindsight: Cow::Borrowed(self.memory.generator()),
            env,
            replay: SnapshotReplay::Live(&self.memory.replay),
            last_evaluation: self.last_evaluation.clone(),
            starts: self.starts.as_ref().map(|p| Cow::Borrowed(p.stored())),
            curriculum_stage: self.env.as_curriculum().map_or(0, |c| c.stage() as u32),
        }
    }
}

/// Trains a DQN agent on the task `config` describes (PickPlace or bit-flip), telling `on` of
/// every episode, evaluation and save, and stopping early at an episode boundary once `stop` is
/// raised. Every random stream derives from `config.seed`, so the same config gives the same
/// records (but for wall times).
pub fn train<Err: From<ConfigError>>(
    config: &TrainConfig,
    stop: &StopFlag,
    on: impl FnMut(Event<'_>) -> Result<(), Err>,
) -> Result<TrainOutcome, Err> {
    config.validate()?;
    let starts = StartPrioritizer::for_config(config)?;
    let exact_evaluator = ExactEvaluator::for_config(config)?;
    if let Some(c) = &config.training.curriculum {
        let env = config.curriculum_env(c)?;
        return train_env(config, TrainState::new(config, env), stop, on);
    }
    crate::with_env!(config.env.build()?, |env| train_env(
        config,
        TrainState {
            starts,
            exact_evaluator,
            ..TrainState::new(config, env)
        },
        stop,
        on
    ))
}

/// Continues the run of `config` whose state at an episode boundary is `snapshot` (see
/// [`Event::Boundary`]), up to `config.training.max_episodes`: the episodes, evaluations, saves
/// and agent are those the run would have gone on to without the break.
pub fn resume<Err: From<ConfigError> + From<CheckpointError>>(
    config: &TrainConfig,
    snapshot: TrainSnapshot<'_>,
    stop: &StopFlag,
    on: impl FnMut(Event<'_>) -> Result<(), Err>,
) -> Result<TrainOutcome, Err> {
    config.validate()?;
    if let Some(c) = &config.training.curriculum {
        let state = TrainState::restore(config, config.curriculum_env(c)?, snapshot)?;
        return train_env(config, state, stop, on);
    }
    crate::with_env!(config.env.build()?, |env| {
        let state = TrainState::restore(config, env, snapshot)?;
        train_env(config, state, stop, on)
    })
}

/// The training loop, for any goal environment, from state `s` (fresh or restored) to the end.
pub fn train_env<E: GoalEnv + Clone + Send + Sync, Err>(
    config: &TrainConfig,
    mut s: TrainState<E>,
    stop_flag: &StopFlag,
    mut on: impl FnMut(Event<'_>) -> Result<(), Err>,
) -> Result<TrainOutcome, Err> {
    let opts = &config.training;
    let mut scratch = Scratch::new(&s);
    let first_start = seed::stream(config.seed, Stream::Env).next_u64();
    let started = Instant::now();
    let mut stop = StopReason::MaxEpisodes;
    for episode in s.episodes + 1..=opts.max_episodes {
        let start = (episode == 1).then_some(first_start);
        let tally = match play_episode(config, &mut s, &mut scratch, episode, start) {
            Ok(tally) => tally,
            Err(diverged) => {
                stop = diverged;
                break;
            }
        };
        s.memory.end_episode(&s.env.env);
        if let Err(diverged) = s.keep_finite(episode) {
            stop = diverged;
            break;
        }
        s.episodes = episode;
        if let Some(p) = s.starts.as_mut().filter(|p| p.due(episode)) {
            p.refresh(&s.dqn.online);
        }
        let wall = s.wall_before + started.elapsed();
        let record = s.episode_record(episode, &tally, opts.score_averaging_window_length, wall);
        on(Event::Episode {
            record: &record,
            agent: &s.dqn.online,
        })?;
        let mut evaluated = evaluate_if_due(config, &mut s, episode);
        // A curriculum's evaluations before its last stage decide promotion alone: they are
        // of a smaller task, so they neither stop the run, nor save or rank its agents.
        let last_stage = s.env.as_curriculum().is_none_or(|c| c.at_last());
        if !last_stage && let Some(rec) = evaluated.take() {
            on(Event::StageEvaluation {
                record: &rec,
                stage: s.env.as_curriculum().map_or(0, |c| c.stage()),
            })?;
            if let Some(promotion) = promote(config, &mut s, &rec, episode) {
                on(Event::Promoted(promotion))?;
            }
        }
        if let Some(rec) = &evaluated {
            on(Event::Evaluation {
                record: rec,
                agent: &s.dqn.online,
            })?;
        }
        if let Some(value) = criterion_value(opts.save_agent_criteria, &record, evaluated.as_ref())
            && value >= opts.save_agent_value
            && last_stage
        {
            on(Event::SaveAgent {
                episode,
                agent: &s.dqn.online,
            })?;
        }
        let stopping = stop_reason(opts, &record, evaluated.as_ref(), episode, stop_flag)
            .filter(|r| last_stage || !matches!(r, StopReason::Criterion { .. }));
        on(Event::Boundary {
            state: &s.snapshot(s.wall_before + started.elapsed()),
            stopping: stopping.as_ref(),
        })?;
        if let Some(reason) = stopping {
            stop = reason;
            break;
        }
    }
    let wall = s.wall_before + started.elapsed();
    let agent = match stop {
        StopReason::Diverged { .. } => s.last_finite,
        _ => s.dqn.online,
    };
    Ok(TrainOutcome {
        episodes: s.episodes,
        total_steps: s.total_steps,
        stop,
        last_evaluation: s.last_evaluation,
        update_time: s.update_time,
        updates: s.dqn.updates,
        wall,
        agent,
    })
}

/// The buffers the training loop reuses from step to step: the encoded observation, the valid
/// actions, the Q-values and the replay batch.
struct Scratch {
    obs: Vec<f32>,
    valid: Vec<bool>,
    q: Vec<f32>,
    batch: Batch,
}

impl Scratch {
    fn new<E: GoalEnv + Clone>(s: &TrainState<E>) -> Scratch {
        let (obs_len, n) = (s.dqn.online.inputs(), s.env.num_actions());
        Scratch {
            obs: vec![0.0; obs_len],
            valid: vec![true; n],
            q: vec![0.0; n],
            batch: Batch::default(),
        }
    }
}

/// What one training episode amounted to.
struct EpisodeTally {
    /// Its return.
    reward: f64,
    /// Its steps.
    steps: u32,
    /// It ended on the goal.
    success: bool,
    /// max_a Q(s0, a), when the critic ran on the first state.
    q0: Option<f32>,
    /// Sum and count of its updates' losses.
    loss_sum: f32,
    losses: u32,
}

/// Plays one training episode from a prioritised start (start prioritisation) or else the
/// start reset seed `start` draws (none: the env's own stream): ε-greedy actions (among valid ones with masking), every transition into the
/// memory, the learner's updates on their schedule, ε's decay after every step. Stops with the
/// divergence at the first non-finite loss.
fn play_episode<E: GoalEnv + Clone>(
    config: &TrainConfig,
    s: &mut TrainState<E>,
    w: &mut Scratch,
    episode: u64,
    start: Option<u64>,
) -> Result<EpisodeTally, StopReason> {
    let agent = &config.agent;
    let view = config.agent_view();
    let n = w.q.len();
    // A prioritised start (replayed, drawing nothing), else the reset law's next draw.
    let replay = s.starts.as_mut().and_then(|p| p.choose());
    let mut state = match replay {
        Some(from) => s
            .env
            .reset_to(&from)
            .expect("start prioritisation runs on the lesson's task (validated)"),
        None => s.env.reset(start),
    };
    let mut tally = EpisodeTally {
        reward: 0.0,
        steps: 0,
        success: false,
        q0: None,
        loss_sum: 0.0,
        losses: 0,
    };
    loop {
        let valid_only = view.mask(&s.env, &state, &mut w.valid);
        let exploring = s.explore.random::<f64>() < s.epsilon;
        // The critic runs only when its answer is used: the greedy action, or Q0.
        if !exploring || tally.q0.is_none() {
            view.encode(&s.env, &state, tally.steps, &mut w.obs);
            s.dqn.q_values(&w.obs, &mut w.q);
            tally.q0.get_or_insert(w.q[greedy_index(&w.q, valid_only)]);
        }
        let action = if exploring {
            random_index(&mut s.explore, n, valid_only)
        } else {
            greedy_index(&w.q, valid_only)
        };
        let step = s.env.step(action);
        let t = StateTransition {
            state,
            action,
            next: step.state,
            reward: step.reward,
            terminated: step.terminated,
            t: tally.steps,
        };
        s.memory.record(&s.env.env, t);
        learn(config, s, &mut w.batch, &mut tally).map_err(|detail| StopReason::Diverged {
            episode,
            step: tally.steps + 1,
            detail,
        })?;
        if s.epsilon > agent.epsilon_greedy.epsilon_min {
            s.epsilon *= 1.0 - agent.epsilon_greedy.epsilon_decay;
        }
        (tally.reward, tally.steps, s.total_steps, state) = (
            tally.reward + step.reward,
            tally.steps + 1,
            s.total_steps + 1,
            step.state,
        );
        if step.terminated || step.truncated {
            tally.success = step.terminated;
            return Ok(tally);
        }
    }
}

/// The learner's updates after an env step, SB3's `train_freq` / `gradient_steps`: after every
/// `learning_frequency`-th step once the memory holds a batch, `gradient_steps` mini-batches
/// (1 and 1: MATLAB's one update per step), drawn uniformly or by priority (then each update's
/// TD errors are the drawn transitions' new priorities). Each loss goes into the tally; a
/// non-finite one is the error, naming it.
fn learn<E: GoalEnv + Clone>(
    config: &TrainConfig,
    s: &mut TrainState<E>,
    batch: &mut Batch,
    tally: &mut EpisodeTally,
) -> Result<(), String> {
    let agent = &config.agent;
    let batch_size = agent.mini_batch_size;
    let learns = s.memory.replay.len() >= batch_size
        && (s.total_steps + 1).is_multiple_of(agent.learning_frequency);
    for _ in 0..if learns { agent.gradient_steps } else { 0 } {
        match &agent.prioritized_replay {
            Some(p) => {
                let beta = p.importance_sampling_exponent(s.dqn.updates);
                s.memory
                    .replay
                    .sample_prioritized(batch_size, beta, &mut s.sampler, batch);
            }
            None => s.memory.replay.sample(batch_size, &mut s.sampler, batch),
        }
        let t = Instant::now();
        let loss = s.dqn.update(batch).loss;
        s.update_time += t.elapsed();
        s.memory
            .replay
            .update_priorities(batch, s.dqn.td_errors(batch));
        if !loss.is_finite() {
            return Err(format!("the loss is {loss}"));
        }
        tally.loss_sum += loss;
        tally.losses += 1;
    }
    Ok(())
}

/// The greedy evaluation after `episode`, when the evaluator is due (every
/// `evaluation_frequency` episodes) — exact with `evaluator.exact`, else one sampled episode per
/// start: its record, kept as the state's last evaluation.
fn evaluate_if_due<E: GoalEnv + Clone + Send + Sync>(
    config: &TrainConfig,
    s: &mut TrainState<E>,
    episode: u64,
) -> Option<EvaluationRecord> {
    let ev = config
        .evaluator
        .as_ref()
        .filter(|ev| episode.is_multiple_of(ev.evaluation_frequency))?;
    let (net, view) = (&s.dqn.online, config.agent_view());
    if let Some(exact) = &s.exact_evaluator {
        let e = exact.evaluate(net, ev.evaluation_statistic_type);
        let rec = EvaluationRecord {
            episode,
            total_steps: s.total_steps,
            statistic: e.statistic,
            mean_reward: e.mean_reward,
            success_rate: e.success_rate,
            mean_steps: e.mean_steps,
        };
        s.last_evaluation = Some(rec.clone());
        return Some(rec);
    }
    // Copies of the unwrapped training env: `evaluate_split` enforces the step limit itself
    // and reseeds every episode, so the training episodes' generator is not touched.
    let summary = evaluate_split(
        &s.env.env,
        || Greedy::with_view(net, view),
        &ev.seeds(),
        s.env.max_steps,
        crate::eval::threads(),
    );
    let statistic = summary.statistic(ev.evaluation_statistic_type);
    let rec = evaluation_record(episode, s.total_steps, &summary, statistic);
    s.last_evaluation = Some(rec.clone());
    Some(rec)
}

/// Moves a curriculum to its next stage if `rec` (an evaluation of its current stage after
/// `episode`) reaches `promote_at`: the next stage's step limit applies from the next episode.
fn promote<E: GoalEnv + Clone + Send + Sync>(
    config: &TrainConfig,
    s: &mut TrainState<E>,
    rec: &EvaluationRecord,
    episode: u64,
) -> Option<Promotion> {
    let promote_at = config.training.curriculum.as_ref()?.promote_at;
    if rec.success_rate < promote_at {
        return None;
    }
    let c = s.env.as_curriculum()?;
    let stage = c.advance()?;
    let current = c.current();
    let (task, max_steps) = (current.env.task, current.max_steps);
    s.env.max_steps = max_steps;
    Some(Promotion {
        episode,
        stage,
        objects: task.objects(),
        locations: task.locations(),
        max_steps,
        success_rate: rec.success_rate,
    })
}

/// Why training stops after `episode`, if it does: the stop criterion met, the last episode
/// done, or a stop requested.
fn stop_reason(
    opts: &crate::config::TrainingOptions,
    record: &EpisodeRecord,
    evaluated: Option<&EvaluationRecord>,
    episode: u64,
    stop_flag: &StopFlag,
) -> Option<StopReason> {
    match criterion_value(opts.stop_training_criteria, record, evaluated) {
        Some(value) if value >= opts.stop_training_value => Some(StopReason::Criterion {
            criterion: opts.stop_training_criteria,
            value,
        }),
        _ if episode == opts.max_episodes => Some(StopReason::MaxEpisodes),
        _ if stop_flag.is_requested() => Some(StopReason::Interrupted),
        _ => None,
    }
}

impl<E: GoalEnv + Clone + Send + Sync> TrainState<E> {
    /// Keeps the online critic as the last finite one after `episode`, or says where it stopped
    /// being finite.
    fn keep_finite(&mut self, episode: u64) -> Result<(), StopReason> {
        let params = self.dqn.online.params();
        if let Some(i) = params.iter().position(|p| !p.is_finite()) {
            return Err(StopReason::Diverged {
                episode,
                step: 0,
                detail: format!("weight {i} is {}", params[i]),
            });
        }
        self.last_finite.params_mut().copy_from_slice(params);
        Ok(())
    }

    /// The `episodes.csv` row of `episode`, its return and steps first entered into the
    /// averaging window.
    fn episode_record(
        &mut self,
        episode: u64,
        tally: &EpisodeTally,
        window_length: usize,
        wall: Duration,
    ) -> EpisodeRecord {
        if self.window.len() == window_length {
            self.window.pop_front();
        }
        self.window.push_back((tally.reward, tally.steps));
        let w = self.window.len() as f64;
        EpisodeRecord {
            episode,
            reward: tally.reward,
            steps: tally.steps,
            success: tally.success,
            total_steps: self.total_steps,
            q0: tally.q0.unwrap_or(f32::NAN),
            epsilon: self.epsilon,
            average_reward: self.window.iter().map(|e| e.0).sum::<f64>() / w,
            average_steps: self.window.iter().map(|e| e.1 as f64).sum::<f64>() / w,
            mean_loss: if tally.losses > 0 {
                tally.loss_sum / tally.losses as f32
            } else {
                f32::NAN
            },
            wall_seconds: wall.as_secs_f64(),
        }
    }
}

fn evaluation_record(
    episode: u64,
    total_steps: u64,
    s: &EvalSummary,
    statistic: f64,
) -> EvaluationRecord {
    EvaluationRecord {
        episode,
        total_steps,
        statistic,
        mean_reward: s.mean_return,
        success_rate: s.success_rate,
        mean_steps: s.mean_steps,
    }
}

/// The figure `criterion` compares with its value after this episode (`None`: not checked now,
/// e.g. an evaluation criterion in an episode without evaluation).
fn criterion_value(
    criterion: Criterion,
    rec: &EpisodeRecord,
    eval: Option<&EvaluationRecord>,
) -> Option<f64> {
    match criterion {
        Criterion::None => None,
        Criterion::AverageReward => Some(rec.average_reward),
        Criterion::EpisodeReward => Some(rec.reward),
        Criterion::AverageSteps => Some(rec.average_steps),
        Criterion::GlobalStepCount => Some(rec.total_steps as f64),
        Criterion::EpisodeCount => Some(rec.episode as f64),
        Criterion::EvaluationStatistic => eval.map(|e| e.statistic),
        Criterion::SuccessRate => eval.map(|e| e.success_rate),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{EvaluatorConfig, StartPrioritization};
    use crate::replay::prioritized::PrioritizedConfig;

    /// The entity critic on (2,4) after a first stage on (1,3), promoted early (at 20 %
    /// evaluator success) so that a short run sees both stages.
    fn curriculum_config() -> TrainConfig {
        use crate::config::{CriticKind, CurriculumConfig, CurriculumStage};
        let mut c = small_config();
        c.name = "curriculum".into();
        c.env.objects = 2;
        c.env.locations = 4;
        c.env.encoding = crate::env::Encoding::Entity;
        c.agent.critic = CriticKind::Entity;
        c.agent.entity = Some(crate::config::EntityConfig {
            embed: vec![16, 16],
            head: vec![16],
            ..Default::default()
        });
        c.training.max_episodes = 30;
        c.training.stop_training_criteria = Criterion::None;
        c.training.curriculum = Some(CurriculumConfig {
            stages: vec![CurriculumStage {
                objects: 1,
                locations: 3,
                max_steps: 10,
            }],
            promote_at: 0.2,
        });
        let ev = c.evaluator.as_mut().unwrap();
        ev.evaluation_frequency = 3;
        ev.num_episodes = 20;
        c.validate().unwrap();
        c
    }

    /// A curriculum trains its first stage on the smaller task and its step limit, moves on
    /// after an evaluation at `promote_at` (reported as a promotion; the stage's evaluations are
    /// not the run's), and its run's evaluations are of the env's own task after that.
    #[test]
    fn a_curriculum_moves_to_the_envs_task_after_a_good_evaluation() {
        let config = curriculum_config();
        let (lines, last, _) = records_and_last_state(&config, None);
        let promoted = lines
            .iter()
            .position(|l| l.starts_with("promoted"))
            .expect("promoted");
        assert!(
            lines[promoted].contains("objects: 2, locations: 4, max_steps: 20"),
            "{}",
            lines[promoted]
        );
        assert!(lines[..promoted].iter().any(|l| l.starts_with("stage 0")));
        assert!(
            !lines[..promoted]
                .iter()
                .any(|l| l.starts_with("EvaluationRecord"))
        );
        assert!(
            lines[promoted..]
                .iter()
                .any(|l| l.starts_with("EvaluationRecord"))
        );
        assert_eq!(last.curriculum_stage, 1);
        // An episode of the first stage lasts at most its 10 steps.
        let steps: Vec<u32> = lines[..promoted]
            .iter()
            .filter_map(|l| l.split(" steps: ").nth(1)?.split(',').next()?.parse().ok())
            .collect();
        assert!(
            !steps.is_empty() && steps.iter().all(|&t| t <= 10),
            "{steps:?}"
        );
    }

    fn small_config() -> TrainConfig {
        let mut c = TrainConfig::preset("fast-1obj").unwrap();
        c.training.max_episodes = 30;
        c
    }

    #[test]
    fn the_same_seed_gives_the_same_records() {
        let run = |seed| {
            let mut c = small_config();
            c.seed = seed;
            let mut rows = Vec::new();
            train::<ConfigError>(&c, &StopFlag::new(), |e| {
                if let Event::Episode { record: r, .. } = e {
                    rows.push(EpisodeRecord {
                        wall_seconds: 0.0,
                        ..r.clone()
                    });
                }
                Ok(())
            })
            .unwrap();
            rows
        };
        let a = run(1);
        assert_eq!(format!("{a:?}"), format!("{:?}", run(1)));
        assert_ne!(format!("{a:?}"), format!("{:?}", run(2)));
    }

    #[test]
    fn stops_on_the_criterion_and_reports_evaluations_and_saves() {
        let mut c = small_config();
        c.training.stop_training_criteria = Criterion::EpisodeCount;
        c.training.stop_training_value = 7.0;
        c.training.save_agent_criteria = Criterion::EpisodeCount;
        c.training.save_agent_value = 6.0;
        c.evaluator = Some(EvaluatorConfig {
            evaluation_frequency: 3,
            num_episodes: 2,
            random_seeds: vec![5],
            ..Default::default()
        });
        let (mut episodes, mut evals, mut saves) = (0, Vec::new(), Vec::new());
        let mut boundaries = Vec::new();
        let out = train::<ConfigError>(&c, &StopFlag::new(), |e| {
            match e {
                Event::Episode { .. } => episodes += 1,
                Event::Evaluation { record, .. } => evals.push(record.episode),
                Event::SaveAgent { episode, .. } => saves.push(episode),
                Event::Boundary { state, stopping } => {
                    boundaries.push((state.episodes, stopping.cloned()))
                }
                Event::StageEvaluation { .. } | Event::Promoted(_) => unreachable!("no curriculum"),
            }
            Ok(())
        })
        .unwrap();
        assert_eq!(out.episodes, 7);
        assert_eq!(episodes, 7);
        // One boundary per episode, the last one saying why training stops there.
        assert_eq!(boundaries.len(), 7);
        assert!(
            boundaries[..6]
                .iter()
                .zip(1..)
                .all(|(b, k)| *b == (k, None))
        );
        assert_eq!(boundaries[6], (7, Some(out.stop.clone())));
        assert_eq!(evals, [3, 6]);
        assert_eq!(saves, [6, 7]);
        assert_eq!(
            out.stop,
            StopReason::Criterion {
                criterion: Criterion::EpisodeCount,
                value: 7.0
            }
        );
    }

    /// A learn rate of 1e9 blows the weights up within a few episodes: training stops there,
    /// naming the episode, and keeps the last critic whose weights were all finite.
    #[test]
    fn divergence_stops_training_and_keeps_the_last_finite_agent() {
        let mut c = small_config();
        c.agent.optimizer.learn_rate = 1e9;
        c.training.stop_training_criteria = Criterion::None;
        let mut rows = Vec::new();
        let out = train::<ConfigError>(&c, &StopFlag::new(), |e| {
            if let Event::Episode { record, .. } = e {
                rows.push(record.clone());
            }
            Ok(())
        })
        .unwrap();
        let StopReason::Diverged { episode, .. } = out.stop else {
            panic!("expected divergence, got {:?}", out.stop);
        };
        assert!(episode < c.training.max_episodes, "{episode}");
        assert_eq!(out.episodes, episode - 1);
        assert_eq!(rows.len() as u64, episode - 1);
        assert!(out.agent.params().iter().all(|p| p.is_finite()));
    }

    /// Everything a run tells its observer but wall times, as text, and the last boundary's
    /// state, round-tripped through its file encoding (postcard).
    fn records_and_last_state(
        config: &TrainConfig,
        from: Option<TrainSnapshot<'static>>,
    ) -> (Vec<String>, TrainSnapshot<'static>, Vec<f32>) {
        let (mut lines, mut last) = (Vec::new(), None);
        let mut on = |e: Event<'_>| {
            match e {
                Event::Episode { record, agent } => lines.push(format!(
                    "{:?} {:?}",
                    EpisodeRecord {
                        wall_seconds: 0.0,
                        ..record.clone()
                    },
                    agent
                        .params()
                        .iter()
                        .fold(0u32, |h, p| h.rotate_left(5) ^ p.to_bits())
                )),
                Event::Evaluation { record, .. } => lines.push(format!("{record:?}")),
                Event::SaveAgent { episode, .. } => lines.push(format!("save {episode}")),
                Event::StageEvaluation { record, stage } => {
                    lines.push(format!("stage {stage} {record:?}"))
                }
                Event::Promoted(p) => lines.push(format!("promoted {p:?}")),
                Event::Boundary { state, stopping } => {
                    let bytes = postcard::to_allocvec(state).unwrap();
                    last = Some(postcard::from_bytes::<TrainSnapshot<'static>>(&bytes).unwrap());
                    if let Some(reason) = stopping {
                        lines.push(format!("stop {reason:?}"));
                    }
                }
            }
            Ok::<(), CheckpointError>(())
        };
        let out = match from {
            None => train::<ConfigError>(config, &StopFlag::new(), |e| {
                on(e).map_err(|e| ConfigError::Parse(e.to_string()))
            })
            .unwrap(),
            Some(snapshot) => resume::<anyhow::Error>(config, snapshot, &StopFlag::new(), |e| {
                on(e).map_err(anyhow::Error::from)
            })
            .unwrap(),
        };
        (lines, last.unwrap(), out.agent.params().to_vec())
    }

    /// Training N episodes, taking the state at their end and training on from it to M gives
    /// the records, the state and the agent of training M straight: for a plain memory with
    /// masking (fast-1obj), hindsight replay (lesson-1obj-her: its goal generator, the window
    /// still filling), the bit-flip task (its own environment generator), 3-step returns
    /// (the buffer's discounts), prioritized replay, alone and with hindsight (the
    /// priorities, β's annealing), and start prioritisation (its generator and the regrets of
    /// the refresh before the break).
    #[test]
    fn resuming_from_a_boundary_state_gives_the_straight_run() {
        let mut her = TrainConfig::preset("lesson-1obj-her").unwrap();
        her.training.max_episodes = 24;
        let mut bits = TrainConfig::preset("bit-flip-her").unwrap();
        bits.env.bits = 5;
        bits.training.max_steps_per_episode = 5;
        bits.training.max_episodes = 30;
        bits.evaluator.as_mut().unwrap().evaluation_frequency = 7;
        let mut plain = small_config();
        plain.training.stop_training_criteria = Criterion::None;
        plain.training.save_agent_criteria = Criterion::EpisodeCount;
        plain.training.save_agent_value = 9.0;
        let mut n_step = plain.clone();
        n_step.agent.num_steps_to_look_ahead = 3;
        let mut belief = TrainConfig::preset("doubting-2obj").unwrap();
        belief.training.max_episodes = 10;
        belief.evaluator.as_mut().unwrap().evaluation_frequency = 3;
        belief.evaluator.as_mut().unwrap().num_episodes = 5;
        let per = Some(PrioritizedConfig {
            num_annealing_steps: 500,
            ..PrioritizedConfig::default()
        });
        let mut prioritized = plain.clone();
        prioritized.agent.prioritized_replay = per;
        let mut her_prioritized = her.clone();
        her_prioritized.agent.prioritized_replay = per;
        let mut starts = plain.clone();
        starts.training.start_prioritization = Some(StartPrioritization {
            replay_probability: 0.7,
            refresh_every: 3,
        });
        let curriculum = curriculum_config();
        for (config, n) in [
            (curriculum, 14),
            (plain, 11),
            (her, 9),
            (bits, 13),
            (n_step, 7),
            (belief, 4),
            (prioritized, 12),
            (her_prioritized, 10),
            (starts, 8),
        ] {
            let (straight, straight_state, straight_agent) = records_and_last_state(&config, None);
            let mut first = config.clone();
            first.training.max_episodes = n;
            let (head, state, _) = records_and_last_state(&first, None);
            assert_eq!(state.episodes, n);
            let (tail, resumed_state, resumed_agent) = records_and_last_state(&config, Some(state));
            // The first part's last line is its own stop (max-episodes); the straight run did not stop.
            assert_eq!(head.last().unwrap(), "stop MaxEpisodes");
            let joined: Vec<String> = head[..head.len() - 1]
                .iter()
                .chain(&tail)
                .cloned()
                .collect();
            assert_eq!(joined, straight, "{}", config.name);
            assert_eq!(resumed_agent, straight_agent);
            let timeless = |s: TrainSnapshot<'static>| TrainSnapshot {
                update_time: Duration::ZERO,
                wall: Duration::ZERO,
                ..s
            };
            assert!(timeless(resumed_state) == timeless(straight_state));
        }
    }

    /// Prioritized replay is in the loop: the same config with it draws other mini-batches and
    /// weights their losses, so its records differ from the uniform run's.
    #[test]
    fn prioritized_replay_changes_the_draws() {
        let plain = small_config();
        let mut per = plain.clone();
        per.agent.prioritized_replay = Some(PrioritizedConfig::default());
        let (a, _, _) = records_and_last_state(&plain, None);
        let (b, _, _) = records_and_last_state(&per, None);
        assert_eq!(a.len(), b.len());
        assert_ne!(a, b);
    }

    /// Start prioritisation is in the loop: with ρ = 1 and a refresh after every episode, every
    /// episode after the first starts from a start of regret, so the records differ from the
    /// plain run's from episode 2 on, and the state written at the end carries the regrets.
    #[test]
    fn start_prioritization_replays_starts_of_regret() {
        let plain = small_config();
        let mut starts = plain.clone();
        starts.training.start_prioritization = Some(StartPrioritization {
            replay_probability: 1.0,
            refresh_every: 1,
        });
        let (a, _, _) = records_and_last_state(&plain, None);
        let (b, state, _) = records_and_last_state(&starts, None);
        assert_eq!(a[0], b[0], "the first episode is the reset law's in both");
        assert_ne!(a, b);
        let stored = state.starts.expect("the prioritiser's state");
        assert_eq!(stored.regrets.len(), 12);
        let bad = TrainConfig {
            training: crate::config::TrainingOptions {
                start_prioritization: None,
                ..starts.training.clone()
            },
            ..starts.clone()
        };
        let snapshot = records_and_last_state(&starts, None).1;
        let e = TrainState::restore(&bad, bad.env.pick_place().unwrap(), snapshot)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("start-prioritisation state"), "{e}");
    }

    /// Without noise one episode per start is the exact figure, so the exact evaluator records
    /// what the sampled one does: the same success rates and mean steps, returns equal to
    /// rounding (the exact recursion sums a return from its end), the same episodes. Under push
    /// noise the two differ.
    #[test]
    fn the_exact_evaluator_is_the_sampled_one_in_a_deterministic_world() {
        let mut sampled = small_config();
        let ev = sampled.evaluator.as_mut().unwrap();
        (ev.evaluation_frequency, ev.num_episodes) = (5, 12);
        let mut exact = sampled.clone();
        exact.evaluator.as_mut().unwrap().exact = true;
        let evaluations = |c: &TrainConfig| {
            let (mut evals, mut episodes) = (Vec::new(), Vec::new());
            train::<ConfigError>(c, &StopFlag::new(), |e| {
                match e {
                    Event::Evaluation { record, .. } => evals.push(record.clone()),
                    Event::Episode { record, .. } => episodes.push(record.reward),
                    _ => {}
                }
                Ok(())
            })
            .unwrap();
            (evals, episodes)
        };
        let ((a, ea), (b, eb)) = (evaluations(&sampled), evaluations(&exact));
        assert_eq!(ea, eb);
        assert_eq!(a.len(), b.len());
        assert!(!a.is_empty());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(
                (x.success_rate, x.mean_steps),
                (y.success_rate, y.mean_steps)
            );
            assert!((x.mean_reward - y.mean_reward).abs() < 1e-9, "{x:?} {y:?}");
        }
        let mut noisy = exact.clone();
        noisy.env.noise = "push=0.3".parse().unwrap();
        let mut noisy_sampled = noisy.clone();
        noisy_sampled.evaluator.as_mut().unwrap().exact = false;
        assert_ne!(evaluations(&noisy).0, evaluations(&noisy_sampled).0);
    }

    /// The evaluation threads change nothing a run records: the records, the evaluations,
    /// the training state and the agent of a run with 1, 2 and 3 threads are the same, bit for
    /// bit (fast-2obj's evaluator, 200 starts every 5 episodes).
    #[test]
    fn evaluation_threads_change_nothing_a_run_records() {
        let mut config = TrainConfig::preset("fast-2obj").unwrap();
        config.training.max_episodes = 30;
        let ev = config.evaluator.as_mut().unwrap();
        (ev.evaluation_frequency, ev.num_episodes) = (5, 200);
        let runs: Vec<_> = [1, 2, 3]
            .into_iter()
            .map(|threads| {
                crate::eval::set_threads(threads);
                records_and_last_state(&config, None)
            })
            .collect();
        crate::eval::set_threads(1);
        let timeless = |s: &TrainSnapshot<'static>| TrainSnapshot {
            update_time: Duration::ZERO,
            wall: Duration::ZERO,
            ..s.clone()
        };
        for (lines, state, agent) in &runs[1..] {
            assert_eq!(lines, &runs[0].0);
            assert!(timeless(state) == timeless(&runs[0].1));
            assert_eq!(agent, &runs[0].2);
        }
        assert!(runs[0].0.iter().any(|l| l.starts_with("EvaluationRecord")));
    }

    /// With fully observed noise the belief is certain of every reading, and its encoding is
    /// the state's bit for bit: a belief agent trains exactly as the plain agent does (records,
    /// evaluations and weights), under push noise and without noise.
    #[test]
    fn a_belief_agent_under_fully_observed_noise_is_the_plain_agent() {
        for push in [0.3, 0.0] {
            let mut plain = TrainConfig::preset("pushy-2obj").unwrap();
            plain.env.noise.push = push;
            plain.training.max_episodes = 8;
            plain.evaluator.as_mut().unwrap().evaluation_frequency = 3;
            plain.evaluator.as_mut().unwrap().num_episodes = 20;
            // A belief agent's evaluations are sampled (exact figures need no belief).
            plain.evaluator.as_mut().unwrap().exact = false;
            let mut belief = plain.clone();
            belief.env.belief = true;
            let (a, _, agent_a) = records_and_last_state(&plain, None);
            let (b, _, agent_b) = records_and_last_state(&belief, None);
            assert_eq!(a, b, "push {push}");
            assert_eq!(agent_a, agent_b);
        }
    }

    /// `learning_frequency` k and `gradient_steps` g: updates happen at the env steps whose
    /// count is a multiple of k once the buffer holds a batch, g at a time — the update count
    /// is g · |{t ≤ T : t ≥ batch size, k | t}|, derived by hand for a run of T steps.
    #[test]
    fn learning_frequency_and_gradient_steps_set_the_update_count() {
        for (k, g) in [(1u64, 1usize), (3, 1), (1, 2), (4, 3)] {
            let mut c = small_config();
            c.training.max_episodes = 12;
            c.training.stop_training_criteria = Criterion::None;
            c.evaluator = None;
            c.agent.learning_frequency = k;
            c.agent.gradient_steps = g;
            let batch = c.agent.mini_batch_size as u64;
            let out = train::<ConfigError>(&c, &StopFlag::new(), |_| Ok(())).unwrap();
            // The buffer holds t transitions after step t (a plain memory stores at once).
            let learning_steps = (1..=out.total_steps)
                .filter(|t| *t >= batch && t % k == 0)
                .count() as u64;
            assert!(learning_steps > 0, "the run is long enough to learn");
            assert_eq!(out.updates, g as u64 * learning_steps, "k {k}, g {g}");
        }
    }

    /// A state that does not fit the config is refused with the part named, before training.
    #[test]
    fn a_state_of_another_config_is_refused() {
        let config = small_config();
        let mut short = config.clone();
        short.training.max_episodes = 3;
        let (_, state, _) = records_and_last_state(&short, None);
        let mut wider = config.clone();
        wider.agent.hidden = vec![32, 64];
        let e = resume::<anyhow::Error>(&wider, state.clone(), &StopFlag::new(), |_| Ok(()))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("the online critic has") && e.contains("expected"),
            "{e}"
        );
        let mut bigger = config.clone();
        bigger.agent.experience_buffer_length += 1;
        let e = resume::<anyhow::Error>(&bigger, state.clone(), &StopFlag::new(), |_| Ok(()))
            .unwrap_err()
            .to_string();
        assert!(e.contains("replay buffer of (capacity"), "{e}");
        let mut nan = state.clone();
        nan.online.to_mut()[5] = f32::NAN;
        let e = resume::<anyhow::Error>(&config, nan, &StopFlag::new(), |_| Ok(()))
            .unwrap_err()
            .to_string();
        assert!(e.contains("online parameter 5 is NaN"), "{e}");
        let mut few = config.clone();
        few.training.max_episodes = 2;
        let e = resume::<anyhow::Error>(&few, state, &StopFlag::new(), |_| Ok(()))
            .unwrap_err()
            .to_string();
        assert!(e.contains("beyond the config's max_episodes 2"), "{e}");
    }

    #[test]
    fn the_average_covers_all_episodes_until_the_window_fills() {
        let mut c = small_config();
        c.training.max_episodes = 4;
        c.training.score_averaging_window_length = 2;
        c.evaluator = None;
        c.training.stop_training_criteria = Criterion::None;
        let mut rows = Vec::new();
        train::<ConfigError>(&c, &StopFlag::new(), |e| {
            if let Event::Episode { record: r, .. } = e {
                rows.push(r.clone());
            }
            Ok(())
        })
        .unwrap();
        assert_eq!(rows[0].average_reward, rows[0].reward);
        assert_eq!(
            rows[1].average_reward,
            (rows[0].reward + rows[1].reward) / 2.0
        );
        assert_eq!(
            rows[3].average_reward,
            (rows[2].reward + rows[3].reward) / 2.0
        );
        assert!(
            rows.windows(2)
                .all(|w| w[1].total_steps == w[0].total_steps + w[1].steps as u64)
        );
        assert!(rows.windows(2).all(|w| w[1].epsilon <= w[0].epsilon));
    }
}
