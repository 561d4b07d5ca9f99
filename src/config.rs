//! config: the one TOML file a run is described by, read before the flow starts and written
//! (resolved) into each run's folder. Names follow MATLAB's options (`rlDQNAgentOptions`,
//! `rlOptimizerOptions`, `rlTrainingOptions`, `rlEvaluator`) in snake_case, and every default is
//! MATLAB's where MATLAB has one. `configs/reference.toml` documents every field.

use serde::{Deserialize, Serialize};

use crate::env::{Encoding, RewardKind, Task};
use crate::error::ConfigError;
use crate::learner::dqn::{DqnSettings, Loss, ThresholdMethod};
use crate::replay::hindsight::HindsightConfig;

/// A whole training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Name of the run; its folder is `runs/<name>` unless `--out` says otherwise.
    pub name: String,
    /// The run seed every random stream (env, exploration, replay, init) derives from.
    pub seed: u64,
    /// The task.
    pub env: EnvConfig,
    /// The DQN agent (`rlDQNAgentOptions`).
    pub agent: AgentConfig,
    /// The training loop (`rlTrainingOptions`).
    pub training: TrainingOptions,
    /// Periodic greedy evaluation (`rlEvaluator`); absent: none, as `train` without `Evaluator`.
    pub evaluator: Option<EvaluatorConfig>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            name: "run".into(),
            seed: 0,
            env: EnvConfig::default(),
            agent: AgentConfig::default(),
            training: TrainingOptions::default(),
            evaluator: None,
        }
    }
}

/// Which environment a run trains on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EnvKind {
    /// The lesson's PickPlace task (`objects`, `locations`, `reward`, `encoding`).
    #[default]
    PickPlace,
    /// The HER paper's bit-flipping task (`bits`), to validate hindsight replay.
    BitFlip,
}

/// The task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// `pick-place` or `bit-flip`.
    pub kind: EnvKind,
    /// Bit-flip only: number of bits n (1..=64); episodes last n steps.
    pub bits: u32,
    /// Number of objects N (≥ 1).
    pub objects: usize,
    /// Number of locations M (≥ N + 1).
    pub locations: usize,
    /// `shaped` (the lesson's RewardFunc) or `sparse`.
    pub reward: RewardKind,
    /// Network input: `raw` (the lesson's state vector) or `one-hot`.
    pub encoding: Encoding,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            kind: EnvKind::PickPlace,
            bits: 10,
            objects: 1,
            locations: 3,
            reward: RewardKind::Shaped,
            encoding: Encoding::Raw,
        }
    }
}

/// `rlDQNAgentOptions` and the default critic.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Hidden layer widths of the critic (MATLAB's default critic: two layers of 256).
    pub hidden: Vec<usize>,
    /// `UseDoubleDQN`.
    pub use_double_dqn: bool,
    /// `DiscountFactor` γ.
    pub discount_factor: f64,
    /// `TargetSmoothFactor` τ (1 with `target_update_frequency` K > 1: a hard copy every K).
    pub target_smooth_factor: f64,
    /// `TargetUpdateFrequency`, in learning steps.
    pub target_update_frequency: u64,
    /// `ExperienceBufferLength`.
    pub experience_buffer_length: usize,
    /// `MiniBatchSize`.
    pub mini_batch_size: usize,
    /// Critic loss: `mse` (MATLAB's half mean squared error) or `huber`.
    pub loss: Loss,
    /// Exclude invalid actions from exploration, the greedy argmax and the target's max
    /// (ours; off keeps the lesson's runs faithful).
    pub mask_invalid_actions: bool,
    /// `EpsilonGreedyExploration`.
    pub epsilon_greedy: EpsilonGreedy,
    /// Hindsight experience replay (`rlHindsightReplayMemory`); absent: a plain replay memory.
    pub hindsight: Option<HindsightConfig>,
    /// `CriticOptimizerOptions`.
    pub optimizer: OptimizerOptions,
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            hidden: vec![256, 256],
            use_double_dqn: true,
            discount_factor: 0.99,
            target_smooth_factor: 1e-3,
            target_update_frequency: 1,
            experience_buffer_length: 10_000,
            mini_batch_size: 64,
            loss: Loss::Mse,
            mask_invalid_actions: false,
            epsilon_greedy: EpsilonGreedy::default(),
            hindsight: None,
            optimizer: OptimizerOptions::default(),
        }
    }
}

