//! train: the training half of the train/eval stage — MATLAB's `train(agent, env, trainOpts,
//! Evaluator=evaluator)`. It wires env, replay and learner together and reports every episode,
//! evaluation and save to an observer; it writes no files itself (the run folder does).

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rand::{Rng as _, RngCore as _};
use serde::{Deserialize, Serialize};

use crate::config::{Criterion, EnvKind, TrainConfig};
use crate::env::{BitFlip, Env, GoalEnv, TimeLimit};
use crate::error::ConfigError;
use crate::eval::{EvalSummary, evaluate};
use crate::learner::dqn::Dqn;
use crate::learner::qnet::Mlp;
use crate::policy::{Greedy, greedy_index, random_index};
use crate::replay::hindsight::{Memory, StateTransition};
use crate::replay::{Batch, ReplayBuffer};
use crate::seed::{self, Stream};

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
        agent: &'a Mlp,
    },
    /// An evaluation ended.
    Evaluation {
        /// Its figures.
        record: &'a EvaluationRecord,
        /// The online critic it evaluated.
        agent: &'a Mlp,
    },
    /// `save_agent_criteria` was met after `episode`: save this critic.
    SaveAgent {
        /// The episode that met the criterion.
        episode: u64,
        /// The online critic.
        agent: &'a Mlp,
    },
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

/// The result of a training run.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// The trained online critic.
    pub agent: Mlp,
    /// Episodes run.
    pub episodes: u64,
    /// Environment steps.
    pub total_steps: u64,
    /// Gradient updates.
    pub updates: u64,
    /// Why it stopped.
    pub stop: StopReason,
    /// The last evaluation, if any.
    pub last_evaluation: Option<EvaluationRecord>,
    /// Wall time of the whole run.
    pub wall: Duration,
    /// Time inside `Dqn::update`.
    pub update_time: Duration,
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
    match config.env.kind {
        EnvKind::PickPlace => {
            let env = config.env.pick_place()?;
            train_env(config, env, stop, on)
        }
        EnvKind::BitFlip => {
            let env = BitFlip::new(config.env.bits).expect("validated bit count");
            train_env(config, env, stop, on)
        }
    }
}