/// ε-greedy exploration: after every training step, if ε > ε_min then ε ← ε·(1 − decay).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpsilonGreedy {
    /// Initial ε.
    pub epsilon: f64,
    /// Floor of ε.
    pub epsilon_min: f64,
    /// Relative decay per training step.
    pub epsilon_decay: f64,
}

impl Default for EpsilonGreedy {
    fn default() -> Self {
        EpsilonGreedy {
            epsilon: 1.0,
            epsilon_min: 0.01,
            epsilon_decay: 0.005,
        }
    }
}

/// `rlOptimizerOptions` (Adam).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OptimizerOptions {
    /// `LearnRate`.
    pub learn_rate: f64,
    /// `GradientThreshold` (`inf`: no clipping).
    pub gradient_threshold: f64,
    /// `GradientThresholdMethod`: `l2norm` (per tensor) or `global-l2norm`.
    pub gradient_threshold_method: ThresholdMethod,
    /// `L2RegularizationFactor` (on weights; biases have MATLAB's factor 0).
    pub l2_regularization_factor: f64,
    /// Adam's `GradientDecayFactor` β1.
    pub gradient_decay_factor: f64,
    /// Adam's `SquaredGradientDecayFactor` β2.
    pub squared_gradient_decay_factor: f64,
    /// Adam's `Epsilon`.
    pub epsilon: f64,
}

impl Default for OptimizerOptions {
    fn default() -> Self {
        OptimizerOptions {
            learn_rate: 0.01,
            gradient_threshold: f64::INFINITY,
            gradient_threshold_method: ThresholdMethod::L2norm,
            l2_regularization_factor: 1e-4,
            gradient_decay_factor: 0.9,
            squared_gradient_decay_factor: 0.999,
            epsilon: 1e-8,
        }
    }
}

/// When to stop training or save the agent (MATLAB's `StopTrainingCriteria` /
/// `SaveAgentCriteria`), compared with the matching value.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Criterion {
    /// Never.
    None,
    /// Average reward over the window ≥ value.
    #[default]
    AverageReward,
    /// Episode reward ≥ value.
    EpisodeReward,
    /// Average steps per episode over the window ≥ value (MATLAB's direction).
    AverageSteps,
    /// Total environment steps ≥ value.
    GlobalStepCount,
    /// Episodes ≥ value.
    EpisodeCount,
    /// The evaluator's statistic ≥ value (checked after each evaluation).
    EvaluationStatistic,
    /// The evaluator's success rate ≥ value (ours).
    SuccessRate,
}

impl std::fmt::Display for Criterion {
    /// The config's kebab-case name (`success-rate`), as users write it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = serde_json::to_value(self).expect("a unit variant serialises");
        f.write_str(name.as_str().expect("as a string"))
    }
}

/// `rlTrainingOptions`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainingOptions {
    /// `MaxEpisodes`.
    pub max_episodes: u64,
    /// `MaxStepsPerEpisode`: longer episodes are truncated (and still bootstrap).
    pub max_steps_per_episode: u32,
    /// `ScoreAveragingWindowLength`: the average covers all episodes until the window fills.
    pub score_averaging_window_length: usize,
    /// `StopTrainingCriteria`.
    pub stop_training_criteria: Criterion,
    /// `StopTrainingValue`.
    pub stop_training_value: f64,
    /// `SaveAgentCriteria`: save a checkpoint of each episode that meets it.
    pub save_agent_criteria: Criterion,
    /// `SaveAgentValue`.
    pub save_agent_value: f64,
    /// `Verbose`: print MATLAB's line for every episode.
    pub verbose: bool,
}

impl Default for TrainingOptions {
    fn default() -> Self {
        TrainingOptions {
            max_episodes: 500,
            max_steps_per_episode: 500,
            score_averaging_window_length: 5,
            stop_training_criteria: Criterion::AverageReward,
            stop_training_value: 500.0,
            save_agent_criteria: Criterion::None,
            save_agent_value: 500.0,
            verbose: false,
        }
    }
}

/// The evaluator's statistic over its episodes' rewards (`EvaluationStatisticType`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Statistic {
    /// Mean episode reward.
    #[default]
    Mean,
    /// Median episode reward.
    Median,
    /// Smallest episode reward.
    Min,
    /// Largest episode reward.
    Max,
}

/// `rlEvaluator`: greedy episodes every `evaluation_frequency` training episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvaluatorConfig {
    /// `EvaluationFrequency`, in training episodes.
    pub evaluation_frequency: u64,
    /// `NumEpisodes`.
    pub num_episodes: usize,
    /// `RandomSeeds`: evaluation episode i starts from reset seed `random_seeds[i]`, so every
    /// evaluation sees the same starts. One seed s stands for s, s + 1, ….
    pub random_seeds: Vec<u64>,
    /// `EvaluationStatisticType`: `mean`, `median`, `min` or `max` episode reward.
    pub evaluation_statistic_type: Statistic,
}

impl Default for EvaluatorConfig {
    fn default() -> Self {
        EvaluatorConfig {
            evaluation_frequency: 100,
            num_episodes: 10,
            random_seeds: vec![1],
            evaluation_statistic_type: Statistic::Mean,
        }
    }
}

impl EvaluatorConfig {
    /// The reset seed of each evaluation episode.
    pub fn seeds(&self) -> Vec<u64> {
        if self.random_seeds.len() == 1 {
            (0..self.num_episodes as u64)
                .map(|i| self.random_seeds[0].wrapping_add(i))
                .collect()
        } else {
            self.random_seeds.clone()
        }
    }
}

/// Widest hidden layer a config may ask for.
pub const MAX_WIDTH: usize = 16_384;
/// Most weights between hidden layers (about 200 MB of parameters and optimiser state).
pub const MAX_HIDDEN_WEIGHTS: usize = 16_777_216;
/// Largest mini-batch.
pub const MAX_BATCH: usize = 65_536;
/// Largest experience buffer, in transitions.
pub const MAX_BUFFER: usize = 10_000_000;
/// Largest experience buffer, in bytes of stored observations.
pub const MAX_BUFFER_BYTES: usize = 4 << 30;

fn invalid(field: &'static str, value: impl ToString, expected: &str) -> ConfigError {
    ConfigError::Invalid {
        field,
        value: value.to_string(),
        expected: expected.into(),
    }
}

fn check(
    ok: bool,
    field: &'static str,
    value: impl ToString,
    expected: &str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(invalid(field, value, expected))
    }
}