/// The training loop, for any goal environment.
pub fn train_env<E: GoalEnv + Clone, Err>(
    config: &TrainConfig,
    env: E,
    stop_flag: &StopFlag,
    mut on: impl FnMut(Event<'_>) -> Result<(), Err>,
) -> Result<TrainOutcome, Err> {
    let (agent, opts) = (&config.agent, &config.training);
    let (mask, batch_size) = (agent.mask_invalid_actions, agent.mini_batch_size);
    let (obs_len, n) = (env.obs_len(), env.num_actions());
    // `evaluate` enforces the step limit itself.
    let mut eval_env = env.clone();
    let mut env = TimeLimit::new(env, opts.max_steps_per_episode);
    let mut dqn = Dqn::new(
        config.dqn_settings(obs_len, n),
        batch_size,
        &mut seed::stream(config.seed, Stream::Init),
    );
    let replay = ReplayBuffer::new(agent.experience_buffer_length, obs_len, n, mask);
    let mut memory = Memory::new(
        replay,
        agent.hindsight,
        seed::stream(config.seed, Stream::Hindsight),
        obs_len,
        n,
        mask,
    )
    .with_n_step(agent.num_steps_to_look_ahead, agent.discount_factor);
    let (mut explore, mut sampler) = (
        seed::stream(config.seed, Stream::Explore),
        seed::stream(config.seed, Stream::Replay),
    );
    let first_start = seed::stream(config.seed, Stream::Env).next_u64();
    let (mut obs, mut valid, mut q) = (vec![0.0f32; obs_len], vec![true; n], vec![0.0f32; n]);
    let mut batch = Batch::default();
    let mut epsilon = agent.epsilon_greedy.epsilon;
    let mut window: VecDeque<(f64, u32)> = VecDeque::new();
    let (mut total_steps, mut update_time, started) = (0u64, Duration::ZERO, Instant::now());
    let (mut last_evaluation, mut stop, mut episodes) = (None, StopReason::MaxEpisodes, 0);

    // The critic at the end of the last episode whose weights were all finite: what a run that
    // diverges keeps. A copy per episode, into a buffer allocated once.
    let mut last_finite = dqn.online.clone();
    'episodes: for episode in 1..=opts.max_episodes {
        let mut state = env.reset((episode == 1).then_some(first_start));
        let (mut reward, mut steps, mut loss_sum, mut losses) = (0.0f64, 0u32, 0.0f32, 0u32);
        let mut q0 = None;
        let success = loop {
            if mask {
                env.valid_actions(&state, &mut valid);
            }
            let valid_only = mask.then_some(&valid[..]);
            let exploring = explore.random::<f64>() < epsilon;
            // The critic runs only when its answer is used: the greedy action, or Q0.
            if !exploring || q0.is_none() {
                env.encode(&state, &mut obs);
                dqn.q_values(&obs, &mut q);
                q0.get_or_insert(q[greedy_index(&q, valid_only)]);
            }
            let action = if exploring {
                random_index(&mut explore, n, valid_only)
            } else {
                greedy_index(&q, valid_only)
            };
            let step = env.step(action);
            let t = StateTransition {
                state,
                action,
                next: step.state,
                reward: step.reward,
                terminated: step.terminated,
            };
            memory.record(&env.env, t);
            if memory.replay.len() >= batch_size {
                memory.replay.sample(batch_size, &mut sampler, &mut batch);
                let t = Instant::now();
                let loss = dqn.update(&batch).loss;
                update_time += t.elapsed();
                if !loss.is_finite() {
                    stop = StopReason::Diverged {
                        episode,
                        step: steps + 1,
                        detail: format!("the loss is {loss}"),
                    };
                    break 'episodes;
                }
                loss_sum += loss;
                losses += 1;
            }
            if epsilon > agent.epsilon_greedy.epsilon_min {
                epsilon *= 1.0 - agent.epsilon_greedy.epsilon_decay;
            }
            (reward, steps, total_steps, state) =
                (reward + step.reward, steps + 1, total_steps + 1, step.state);
            if step.terminated || step.truncated {
                break step.terminated;
            }
        };
        memory.end_episode(&env.env);
        if let Some(i) = dqn.online.params.iter().position(|p| !p.is_finite()) {
            stop = StopReason::Diverged {
                episode,
                step: 0,
                detail: format!("weight {i} is {}", dqn.online.params[i]),
            };
            break;
        }
        last_finite.params.copy_from_slice(&dqn.online.params);
        episodes = episode;
        if window.len() == opts.score_averaging_window_length {
            window.pop_front();
        }
        window.push_back((reward, steps));
        let w = window.len() as f64;
        let record = EpisodeRecord {
            episode,
            reward,
            steps,
            success,
            total_steps,
            q0: q0.unwrap_or(f32::NAN),
            epsilon,
            average_reward: window.iter().map(|e| e.0).sum::<f64>() / w,
            average_steps: window.iter().map(|e| e.1 as f64).sum::<f64>() / w,
            mean_loss: if losses > 0 {
                loss_sum / losses as f32
            } else {
                f32::NAN
            },
            wall_seconds: started.elapsed().as_secs_f64(),
        };
        on(Event::Episode {
            record: &record,
            agent: &dqn.online,
        })?;

        let mut evaluated = None;
        if let Some(ev) = config
            .evaluator
            .as_ref()
            .filter(|ev| episode % ev.evaluation_frequency == 0)
        {
            let mut greedy = Greedy::new(&dqn.online, mask);
            let summary = evaluate(
                &mut eval_env,
                &mut greedy,
                &ev.seeds(),
                opts.max_steps_per_episode,
            );
            let statistic = summary.statistic(ev.evaluation_statistic_type);
            let rec = evaluation_record(episode, total_steps, &summary, statistic);
            on(Event::Evaluation {
                record: &rec,
                agent: &dqn.online,
            })?;
            evaluated = Some(rec.clone());
            last_evaluation = Some(rec);
        }
        if let Some(value) = criterion_value(opts.save_agent_criteria, &record, evaluated.as_ref())
            && value >= opts.save_agent_value
        {
            on(Event::SaveAgent {
                episode,
                agent: &dqn.online,
            })?;
        }
        if let Some(value) =
            criterion_value(opts.stop_training_criteria, &record, evaluated.as_ref())
            && value >= opts.stop_training_value
        {
            stop = StopReason::Criterion {
                criterion: opts.stop_training_criteria,
                value,
            };
            break;
        }
        if stop_flag.is_requested() && episode < opts.max_episodes {
            stop = StopReason::Interrupted;
            break;
        }
    }
    let agent = match stop {
        StopReason::Diverged { .. } => last_finite,
        _ => dqn.online,
    };
    Ok(TrainOutcome {
        episodes,
        total_steps,
        stop,
        last_evaluation,
        update_time,
        updates: dqn.updates,
        wall: started.elapsed(),
        agent,
    })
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
    use crate::config::EvaluatorConfig;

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
        let out = train::<ConfigError>(&c, &StopFlag::new(), |e| {
            match e {
                Event::Episode { .. } => episodes += 1,
                Event::Evaluation { record, .. } => evals.push(record.episode),
                Event::SaveAgent { episode, .. } => saves.push(episode),
            }
            Ok(())
        })
        .unwrap();
        assert_eq!(out.episodes, 7);
        assert_eq!(episodes, 7);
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
        assert!(out.agent.params.iter().all(|p| p.is_finite()));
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