impl TrainConfig {
    /// Reads a TOML config; unknown fields are errors (a typo should not be silently ignored).
    pub fn from_toml(text: &str) -> Result<TrainConfig, ConfigError> {
        let config: TrainConfig =
            toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// The resolved config as TOML (what a run folder's `config.toml` holds).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }

    /// The task this config describes.
    pub fn task(&self) -> Result<Task, ConfigError> {
        Ok(Task::new(self.env.objects, self.env.locations)?)
    }

    /// Checks every field; the error names the field, the value and what was expected.
    pub fn validate(&self) -> Result<(), ConfigError> {
        // TOML integers are i64: larger values could not be written back to config.toml.
        const TOML_MAX: u64 = i64::MAX as u64;
        check(
            self.seed <= TOML_MAX,
            "seed",
            self.seed,
            &format!("0..={TOML_MAX}"),
        )?;
        match self.env.kind {
            EnvKind::PickPlace => {
                self.task()?;
            }
            EnvKind::BitFlip => check(
                (1..=64).contains(&self.env.bits),
                "env.bits",
                self.env.bits,
                "1..=64",
            )?,
        }
        if let Some(h) = &self.agent.hindsight {
            check(
                h.num_goal_samples >= 1,
                "agent.hindsight.num_goal_samples",
                h.num_goal_samples,
                "an integer >= 1",
            )?;
        }
        let a = &self.agent;
        // Bounds that keep a typo from asking for more memory than the machine has.
        check(
            !a.hidden.is_empty() && a.hidden.iter().all(|&w| (1..=MAX_WIDTH).contains(&w)),
            "agent.hidden",
            format!("{:?}", a.hidden),
            &format!("one or more widths between 1 and {MAX_WIDTH}"),
        )?;
        let weights: usize = a.hidden.windows(2).map(|w| w[0] * w[1]).sum();
        check(
            weights <= MAX_HIDDEN_WEIGHTS,
            "agent.hidden",
            format!("{:?} ({weights} weights between hidden layers)", a.hidden),
            &format!("at most {MAX_HIDDEN_WEIGHTS} weights between hidden layers"),
        )?;
        check(
            (0.0..=1.0).contains(&a.discount_factor),
            "agent.discount_factor",
            a.discount_factor,
            "0 <= value <= 1",
        )?;
        check(
            a.target_smooth_factor > 0.0 && a.target_smooth_factor <= 1.0,
            "agent.target_smooth_factor",
            a.target_smooth_factor,
            "0 < value <= 1",
        )?;
        check(
            (1..=TOML_MAX).contains(&a.target_update_frequency),
            "agent.target_update_frequency",
            a.target_update_frequency,
            "an integer >= 1",
        )?;
        check(
            (1..=MAX_BATCH).contains(&a.mini_batch_size),
            "agent.mini_batch_size",
            a.mini_batch_size,
            &format!("an integer between 1 and {MAX_BATCH}"),
        )?;
        check(
            a.experience_buffer_length >= a.mini_batch_size
                && a.experience_buffer_length <= MAX_BUFFER,
            "agent.experience_buffer_length",
            a.experience_buffer_length,
            &format!("at least mini_batch_size and at most {MAX_BUFFER}"),
        )?;
        let obs_len = match self.env.kind {
            EnvKind::PickPlace => self.env.encoding.len(self.task()?),
            EnvKind::BitFlip => 2 * self.env.bits as usize,
        };
        let buffer_bytes = a.experience_buffer_length as u128 * obs_len as u128 * 8;
        check(
            buffer_bytes <= MAX_BUFFER_BYTES as u128,
            "agent.experience_buffer_length",
            format!(
                "{} ({} MiB of observations)",
                a.experience_buffer_length,
                buffer_bytes >> 20
            ),
            &format!(
                "at most {} MiB of observations (s and s', f32)",
                MAX_BUFFER_BYTES >> 20
            ),
        )?;
        let e = &a.epsilon_greedy;
        check(
            (0.0..=1.0).contains(&e.epsilon),
            "agent.epsilon_greedy.epsilon",
            e.epsilon,
            "0 <= value <= 1",
        )?;
        check(
            (0.0..=1.0).contains(&e.epsilon_min),
            "agent.epsilon_greedy.epsilon_min",
            e.epsilon_min,
            "0 <= value <= 1",
        )?;
        check(
            (0.0..1.0).contains(&e.epsilon_decay),
            "agent.epsilon_greedy.epsilon_decay",
            e.epsilon_decay,
            "0 <= value < 1",
        )?;
        let o = &a.optimizer;
        check(
            o.learn_rate > 0.0 && o.learn_rate.is_finite(),
            "agent.optimizer.learn_rate",
            o.learn_rate,
            "a positive number",
        )?;
        check(
            o.gradient_threshold > 0.0,
            "agent.optimizer.gradient_threshold",
            o.gradient_threshold,
            "a positive number or inf",
        )?;
        check(
            o.l2_regularization_factor >= 0.0 && o.l2_regularization_factor.is_finite(),
            "agent.optimizer.l2_regularization_factor",
            o.l2_regularization_factor,
            "a number >= 0",
        )?;
        check(
            (0.0..1.0).contains(&o.gradient_decay_factor),
            "agent.optimizer.gradient_decay_factor",
            o.gradient_decay_factor,
            "0 <= value < 1",
        )?;
        check(
            (0.0..1.0).contains(&o.squared_gradient_decay_factor),
            "agent.optimizer.squared_gradient_decay_factor",
            o.squared_gradient_decay_factor,
            "0 <= value < 1",
        )?;
        check(
            o.epsilon > 0.0 && o.epsilon.is_finite(),
            "agent.optimizer.epsilon",
            o.epsilon,
            "a positive number",
        )?;
        let t = &self.training;
        check(
            (1..=TOML_MAX).contains(&t.max_episodes),
            "training.max_episodes",
            t.max_episodes,
            "an integer >= 1",
        )?;
        check(
            t.max_steps_per_episode >= 1,
            "training.max_steps_per_episode",
            t.max_steps_per_episode,
            "an integer >= 1",
        )?;
        check(
            (1..=10_000_000).contains(&t.score_averaging_window_length),
            "training.score_averaging_window_length",
            t.score_averaging_window_length,
            "1..=10000000",
        )?;
        for (field, v) in [
            ("training.stop_training_value", t.stop_training_value),
            ("training.save_agent_value", t.save_agent_value),
        ] {
            check(!v.is_nan(), field, v, "a number")?;
        }
        let needs_eval =
            |c: Criterion| matches!(c, Criterion::EvaluationStatistic | Criterion::SuccessRate);
        for (field, c) in [
            ("training.stop_training_criteria", t.stop_training_criteria),
            ("training.save_agent_criteria", t.save_agent_criteria),
        ] {
            check(
                !needs_eval(c) || self.evaluator.is_some(),
                field,
                c.to_string(),
                "an [evaluator] section for an evaluation criterion",
            )?;
        }
        if let Some(ev) = &self.evaluator {
            check(
                ev.random_seeds.iter().all(|&s| s <= TOML_MAX),
                "evaluator.random_seeds",
                format!("{:?}", ev.random_seeds),
                &format!("seeds in 0..={TOML_MAX}"),
            )?;
            check(
                (1..=TOML_MAX).contains(&ev.evaluation_frequency),
                "evaluator.evaluation_frequency",
                ev.evaluation_frequency,
                "an integer >= 1",
            )?;
            check(
                (1..=10_000_000).contains(&ev.num_episodes),
                "evaluator.num_episodes",
                ev.num_episodes,
                "1..=10000000",
            )?;
            check(
                ev.random_seeds.len() == 1 || ev.random_seeds.len() == ev.num_episodes,
                "evaluator.random_seeds",
                format!("{} seeds", ev.random_seeds.len()),
                "one seed or num_episodes seeds",
            )?;
        }
        Ok(())
    }

    /// The learner's settings for observations of `obs_len` and `num_actions` actions.
    pub fn dqn_settings(&self, obs_len: usize, num_actions: usize) -> DqnSettings {
        let a = &self.agent;
        let o = &a.optimizer;
        let mut sizes = vec![obs_len];
        sizes.extend(&a.hidden);
        sizes.push(num_actions);
        DqnSettings {
            sizes,
            use_double_dqn: a.use_double_dqn,
            discount_factor: a.discount_factor as f32,
            target_smooth_factor: a.target_smooth_factor as f32,
            target_update_frequency: a.target_update_frequency,
            loss: a.loss,
            learn_rate: o.learn_rate as f32,
            beta1: o.gradient_decay_factor as f32,
            beta2: o.squared_gradient_decay_factor as f32,
            adam_epsilon: o.epsilon as f32,
            l2_regularization_factor: o.l2_regularization_factor as f32,
            gradient_threshold: o.gradient_threshold as f32,
            gradient_threshold_method: o.gradient_threshold_method,
            mask_invalid_actions: a.mask_invalid_actions,
        }
    }

    /// A named preset.
    pub fn preset(name: &str) -> Result<TrainConfig, ConfigError> {
        let config = match name {
            "lesson-1obj-dqn" => lesson_1obj_dqn(),
            "fast-1obj" => fast_1obj(),
            "lesson-1obj-her" => lesson_1obj_her(),
            "lesson-2obj-dqn" => lesson_2obj(false),
            "lesson-2obj-her" => lesson_2obj(true),
            "fast-2obj" => fast_2obj(),
            "bit-flip-dqn" => bit_flip(10, false),
            "bit-flip-her" => bit_flip(10, true),
            _ => {
                return Err(ConfigError::UnknownPreset {
                    name: name.into(),
                    known: PRESETS.join(", "),
                });
            }
        };
        config.validate()?;
        Ok(config)
    }
}

/// Names of the presets, for `--preset` and its error message.
pub const PRESETS: &[&str] = &[
    "lesson-1obj-dqn",
    "lesson-1obj-her",
    "lesson-2obj-dqn",
    "lesson-2obj-her",
    "fast-1obj",
    "fast-2obj",
    "bit-flip-dqn",
    "bit-flip-her",
];

/// The lesson's first experiment exactly: `PickPlaceDiscreteEnv2(1, 3)`, `rlDQNAgent` with its
/// default critic, ε 1 / 0.01 / 1e-4, mini-batch 32, learn rate 5e-4, gradient threshold 10,
/// 100 episodes × 20 steps, window 100, stop on evaluation statistic 1.9, evaluator every 50
/// episodes over 10 episodes with seeds 101..110.
fn lesson_1obj_dqn() -> TrainConfig {
    let mut c = TrainConfig {
        name: "lesson-1obj-dqn".into(),
        ..TrainConfig::default()
    };
    c.agent.epsilon_greedy = EpsilonGreedy {
        epsilon: 1.0,
        epsilon_min: 0.01,
        epsilon_decay: 1e-4,
    };
    c.agent.mini_batch_size = 32;
    c.agent.optimizer.learn_rate = 5e-4;
    c.agent.optimizer.gradient_threshold = 10.0;
    c.training = TrainingOptions {
        max_episodes: 100,
        max_steps_per_episode: 20,
        score_averaging_window_length: 100,
        stop_training_criteria: Criterion::EvaluationStatistic,
        stop_training_value: 1.9,
        ..TrainingOptions::default()
    };
    c.evaluator = Some(lesson_evaluator());
    c
}

/// The lesson's HER run on (1,3): the same options as `lesson-1obj-dqn`, with
/// `rlHindsightReplayMemory(..., bufferLength = 5e4)` (the lesson sets no goal-sampling
/// strategy; ours defaults to `future` with k = 4).
fn lesson_1obj_her() -> TrainConfig {
    let mut c = lesson_1obj_dqn();
    c.name = "lesson-1obj-her".into();
    c.agent.experience_buffer_length = 50_000;
    c.agent.hindsight = Some(HindsightConfig::default());
    c
}

/// The lesson's two-object run exactly: `PickPlaceDiscreteEnv2(2, 6)`, ε 1 / 0.005 / 8e-4,
/// mini-batch 32, learn rate 5e-4, gradient threshold ∞, 3,000 episodes × 45 steps, window
/// 100, stop on evaluation statistic 1.9, evaluator every 50 episodes over 10 (seeds 101..110),
/// HER buffer 50,000 — or, without `hindsight`, the same with a plain buffer of 50,000 (the
/// "DQN alone" side of the lesson's claim).
fn lesson_2obj(hindsight: bool) -> TrainConfig {
    let mut c = TrainConfig {
        name: if hindsight {
            "lesson-2obj-her"
        } else {
            "lesson-2obj-dqn"
        }
        .into(),
        ..TrainConfig::default()
    };
    c.env.objects = 2;
    c.env.locations = 6;
    c.agent.epsilon_greedy = EpsilonGreedy {
        epsilon: 1.0,
        epsilon_min: 0.005,
        epsilon_decay: 8e-4,
    };
    c.agent.mini_batch_size = 32;
    c.agent.optimizer.learn_rate = 5e-4;
    c.agent.optimizer.gradient_threshold = f64::INFINITY;
    c.agent.experience_buffer_length = 50_000;
    c.agent.hindsight = hindsight.then(HindsightConfig::default);
    c.training = TrainingOptions {
        max_episodes: 3000,
        max_steps_per_episode: 45,
        score_averaging_window_length: 100,
        stop_training_criteria: Criterion::EvaluationStatistic,
        stop_training_value: 1.9,
        ..TrainingOptions::default()
    };
    c.evaluator = Some(lesson_evaluator());
    c
}

/// Our recommended settings for (2,6): one-hot input, masking, a 128-128 critic, the shaped
/// reward with a plain memory (with the shaped reward HER measured slightly worse here; it is
/// the sparse reward that needs it — see the README), γ 0.8, Huber loss, learn rate 1e-3,
/// τ 0.01, ε decay 5e-4 to 0.02, up to 12,000 episodes of 30 steps, stopping once greedy
/// evaluation solves all of 1,000 starts (seeds 101..1100; every 25 episodes).
fn fast_2obj() -> TrainConfig {
    let mut c = TrainConfig {
        name: "fast-2obj".into(),
        ..TrainConfig::default()
    };
    c.env.objects = 2;
    c.env.locations = 6;
    c.env.encoding = Encoding::OneHot;
    c.agent.hidden = vec![128, 128];
    c.agent.discount_factor = 0.8;
    c.agent.loss = Loss::Huber;
    c.agent.mini_batch_size = 64;
    c.agent.mask_invalid_actions = true;
    c.agent.target_smooth_factor = 1e-2;
    c.agent.experience_buffer_length = 50_000;
    c.agent.epsilon_greedy = EpsilonGreedy {
        epsilon: 1.0,
        epsilon_min: 0.02,
        epsilon_decay: 5e-4,
    };
    c.agent.optimizer.learn_rate = 1e-3;
    c.training = TrainingOptions {
        max_episodes: 12_000,
        max_steps_per_episode: 30,
        score_averaging_window_length: 50,
        stop_training_criteria: Criterion::SuccessRate,
        stop_training_value: 1.0,
        ..TrainingOptions::default()
    };
    c.evaluator = Some(EvaluatorConfig {
        evaluation_frequency: 25,
        num_episodes: 1000,
        random_seeds: vec![101],
        evaluation_statistic_type: Statistic::Mean,
    });
    c
}

/// The HER paper's bit-flipping experiment (§4.1) on `bits` bits, with or without hindsight
/// (`future`, k = 4): a critic with one hidden layer of 256, Adam 1e-3, γ 0.98, τ 0.05,
/// constant ε 0.2 as the paper, mini-batch 128, episodes of `bits` steps, 100 · `bits`
/// episodes, greedy evaluation on 100 starts every 100 episodes.
pub fn bit_flip(bits: u32, hindsight: bool) -> TrainConfig {
    let mut c = TrainConfig {
        name: format!("bit-flip-{}-{bits}", if hindsight { "her" } else { "dqn" }),
        ..TrainConfig::default()
    };
    c.env.kind = EnvKind::BitFlip;
    c.env.bits = bits;
    c.agent.hidden = vec![256];
    c.agent.discount_factor = 0.98;
    c.agent.target_smooth_factor = 0.05;
    c.agent.mini_batch_size = 128;
    c.agent.experience_buffer_length = 100_000;
    c.agent.epsilon_greedy = EpsilonGreedy {
        epsilon: 0.2,
        epsilon_min: 0.2,
        epsilon_decay: 0.0,
    };
    c.agent.optimizer.learn_rate = 1e-3;
    c.agent.hindsight = hindsight.then(HindsightConfig::default);
    c.training = TrainingOptions {
        max_episodes: 100 * bits as u64,
        max_steps_per_episode: bits,
        score_averaging_window_length: 100,
        stop_training_criteria: Criterion::None,
        ..TrainingOptions::default()
    };
    c.evaluator = Some(EvaluatorConfig {
        evaluation_frequency: 100,
        num_episodes: 100,
        random_seeds: vec![101],
        evaluation_statistic_type: Statistic::Mean,
    });
    c
}

/// `rlEvaluator(EvaluationFrequency=50, NumEpisodes=10, RandomSeeds=101:110)`.
pub fn lesson_evaluator() -> EvaluatorConfig {
    EvaluatorConfig {
        evaluation_frequency: 50,
        num_episodes: 10,
        random_seeds: (101..=110).collect(),
        evaluation_statistic_type: Statistic::Mean,
    }
}

/// Our recommended settings for (1,3): a smaller one-hot critic, masking, faster ε decay, and
/// a stop once the lesson's evaluation starts are all solved. See the README for its figures.
fn fast_1obj() -> TrainConfig {
    let mut c = TrainConfig {
        name: "fast-1obj".into(),
        ..TrainConfig::default()
    };
    c.env.encoding = Encoding::OneHot;
    c.agent.hidden = vec![64, 64];
    c.agent.mini_batch_size = 32;
    c.agent.mask_invalid_actions = true;
    c.agent.target_smooth_factor = 1e-2;
    c.agent.epsilon_greedy = EpsilonGreedy {
        epsilon: 1.0,
        epsilon_min: 0.01,
        epsilon_decay: 2e-3,
    };
    c.agent.optimizer.learn_rate = 1e-3;
    c.training = TrainingOptions {
        max_episodes: 300,
        max_steps_per_episode: 20,
        score_averaging_window_length: 20,
        stop_training_criteria: Criterion::SuccessRate,
        stop_training_value: 1.0,
        ..TrainingOptions::default()
    };
    c.evaluator = Some(EvaluatorConfig {
        evaluation_frequency: 10,
        num_episodes: 30,
        random_seeds: vec![101],
        evaluation_statistic_type: Statistic::Mean,
    });
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_matlabs() {
        let c = TrainConfig::default();
        assert_eq!(c.agent.hidden, [256, 256]);
        assert_eq!(c.agent.discount_factor, 0.99);
        assert_eq!(c.agent.target_smooth_factor, 1e-3);
        assert_eq!(c.agent.experience_buffer_length, 10_000);
        assert_eq!(c.agent.mini_batch_size, 64);
        assert_eq!(c.agent.epsilon_greedy.epsilon_decay, 0.005);
        assert_eq!(c.agent.optimizer.learn_rate, 0.01);
        assert_eq!(c.agent.optimizer.l2_regularization_factor, 1e-4);
        assert!(c.agent.optimizer.gradient_threshold.is_infinite());
        assert_eq!(c.training.max_episodes, 500);
        assert_eq!(c.training.score_averaging_window_length, 5);
    }

    #[test]
    fn presets_validate_and_round_trip_through_toml() {
        for name in PRESETS {
            let c = TrainConfig::preset(name).unwrap();
            assert_eq!(TrainConfig::from_toml(&c.to_toml()).unwrap(), c, "{name}");
        }
    }

    #[test]
    fn the_reference_file_documents_exactly_the_defaults() {
        let text = include_str!("../configs/reference.toml");
        let expected = TrainConfig {
            evaluator: Some(EvaluatorConfig::default()),
            ..TrainConfig::default()
        };
        assert_eq!(TrainConfig::from_toml(text).unwrap(), expected);
    }

    #[test]
    fn bad_configs_name_the_field_and_value() {
        let err = |text: &str| TrainConfig::from_toml(text).unwrap_err().to_string();
        assert!(err("[env]\nobjects = 2\nlocations = 2").contains("number of locations"));
        assert!(err("[agent]\ndiscount_factor = 1.5").contains("agent.discount_factor = 1.5"));
        assert!(err("[agent]\nhiden = [3]").contains("unknown field `hiden`"));
        assert!(err("[agent]\nhidden = [100000, 100000]").contains("agent.hidden = [100000"));
        assert!(err("[agent]\nhidden = [10000, 10000]").contains("100000000 weights"));
        assert!(
            err("[agent]\nexperience_buffer_length = 1000000000000").contains("at most 10000000")
        );
        assert!(err("[agent.optimizer]\nlearn_rate = nan").contains("learn_rate = NaN"));
        assert!(
            err("seed = 1\n[training]\nstop_training_value = nan")
                .contains("stop_training_value = NaN")
        );
        assert!(err("[env]\nobjects = 8\nlocations = 250\nencoding = \"one-hot\"\n[agent]\nexperience_buffer_length = 10000000").contains("MiB of observations"));
        assert!(
            err("[evaluator]\nnum_episodes = 10000000000000").contains("evaluator.num_episodes")
        );
        assert!(err("[agent]\nloss = \"l1\"").contains("unknown variant `l1`"));
        assert!(
            err("[training]\nstop_training_criteria = \"success-rate\"")
                .contains("an [evaluator] section")
        );
        assert!(
            err("[evaluator]\nnum_episodes = 3\nrandom_seeds = [1, 2]")
                .contains("evaluator.random_seeds = 2 seeds")
        );
        assert!(matches!(
            TrainConfig::preset("nope"),
            Err(ConfigError::UnknownPreset { .. })
        ));
    }

    #[test]
    fn one_seed_stands_for_a_run_of_seeds() {
        let ev = EvaluatorConfig {
            num_episodes: 3,
            random_seeds: vec![7],
            ..EvaluatorConfig::default()
        };
        assert_eq!(ev.seeds(), [7, 8, 9]);
        assert_eq!(lesson_evaluator().seeds(), (101..=110).collect::<Vec<_>>());
    }
}
