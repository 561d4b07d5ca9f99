//! config: the one TOML file a run is described by, read before the flow starts and written
//! (resolved) into each run's folder. Names follow MATLAB's options (`rlDQNAgentOptions`,
//! `rlOptimizerOptions`, `rlTrainingOptions`, `rlEvaluator`) in snake_case, and every default is
//! MATLAB's where MATLAB has one. `configs/reference.toml` documents every field.

use serde::{Deserialize, Serialize};

use crate::env::belief::{BeliefEnv, MAX_BELIEF_LOCATIONS, MAX_BELIEF_SUPPORT, prior_support};
use crate::env::policy::AgentView;
use crate::env::{BitFlip, Encoding, Noise, PickPlace, RewardKind, Task};
use crate::error::ConfigError;
use crate::learner::critic::CriticSpec;
use crate::learner::dqn::{DqnSettings, Loss, ThresholdMethod};
use crate::learner::entity::{EntitySizes, Pooling};
use crate::replay::hindsight::HindsightConfig;
use crate::replay::prioritized::PrioritizedConfig;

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
    /// PickPlace only: the uncertain world (`[env.noise]`: grasp failures, slips, noisy moves,
    /// pushes, noisy sensors); absent or all zero is the lesson's deterministic task, and a
    /// resolved config leaves it out.
    #[serde(skip_serializing_if = "Noise::is_zero")]
    pub noise: Noise,
    /// PickPlace only, ours: the agent observes its exact belief — the posterior over the true
    /// state given every reading and action of the episode, from the sensor model — as the
    /// expected encoding (`one-hot`, `one-hot-sorted` or `relational`), instead of the last
    /// reading alone ([`crate::env::belief`]). With fully observed noise it is the plain
    /// agent. Not combined with hindsight; at most 16 locations and 100,000 placements in the
    /// prior. A resolved config leaves it out when off.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub belief: bool,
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
            noise: Noise::default(),
            belief: false,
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
    /// `NumStepsToLookAhead` n: n-step returns, each stored transition summing n discounted
    /// rewards and bootstrapping from the state n steps later with γⁿ (fewer where the episode
    /// ends first). 1 (MATLAB's default): one-step transitions. Not combined with hindsight.
    pub num_steps_to_look_ahead: usize,
    /// Ours (SB3's `train_freq`): learn after every k-th environment step (1: every step, as
    /// MATLAB does).
    pub learning_frequency: u64,
    /// Ours (SB3's `gradient_steps`): mini-batch updates each time the agent learns (1, as
    /// MATLAB does).
    pub gradient_steps: usize,
    /// `ExperienceBufferLength`.
    pub experience_buffer_length: usize,
    /// `MiniBatchSize`.
    pub mini_batch_size: usize,
    /// Critic loss: `mse` (MATLAB's half mean squared error) or `huber`.
    pub loss: Loss,
    /// Exclude invalid actions from exploration, the greedy argmax and the target's max
    /// (ours; off keeps the lesson's runs faithful).
    pub mask_invalid_actions: bool,
    /// Ours: with masking, keep one action that changes nothing — the move to the arm's own
    /// location — so that the agent can wait (under push noise the optimum waits for a push
    /// that does its work). Without masking every action is open anyway.
    pub mask_keeps_wait: bool,
    /// Ours: a time-aware agent (Pardo et al., "Time Limits in Reinforcement Learning", 2018;
    /// SB3-contrib's `TimeFeatureWrapper`): its observation gains the fraction of the episode's
    /// steps still left, (T − t)/T with T = `training.max_steps_per_episode`, and the step that
    /// reaches T ends the episode for its targets (no bootstrap past T): it learns the
    /// finite-horizon optimum, where an agent without it bootstraps at T and learns the
    /// stationary one.
    pub time_aware: bool,
    /// Ours: potential-based reward shaping (Ng, Harada & Russell, 1999), k ≥ 0: the agent
    /// learns from r + γ·Φ(s') − Φ(s) with Φ(s) = −k × the objects not on their targets (bits
    /// that differ, for bit flip), Φ = 0 where the episode ends for its targets. Its optimal
    /// policy is that of the reward alone — a sparse reward keeps its optimum and gains the
    /// shaped reward's dense signal. 0 (the default): none. Returns and records stay the
    /// environment's rewards.
    pub potential_shaping: f64,
    /// `EpsilonGreedyExploration`.
    pub epsilon_greedy: EpsilonGreedy,
    /// Hindsight experience replay (`rlHindsightReplayMemory`); absent: a plain replay memory.
    pub hindsight: Option<HindsightConfig>,
    /// Prioritized replay (`rlPrioritizedReplayMemory`; with hindsight,
    /// `rlHindsightPrioritizedReplayMemory`); absent: uniform draws.
    pub prioritized_replay: Option<PrioritizedConfig>,
    /// `CriticOptimizerOptions`.
    pub optimizer: OptimizerOptions,
    /// Ours: the critic's architecture. `"mlp"` (the default): MATLAB's default critic, an
    /// MLP of `hidden` over the encoded observation. `"entity"`: the object-centric critic
    /// (`[agent.entity]`), one small network shared by every location whose parameters do not
    /// depend on N or M; it needs `env.encoding = "entity"`.
    #[serde(skip_serializing_if = "CriticKind::is_mlp")]
    pub critic: CriticKind,
    /// Ours: the entity critic's widths (`agent.critic = "entity"`; absent: the defaults).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub entity: Option<EntityConfig>,
}

/// `agent.critic`: which network the agent's Q-values come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CriticKind {
    /// An MLP over the encoded observation (`agent.hidden`).
    #[default]
    Mlp,
    /// The object-centric critic over the entity encoding (`[agent.entity]`).
    Entity,
}

impl CriticKind {
    /// Whether it is the default MLP (configs leave it out then).
    pub fn is_mlp(&self) -> bool {
        *self == CriticKind::Mlp
    }
}

/// `[agent.entity]`: the widths of the object-centric critic (`learner::entity`). Location k's
/// features x_k go through φ (`embed`, every layer ReLU), the embeddings are pooled into a
/// context g, Q(move to k) = ψ([φ(x_k); g]) and [Q(pick), Q(place)] = ρ([φ(x_arm); g]), ψ and
/// ρ with hidden layers `head`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EntityConfig {
    /// φ's output widths; the last is the embedding width H.
    pub embed: Vec<usize>,
    /// The hidden widths of ψ and of ρ.
    pub head: Vec<usize>,
    /// `"mean-and-sum"` (g = [mean; sum/8] of the embeddings: the heads see counts, such as the
    /// misplaced objects, that do not shrink as M grows) or `"mean"`.
    pub pooling: Pooling,
}

impl Default for EntityConfig {
    fn default() -> Self {
        EntityConfig {
            embed: vec![64, 64],
            head: vec![64],
            pooling: Pooling::MeanAndSum,
        }
    }
}

impl EntityConfig {
    /// The critic's widths.
    pub fn sizes(&self) -> EntitySizes {
        EntitySizes {
            embed: self.embed.clone(),
            head: self.head.clone(),
            pooling: self.pooling,
        }
    }
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            hidden: vec![256, 256],
            use_double_dqn: true,
            discount_factor: 0.99,
            target_smooth_factor: 1e-3,
            target_update_frequency: 1,
            num_steps_to_look_ahead: 1,
            learning_frequency: 1,
            gradient_steps: 1,
            experience_buffer_length: 10_000,
            mini_batch_size: 64,
            loss: Loss::Mse,
            mask_invalid_actions: false,
            mask_keeps_wait: false,
            time_aware: false,
            potential_shaping: 0.0,
            epsilon_greedy: EpsilonGreedy::default(),
            hindsight: None,
            prioritized_replay: None,
            optimizer: OptimizerOptions::default(),
            critic: CriticKind::Mlp,
            entity: None,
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
    /// Ours: start prioritisation by exact regret; absent: every start is a fresh draw of the
    /// reset law.
    pub start_prioritization: Option<StartPrioritization>,
    /// Ours: a curriculum over the number of objects (issue 20 §3): training moves through
    /// these smaller tasks before the env's own; absent: the env's task throughout.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub curriculum: Option<CurriculumConfig>,
}

/// `[training.curriculum]`: one run, one parameter set, that trains on `stages` in order and
/// then on the env's own task (`env.objects`, `env.locations`, `training.max_steps_per_episode`)
/// as its last stage. It moves to the next stage after an evaluation (the evaluator's starts on
/// the current stage's task, its own step limit) whose success rate is at least `promote_at`;
/// the stop criterion counts at the last stage only. The replay memory keeps every stage's
/// transitions, padded to the env's locations. It needs the entity critic (whose parameters do
/// not depend on N or M), action masking and an evaluator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CurriculumConfig {
    /// The stages before the env's own task, smallest first: each a task (`objects`,
    /// `locations` at most the env's) with its step limit.
    pub stages: Vec<CurriculumStage>,
    /// The evaluator success rate that moves training to the next stage, in (0, 1].
    pub promote_at: f64,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        CurriculumConfig {
            stages: Vec::new(),
            promote_at: 0.99,
        }
    }
}

/// One stage of a curriculum.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurriculumStage {
    /// N.
    pub objects: usize,
    /// M.
    pub locations: usize,
    /// The stage's step limit T.
    pub max_steps: u32,
}

/// Ours: start prioritisation by exact regret (Prioritized Level Replay, Jiang et al. 2021,
/// with the regret computed exactly instead of estimated). Every `refresh_every` episodes the
/// greedy agent is evaluated exactly from every start of the reset law, and each start's regret
/// is its objective's optimal value minus the agent's (expected discounted return of the agent's
/// own reward and discount within the step limit, over its action set; at least 0). An episode
/// then starts, with probability `replay_probability`, from a start drawn in proportion to its
/// regret, and otherwise from a fresh draw of the reset law (always before the first refresh,
/// or when no start has regret). The lesson's task only, fully observed noise, and a task whose
/// starts and tables fit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StartPrioritization {
    /// Probability that an episode replays a prioritised start, 0 to 1 (PLR's ρ).
    pub replay_probability: f64,
    /// Episodes between two exact evaluations of the regrets, at least 1.
    pub refresh_every: u64,
}

impl Default for StartPrioritization {
    fn default() -> Self {
        StartPrioritization {
            replay_probability: 0.5,
            refresh_every: 500,
        }
    }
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
            start_prioritization: None,
            curriculum: None,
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

impl Statistic {
    /// This statistic of `returns` (NaN when empty). The median of an even count is the mean of
    /// the middle two, as MATLAB's `median`.
    pub fn of(self, returns: &[f64]) -> f64 {
        let mut sorted = returns.to_vec();
        sorted.sort_by(f64::total_cmp);
        let k = sorted.len();
        match self {
            _ if k == 0 => f64::NAN,
            Statistic::Mean => returns.iter().sum::<f64>() / k as f64,
            Statistic::Median if k % 2 == 1 => sorted[k / 2],
            Statistic::Median => 0.5 * (sorted[k / 2 - 1] + sorted[k / 2]),
            Statistic::Min => sorted[0],
            Statistic::Max => sorted[k - 1],
        }
    }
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
    /// Ours: evaluate exactly — each start's success probability, expected steps and expected
    /// return over every state reachable from it, no sampling (the lesson's task, fully
    /// observed noise, tables that fit). The stop criterion and the best agent then read exact
    /// figures. Off: one sampled episode per start, as MATLAB's evaluator.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub exact: bool,
}

impl Default for EvaluatorConfig {
    fn default() -> Self {
        EvaluatorConfig {
            evaluation_frequency: 100,
            num_episodes: 10,
            random_seeds: vec![1],
            evaluation_statistic_type: Statistic::Mean,
            exact: false,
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
/// Most hidden layers.
pub const MAX_LAYERS: usize = 16;
/// The most stages a curriculum lists before the env's own task.
pub const MAX_CURRICULUM_STAGES: usize = 16;
/// The widest layer of the entity critic (`agent.entity`): its φ runs over every distinct
/// location of a batch, so it stays far below an MLP's width.
pub const MAX_ENTITY_WIDTH: usize = 1024;
/// Most weights between hidden layers (about 200 MB of parameters and optimiser state).
pub const MAX_HIDDEN_WEIGHTS: usize = 16_777_216;
/// Largest mini-batch.
pub const MAX_BATCH: usize = 65_536;
/// Most environment steps between learning (`agent.learning_frequency`).
pub const MAX_LEARNING_FREQUENCY: u64 = 1_000_000;
/// Most updates each time the agent learns (`agent.gradient_steps`).
pub const MAX_GRADIENT_STEPS: usize = 64;
/// Most steps of an n-step return (`agent.num_steps_to_look_ahead`).
pub const MAX_LOOK_AHEAD: usize = 64;
/// Largest k of `agent.potential_shaping` (the lesson's shaped reward costs 2 per misplaced
/// object).
pub const MAX_POTENTIAL_SHAPING: f64 = 1000.0;
/// Largest experience buffer, in transitions.
pub const MAX_BUFFER: usize = 10_000_000;
/// Largest experience buffer, in bytes of stored observations.
pub const MAX_BUFFER_BYTES: usize = 4 << 30;
/// Most starts a reset law may have for start prioritisation (every one is evaluated exactly at
/// each refresh): (2,6) has 2,520.
pub const MAX_PRIORITIZED_STARTS: usize = 50_000;

/// Most hindsight goals per transition.
pub const MAX_GOAL_SAMPLES: usize = 256;
/// Most training episodes.
pub const MAX_EPISODES: u64 = 1_000_000_000;
/// Longest episode, in steps (training, evaluation and checkpoints alike).
pub const MAX_STEPS: u32 = 1_000_000;
/// Longest averaging window, in episodes.
pub const MAX_WINDOW: usize = 1_000_000;
/// Most evaluation episodes.
pub const MAX_EVAL_EPISODES: usize = 1_000_000;
/// Largest integer TOML can hold (an i64): seeds and counts must be written back to
/// `config.toml`.
const TOML_MAX: u64 = i64::MAX as u64;
/// Longest run name.
const MAX_NAME: usize = 100;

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

/// The range check every bounded field goes through: `lo <= value <= hi`.
fn in_range<T: PartialOrd + std::fmt::Display>(
    field: &'static str,
    value: T,
    lo: T,
    hi: T,
) -> Result<(), ConfigError> {
    let expected = format!("{lo}..={hi}");
    check(lo <= value && value <= hi, field, value, &expected)
}

/// A float the learner uses as f32: finite and a normal f32 (so it neither rounds to 0 nor to
/// infinity), or exactly 0 where `zero_ok` (0 means "off"), inside `lo..=hi`.
fn f32_param(
    field: &'static str,
    value: f64,
    zero_ok: bool,
    lo: f64,
    hi: f64,
) -> Result<(), ConfigError> {
    let as_f32 = value as f32;
    let ok = (zero_ok && value == 0.0)
        || (value.is_finite() && as_f32.is_normal() && lo <= value && value <= hi);
    let zero = if zero_ok { "0, or " } else { "" };
    check(
        ok,
        field,
        value,
        &format!(
            "{zero}a number in {lo}..={hi} that is a normal f32 (magnitude at least {:e})",
            f32::MIN_POSITIVE
        ),
    )
}

/// A belief agent's task and encoding: an encoding with position slots to hold marginals, and
/// a prior small enough to enumerate.
fn check_belief(task: Task, encoding: Encoding) -> Result<(), ConfigError> {
    check(
        !matches!(encoding, Encoding::Raw | Encoding::Entity),
        "env.encoding",
        encoding.name(),
        "\"one-hot\", \"one-hot-sorted\" or \"relational\" with env.belief (a belief is \
         encoded as each object's probabilities over the positions)",
    )?;
    check(
        task.locations() <= MAX_BELIEF_LOCATIONS,
        "env.locations",
        task.locations(),
        &format!("at most {MAX_BELIEF_LOCATIONS} with env.belief"),
    )?;
    let support = prior_support(task);
    check(
        support <= MAX_BELIEF_SUPPORT as u64,
        "env.objects",
        task.objects(),
        &format!(
            "a task whose belief prior enumerates at most {MAX_BELIEF_SUPPORT} placements with \
             env.belief ({} objects on {} locations have {support})",
            task.objects(),
            task.locations()
        ),
    )
}

impl EnvConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        match self.kind {
            EnvKind::PickPlace => {
                let task = Task::new(self.objects, self.locations)?;
                self.noise.validate(task)?;
                if self.belief {
                    check_belief(task, self.encoding)?;
                }
            }
            EnvKind::BitFlip => {
                in_range("env.bits", self.bits, 1, 64)?;
                check(
                    self.noise.is_zero(),
                    "env.noise",
                    &self.noise,
                    "no noise: the bit-flip task has none",
                )?;
                check(
                    !self.belief,
                    "env.belief",
                    self.belief,
                    "false: the bit-flip task has no sensor to doubt",
                )?;
            }
        }
        Ok(())
    }

    /// The PickPlace environment this config describes, with its noise.
    pub fn pick_place(&self) -> Result<PickPlace, ConfigError> {
        let task = Task::new(self.objects, self.locations)?;
        Ok(PickPlace::with_noise(
            task,
            self.reward,
            self.encoding,
            self.noise.clone(),
        )?)
    }

    /// The environment this config describes, of its kind (a belief agent's: the belief MDP).
    pub fn build(&self) -> Result<TaskEnv, ConfigError> {
        Ok(match self.kind {
            EnvKind::PickPlace if self.belief => {
                TaskEnv::Belief(Box::new(BeliefEnv::new(self.pick_place()?)))
            }
            EnvKind::PickPlace => TaskEnv::PickPlace(self.pick_place()?),
            EnvKind::BitFlip => TaskEnv::BitFlip(BitFlip::new(self.bits).ok_or_else(|| {
                ConfigError::Parse(format!(
                    "env.bits = {} is invalid: expected 1 to 64",
                    self.bits
                ))
            })?),
        })
    }

    /// Length of the network input for this task and encoding.
    pub fn obs_len(&self) -> Result<usize, ConfigError> {
        Ok(match self.kind {
            EnvKind::PickPlace => self.encoding.len(Task::new(self.objects, self.locations)?),
            EnvKind::BitFlip => 2 * self.bits as usize,
        })
    }

    /// Number of actions of this task (the critic's outputs): M + 2 for PickPlace, one per bit
    /// for bit-flip.
    pub fn num_actions(&self) -> Result<usize, ConfigError> {
        Ok(match self.kind {
            EnvKind::PickPlace => Task::new(self.objects, self.locations)?.num_actions(),
            EnvKind::BitFlip => self.bits as usize,
        })
    }
}

/// An environment of any kind a config can name ([`EnvConfig::build`]): what runs, trains and
/// evaluates on "the config's environment" matches on this once, through [`with_env!`](crate::with_env).
#[derive(Clone, Debug)]
pub enum TaskEnv {
    /// The lesson's task.
    PickPlace(PickPlace),
    /// The HER paper's bit-flipping task.
    BitFlip(BitFlip),
    /// The lesson's task seen through the exact belief filter (`env.belief`).
    Belief(Box<BeliefEnv>),
}

/// Runs `$body` with `$env` bound to the environment inside a [`TaskEnv`], whatever its kind
/// (each arm is compiled for its own environment type).
#[macro_export]
macro_rules! with_env {
    ($task_env:expr, |$env:ident| $body:expr) => {
        match $task_env {
            $crate::config::TaskEnv::PickPlace($env) => $body,
            $crate::config::TaskEnv::BitFlip($env) => $body,
            $crate::config::TaskEnv::Belief(boxed) => {
                let $env = *boxed;
                $body
            }
        }
    };
    ($task_env:expr, |mut $env:ident| $body:expr) => {
        match $task_env {
            $crate::config::TaskEnv::PickPlace(mut $env) => $body,
            $crate::config::TaskEnv::BitFlip(mut $env) => $body,
            $crate::config::TaskEnv::Belief(boxed) => {
                let mut $env = *boxed;
                $body
            }
        }
    };
}

impl AgentConfig {
    fn validate(&self, obs_len: usize) -> Result<(), ConfigError> {
        self.check_hidden()?;
        self.check_entity()?;
        in_range("agent.discount_factor", self.discount_factor, 0.0, 1.0)?;
        in_range(
            "agent.potential_shaping",
            self.potential_shaping,
            0.0,
            MAX_POTENTIAL_SHAPING,
        )?;
        f32_param(
            "agent.target_smooth_factor",
            self.target_smooth_factor,
            false,
            0.0,
            1.0,
        )?;
        in_range(
            "agent.target_update_frequency",
            self.target_update_frequency,
            1,
            TOML_MAX,
        )?;
        in_range(
            "agent.num_steps_to_look_ahead",
            self.num_steps_to_look_ahead,
            1,
            MAX_LOOK_AHEAD,
        )?;
        check(
            self.num_steps_to_look_ahead == 1 || self.hindsight.is_none(),
            "agent.num_steps_to_look_ahead",
            self.num_steps_to_look_ahead,
            "1 with [agent.hindsight] (n-step returns are not combined with relabelling)",
        )?;
        in_range(
            "agent.learning_frequency",
            self.learning_frequency,
            1,
            MAX_LEARNING_FREQUENCY,
        )?;
        in_range(
            "agent.gradient_steps",
            self.gradient_steps,
            1,
            MAX_GRADIENT_STEPS,
        )?;
        in_range("agent.mini_batch_size", self.mini_batch_size, 1, MAX_BATCH)?;
        self.check_buffer(obs_len)?;
        if let Some(h) = &self.hindsight {
            in_range(
                "agent.hindsight.num_goal_samples",
                h.num_goal_samples,
                1,
                MAX_GOAL_SAMPLES,
            )?;
        }
        if let Some(p) = &self.prioritized_replay {
            in_range(
                "agent.prioritized_replay.priority_exponent",
                p.priority_exponent,
                0.0,
                1.0,
            )?;
            in_range(
                "agent.prioritized_replay.initial_importance_sampling_exponent",
                p.initial_importance_sampling_exponent,
                0.0,
                1.0,
            )?;
            in_range(
                "agent.prioritized_replay.num_annealing_steps",
                p.num_annealing_steps,
                1,
                TOML_MAX,
            )?;
        }
        let e = &self.epsilon_greedy;
        in_range("agent.epsilon_greedy.epsilon", e.epsilon, 0.0, 1.0)?;
        in_range("agent.epsilon_greedy.epsilon_min", e.epsilon_min, 0.0, 1.0)?;
        check(
            (0.0..1.0).contains(&e.epsilon_decay),
            "agent.epsilon_greedy.epsilon_decay",
            e.epsilon_decay,
            "0 <= value < 1",
        )?;
        self.optimizer.validate()
    }

    /// Bounds that keep a typo from asking for more memory than the machine has: the critic's
    /// widths and weights.
    /// The critic of this agent for observations of `obs_len` and `num_actions` actions.
    pub fn critic_spec(&self, obs_len: usize, num_actions: usize) -> CriticSpec {
        match self.critic {
            CriticKind::Mlp => {
                let mut sizes = vec![obs_len];
                sizes.extend(&self.hidden);
                sizes.push(num_actions);
                CriticSpec::Mlp(sizes)
            }
            CriticKind::Entity => CriticSpec::Entity {
                sizes: self.entity.clone().unwrap_or_default().sizes(),
                locations: num_actions.saturating_sub(2),
            },
        }
    }

    /// `[agent.entity]`'s widths, bounded as `hidden`'s are; the table only with the entity
    /// critic.
    fn check_entity(&self) -> Result<(), ConfigError> {
        let Some(e) = &self.entity else {
            return Ok(());
        };
        check(
            self.critic == CriticKind::Entity,
            "agent.entity",
            "set",
            "absent unless agent.critic = \"entity\"",
        )?;
        for (field, widths, min) in [
            ("agent.entity.embed", &e.embed, 1),
            ("agent.entity.head", &e.head, 0),
        ] {
            check(
                (min..=MAX_LAYERS).contains(&widths.len())
                    && widths.iter().all(|&w| (1..=MAX_ENTITY_WIDTH).contains(&w)),
                field,
                format!("{widths:?}"),
                &format!("{min} to {MAX_LAYERS} widths, each between 1 and {MAX_ENTITY_WIDTH}"),
            )?;
        }
        Ok(())
    }

    fn check_hidden(&self) -> Result<(), ConfigError> {
        check(
            (1..=MAX_LAYERS).contains(&self.hidden.len())
                && self.hidden.iter().all(|&w| (1..=MAX_WIDTH).contains(&w)),
            "agent.hidden",
            format!("{:?}", self.hidden),
            &format!("1 to {MAX_LAYERS} widths, each between 1 and {MAX_WIDTH}"),
        )?;
        let weights: usize = self.hidden.windows(2).map(|w| w[0] * w[1]).sum();
        check(
            weights <= MAX_HIDDEN_WEIGHTS,
            "agent.hidden",
            format!(
                "{:?} ({weights} weights between hidden layers)",
                self.hidden
            ),
            &format!("at most {MAX_HIDDEN_WEIGHTS} weights between hidden layers"),
        )
    }

    /// The replay memory's length and bytes, bounded as the critic's size is.
    fn check_buffer(&self, obs_len: usize) -> Result<(), ConfigError> {
        check(
            self.experience_buffer_length >= self.mini_batch_size
                && self.experience_buffer_length <= MAX_BUFFER,
            "agent.experience_buffer_length",
            self.experience_buffer_length,
            &format!("at least mini_batch_size and at most {MAX_BUFFER}"),
        )?;
        let buffer_bytes = self.experience_buffer_length as u128 * obs_len as u128 * 8;
        check(
            buffer_bytes <= MAX_BUFFER_BYTES as u128,
            "agent.experience_buffer_length",
            format!(
                "{} ({} MiB of observations)",
                self.experience_buffer_length,
                buffer_bytes >> 20
            ),
            &format!(
                "at most {} MiB of observations (s and s', f32)",
                MAX_BUFFER_BYTES >> 20
            ),
        )?;
        Ok(())
    }
}

impl OptimizerOptions {
    fn validate(&self) -> Result<(), ConfigError> {
        f32_param(
            "agent.optimizer.learn_rate",
            self.learn_rate,
            false,
            0.0,
            f32::MAX as f64,
        )?;
        if self.gradient_threshold != f64::INFINITY {
            f32_param(
                "agent.optimizer.gradient_threshold",
                self.gradient_threshold,
                false,
                0.0,
                f32::MAX as f64,
            )
            .map_err(|_| {
                invalid(
                    "agent.optimizer.gradient_threshold",
                    self.gradient_threshold,
                    "inf (no clipping) or a positive number that is a normal f32",
                )
            })?;
        }
        f32_param(
            "agent.optimizer.l2_regularization_factor",
            self.l2_regularization_factor,
            true,
            0.0,
            1e6,
        )?;
        for (field, v) in [
            (
                "agent.optimizer.gradient_decay_factor",
                self.gradient_decay_factor,
            ),
            (
                "agent.optimizer.squared_gradient_decay_factor",
                self.squared_gradient_decay_factor,
            ),
        ] {
            check((0.0..1.0).contains(&v), field, v, "0 <= value < 1")?;
        }
        f32_param("agent.optimizer.epsilon", self.epsilon, false, 0.0, 1.0)
    }
}

impl TrainingOptions {
    fn validate(&self) -> Result<(), ConfigError> {
        in_range("training.max_episodes", self.max_episodes, 1, MAX_EPISODES)?;
        in_range(
            "training.max_steps_per_episode",
            self.max_steps_per_episode,
            1,
            MAX_STEPS,
        )?;
        in_range(
            "training.score_averaging_window_length",
            self.score_averaging_window_length,
            1,
            MAX_WINDOW,
        )?;
        for (field, v) in [
            ("training.stop_training_value", self.stop_training_value),
            ("training.save_agent_value", self.save_agent_value),
        ] {
            check(!v.is_nan(), field, v, "a number")?;
        }
        Ok(())
    }
}

impl EvaluatorConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        check(
            self.random_seeds.iter().all(|&s| s <= TOML_MAX),
            "evaluator.random_seeds",
            format!("{:?}", self.random_seeds),
            &format!("seeds in 0..={TOML_MAX}"),
        )?;
        in_range(
            "evaluator.evaluation_frequency",
            self.evaluation_frequency,
            1,
            TOML_MAX,
        )?;
        in_range(
            "evaluator.num_episodes",
            self.num_episodes,
            1,
            MAX_EVAL_EPISODES,
        )?;
        check(
            self.random_seeds.len() == 1 || self.random_seeds.len() == self.num_episodes,
            "evaluator.random_seeds",
            format!("{} seeds", self.random_seeds.len()),
            "one seed or num_episodes seeds",
        )
    }
}

/// Whether `name` can name a run folder: a plain file name, never a path.
fn check_name(name: &str) -> Result<(), ConfigError> {
    let plain = !name.is_empty()
        && name.len() <= MAX_NAME
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '+'));
    check(
        plain,
        "name",
        format!("{name:?}"),
        &format!(
            "a plain name of 1 to {MAX_NAME} letters, digits, '-', '_', '.' or '+', not starting \
             with '.' (it names the run folder runs/<name>)"
        ),
    )
}

impl TrainConfig {
    /// Reads a TOML config; unknown fields are errors (a typo should not be silently ignored).
    pub fn from_toml(text: &str) -> Result<TrainConfig, ConfigError> {
        let config: TrainConfig =
            toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// A config from a TOML table (a config file's structure: what Python's nested dicts
    /// give), validated; a field that does not parse is an error naming it.
    pub fn from_table(table: toml::Table) -> Result<TrainConfig, ConfigError> {
        use serde::Deserialize as _;
        let config = TrainConfig::deserialize(toml::Value::Table(table)).map_err(|e| {
            let e = e.to_string().trim().replace('\n', " ");
            ConfigError::Parse(format!("cannot parse the config: {e}"))
        })?;
        config.validate()?;
        Ok(config)
    }

    /// This config with the dotted-key `overrides` applied ([`TrainConfig::with_overrides`]),
    /// then the run seed and the episode count when given; validated. What `pickplace train
    /// --seed --episodes`, `experiment … --set` and Python's `resolve_config` all resolve with.
    pub fn resolved(
        &self,
        overrides: &[(String, String)],
        seed: Option<u64>,
        episodes: Option<u64>,
    ) -> Result<TrainConfig, ConfigError> {
        let mut config = if overrides.is_empty() {
            self.clone()
        } else {
            self.with_overrides(overrides)?
        };
        if let Some(seed) = seed {
            config.seed = seed;
        }
        if let Some(episodes) = episodes {
            config.training.max_episodes = episodes;
        }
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

    /// How its agent sees the environment: its mask (with the wait action when kept) and, when
    /// time-aware, its step limit.
    pub fn agent_view(&self) -> AgentView {
        let agent = &self.agent;
        AgentView {
            mask_invalid: agent.mask_invalid_actions,
            keep_wait: agent.mask_keeps_wait,
            time_limit: agent
                .time_aware
                .then_some(self.training.max_steps_per_episode),
        }
    }

    /// The critic's layer widths: the observation length (with a time-aware agent's time
    /// feature), the hidden widths, the actions.
    pub fn critic_sizes(&self) -> Result<Vec<usize>, ConfigError> {
        Ok(self.critic_spec()?.summary())
    }

    /// The critic the agent of this config has: its kind and widths for the env's
    /// observations and actions.
    pub fn critic_spec(&self) -> Result<CriticSpec, ConfigError> {
        let obs_len = self.env.obs_len()? + self.agent.time_aware as usize;
        Ok(self.agent.critic_spec(obs_len, self.env.num_actions()?))
    }

    /// A curriculum's stages fit the env (its last stage) and its learner: the entity critic,
    /// masking and an evaluator to promote by; no exact figures during training (they are of
    /// one task).
    fn check_curriculum(&self, c: &CurriculumConfig) -> Result<(), ConfigError> {
        let field = "training.curriculum";
        check(
            self.agent.critic == CriticKind::Entity,
            field,
            "set",
            "absent unless agent.critic = \"entity\" (one parameter set for every size)",
        )?;
        check(
            self.agent.mask_invalid_actions,
            "agent.mask_invalid_actions",
            false,
            "true with [training.curriculum] (a smaller stage has no moves past its locations)",
        )?;
        check(
            self.evaluator.is_some(),
            field,
            "set",
            "absent without an [evaluator] (stages are promoted by its success rate)",
        )?;
        check(
            self.evaluator.as_ref().is_none_or(|e| !e.exact)
                && self.training.start_prioritization.is_none(),
            field,
            "set",
            "absent with evaluator.exact or [training.start_prioritization] (exact figures are \
             of one task)",
        )?;
        check(!self.env.belief, field, "set", "absent with env.belief")?;
        check(
            (1..=MAX_CURRICULUM_STAGES).contains(&c.stages.len()),
            "training.curriculum.stages",
            c.stages.len(),
            &format!("1 to {MAX_CURRICULUM_STAGES} stages before the env's own task"),
        )?;
        check(
            c.promote_at > 0.0 && c.promote_at <= 1.0,
            "training.curriculum.promote_at",
            c.promote_at,
            "a success rate in (0, 1]",
        )?;
        for (k, st) in c.stages.iter().enumerate() {
            let task = Task::new(st.objects, st.locations)
                .map_err(|e| ConfigError::Parse(format!("training.curriculum.stages[{k}]: {e}")))?;
            check(
                st.locations <= self.env.locations,
                "training.curriculum.stages",
                format!("stage {k} with {} locations", st.locations),
                &format!(
                    "stages of at most env.locations = {} locations",
                    self.env.locations
                ),
            )?;
            in_range(
                "training.curriculum.stages.max_steps",
                st.max_steps,
                1,
                MAX_STEPS,
            )?;
            self.env
                .noise
                .validate(task)
                .map_err(|e| ConfigError::Parse(format!("training.curriculum.stages[{k}]: {e}")))?;
        }
        Ok(())
    }

    /// The curriculum environment of `c`: its stages, then the env's own task.
    pub fn curriculum_env(
        &self,
        c: &CurriculumConfig,
    ) -> Result<crate::env::curriculum::Curriculum, ConfigError> {
        use crate::env::curriculum::{Curriculum, Stage};
        let mut stages = Vec::with_capacity(c.stages.len() + 1);
        for st in &c.stages {
            let env = EnvConfig {
                objects: st.objects,
                locations: st.locations,
                ..self.env.clone()
            };
            stages.push(Stage {
                env: env.pick_place()?,
                max_steps: st.max_steps,
            });
        }
        stages.push(Stage {
            env: self.env.pick_place()?,
            max_steps: self.training.max_steps_per_episode,
        });
        Ok(Curriculum::new(stages))
    }

    /// The entity critic's needs: the pick-place task observed through the entity encoding, no
    /// time feature (its rows are the locations' facts alone).
    fn check_critic(&self) -> Result<(), ConfigError> {
        if self.agent.critic != CriticKind::Entity {
            return Ok(());
        }
        check(
            self.env.kind == EnvKind::PickPlace,
            "agent.critic",
            "entity",
            "\"mlp\" on the bit-flip task (the entity critic reads PickPlace's locations)",
        )?;
        check(
            self.env.encoding == Encoding::Entity,
            "env.encoding",
            self.env.encoding.name(),
            "\"entity\" with agent.critic = \"entity\"",
        )?;
        check(
            !self.agent.time_aware,
            "agent.time_aware",
            true,
            "false with agent.critic = \"entity\" (its rows hold the locations' facts alone)",
        )
    }

    /// Checks every field; the error names the field, the value and what was expected. An
    /// accepted config runs in bounded memory and every loop of a run has a bounded count.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_name(&self.name)?;
        in_range("seed", self.seed, 0, TOML_MAX)?;
        self.env.validate()?;
        self.agent.validate(self.env.obs_len()?)?;
        check(
            !self.env.belief || self.agent.hindsight.is_none(),
            "env.belief",
            true,
            "false with [agent.hindsight] (a relabelled belief would need the posterior under \
             another goal)",
        )?;
        self.check_critic()?;
        self.training.validate()?;
        if let Some(c) = &self.training.curriculum {
            self.check_curriculum(c)?;
        }
        if let Some(sp) = &self.training.start_prioritization {
            self.check_start_prioritization(sp)?;
        }
        if let Some(ev) = &self.evaluator {
            ev.validate()?;
            if ev.exact {
                self.check_exact_figures("evaluator.exact")?;
            }
        }
        let needs_eval =
            |c: Criterion| matches!(c, Criterion::EvaluationStatistic | Criterion::SuccessRate);
        for (field, c) in [
            (
                "training.stop_training_criteria",
                self.training.stop_training_criteria,
            ),
            (
                "training.save_agent_criteria",
                self.training.save_agent_criteria,
            ),
        ] {
            check(
                !needs_eval(c) || self.evaluator.is_some(),
                field,
                c,
                "an [evaluator] section for an evaluation criterion",
            )?;
        }
        Ok(())
    }

    /// Start prioritisation needs the lesson's task, fully observed (the regrets are exact
    /// figures on the true state), and a reset law of at most [`MAX_PRIORITIZED_STARTS`] starts.
    fn check_start_prioritization(&self, sp: &StartPrioritization) -> Result<(), ConfigError> {
        let field = "training.start_prioritization";
        in_range(
            "training.start_prioritization.replay_probability",
            sp.replay_probability,
            0.0,
            1.0,
        )?;
        in_range(
            "training.start_prioritization.refresh_every",
            sp.refresh_every,
            1,
            MAX_EPISODES,
        )?;
        self.check_exact_figures(field)?;
        let task = self.task()?;
        check(
            task.starts(MAX_PRIORITIZED_STARTS).is_some(),
            field,
            "set",
            &format!(
                "a task whose reset law has at most {MAX_PRIORITIZED_STARTS} starts, not {} \
                 objects on {} locations",
                task.objects(),
                task.locations()
            ),
        )
    }

    /// Exact figures during training (`field` asks for them) need the lesson's task, without a
    /// belief and fully observed.
    fn check_exact_figures(&self, field: &'static str) -> Result<(), ConfigError> {
        check(
            self.env.kind == EnvKind::PickPlace && !self.env.belief,
            field,
            "set",
            "unset here: exact figures need the lesson's task without env.belief",
        )?;
        check(
            !self.env.noise.has_sensor(),
            field,
            "set",
            "unset under sensor noise (exact figures are of a fully observed world)",
        )
    }

    /// The learner's settings for observations of `obs_len` and `num_actions` actions (the
    /// entity critic reads `num_actions − 2` locations).
    pub fn dqn_settings(&self, obs_len: usize, num_actions: usize) -> DqnSettings {
        let a = &self.agent;
        let o = &a.optimizer;
        DqnSettings {
            critic: self.agent.critic_spec(obs_len, num_actions),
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

    /// A named preset (the TOML files of `configs/presets/`, embedded in the binary), named
    /// after itself.
    pub fn preset(name: &str) -> Result<TrainConfig, ConfigError> {
        let text = preset_text(name)?;
        let mut config: TrainConfig =
            toml::from_str(text).map_err(|e| ConfigError::Parse(format!("preset {name}: {e}")))?;
        config.name = name.into();
        config.validate()?;
        Ok(config)
    }
}

impl TrainConfig {
    /// This config with dotted-key overrides applied, e.g. `("agent.optimizer.learn_rate",
    /// "5e-4")` or `("evaluator.num_episodes", "500")`: each value is read as a TOML value
    /// (a bare word that is not one is taken as a string), set at its key (tables created as
    /// needed), and the result read and validated as a config file is — so an unknown key or a
    /// bad value is refused with the usual message.
    pub fn with_overrides(
        &self,
        overrides: &[(String, String)],
    ) -> Result<TrainConfig, ConfigError> {
        let mut root = toml::Table::try_from(self).expect("a config always serialises");
        for (key, text) in overrides {
            // One value on one line: a newline would smuggle further keys past the override
            // (`5⏎seed = 77`), which TOML would read and this would silently drop.
            if let Some(c) = key.chars().chain(text.chars()).find(|c| c.is_control()) {
                return Err(ConfigError::Parse(format!(
                    "override {key:?} = {text:?}: contains the control character {c:?}; \
                     expected one value on one line"
                )));
            }
            let value = toml::from_str::<toml::Table>(&format!("v = {text}"))
                .ok()
                .filter(|t| t.len() == 1)
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(text.clone()));
            let parts: Vec<&str> = key.split('.').collect();
            if parts.iter().any(|p| p.is_empty()) {
                return Err(ConfigError::Parse(format!(
                    "override {key:?}: expected a dotted key such as agent.optimizer.learn_rate"
                )));
            }
            let (last, path) = parts.split_last().expect("split gives one part at least");
            let mut table = &mut root;
            for part in path {
                let entry = table
                    .entry(part.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                table = entry.as_table_mut().ok_or_else(|| {
                    ConfigError::Parse(format!("override {key:?}: {part} is not a table"))
                })?;
            }
            table.insert(last.to_string(), value);
        }
        let text = toml::to_string(&root).expect("a TOML table always serialises");
        TrainConfig::from_toml(&text).map_err(|e| match e {
            ConfigError::Parse(msg) => ConfigError::Parse(format!("overrides: {msg}")),
            other => other,
        })
    }
}

/// The HER paper's bit-flipping experiment (§4.1) on `bits` bits, with or without hindsight:
/// the preset `bit-flip-her` or `bit-flip-dqn` (10 bits) with env.bits = n, episodes of n steps
/// and 100 · n episodes, named `bit-flip-<her|dqn>-<n>`.
pub fn bit_flip(bits: u32, hindsight: bool) -> Result<TrainConfig, ConfigError> {
    let tag = if hindsight { "her" } else { "dqn" };
    let mut c = TrainConfig::preset(&format!("bit-flip-{tag}"))?;
    c.name = format!("bit-flip-{tag}-{bits}");
    c.env.bits = bits;
    c.training.max_steps_per_episode = bits;
    c.training.max_episodes = 100 * bits as u64;
    c.validate()?;
    Ok(c)
}

/// The presets, by name: TOML files under `configs/presets/`, embedded in the binary. A preset's
/// name is its file's name and appears nowhere else.
macro_rules! presets {
    ($($name:literal),* $(,)?) => {
        &[$(($name, include_str!(concat!("../configs/presets/", $name, ".toml")))),*]
    };
}

/// Every preset: (name, TOML text).
pub const PRESET_FILES: &[(&str, &str)] = presets!(
    "lesson-1obj-dqn",
    "lesson-1obj-her",
    "lesson-2obj-dqn",
    "lesson-2obj-her",
    "fast-1obj",
    "fast-2obj",
    "fast-3obj",
    "fast-4obj",
    "fast-5obj",
    "bit-flip-dqn",
    "bit-flip-her",
    "noisy-1obj",
    "noisy-2obj",
    "noisy-sensor-2obj",
    "risky-2obj",
    "pushy-2obj",
    "doubting-2obj",
    "curriculum-8obj",
);

/// The TOML text of preset `name`.
pub fn preset_text(name: &str) -> Result<&'static str, ConfigError> {
    PRESET_FILES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
        .ok_or_else(|| ConfigError::UnknownPreset {
            name: name.into(),
            known: preset_names().join(", "),
        })
}

/// The names of the presets, in the table's order.
pub fn preset_names() -> Vec<&'static str> {
    PRESET_FILES.iter().map(|(n, _)| *n).collect()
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
    fn overrides_set_dotted_keys_and_are_validated() {
        let base = TrainConfig::preset("fast-2obj").unwrap();
        let set = |pairs: &[(&str, &str)]| {
            let pairs: Vec<(String, String)> = pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect();
            base.with_overrides(&pairs)
        };
        let c = set(&[
            ("agent.optimizer.learn_rate", "5e-4"),
            ("seed", "7"),
            ("env.reward", "sparse"),
            ("agent.hidden", "[32, 32]"),
        ])
        .unwrap();
        assert_eq!(c.agent.optimizer.learn_rate, 5e-4);
        assert_eq!((c.seed, c.env.reward), (7, RewardKind::Sparse));
        assert_eq!(c.agent.hidden, [32, 32]);
        assert_eq!(set(&[]).unwrap(), base);
        let err = |pairs: &[(&str, &str)]| set(pairs).unwrap_err().to_string();
        assert!(err(&[("agent.learn_rat", "1")]).contains("learn_rat"));
        assert!(err(&[("agent.optimizer.learn_rate", "-1")]).contains("learn_rate"));
        assert!(err(&[("agent..x", "1")]).contains("dotted key"));
        assert!(err(&[("seed.x", "1")]).contains("seed is not a table"));
        // A newline would smuggle a second key past the override: refused, naming the value.
        let e = err(&[("training.max_episodes", "5\nseed = 77")]);
        assert!(
            e.contains("control character '\\n'") && e.contains("seed = 77"),
            "{e}"
        );
        assert!(err(&[("name", "a\rb")]).contains("control character"));
        // A value that reads as more than one TOML key is taken as the string it is.
        let c = set(&[("name", "x; y = 1")]).unwrap_err().to_string();
        assert!(c.contains("name"), "{c}");
    }

    #[test]
    fn presets_validate_and_round_trip_through_toml() {
        for name in preset_names() {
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
    fn the_entity_critic_is_checked_against_its_encoding_and_widths() {
        let err = |text: &str| TrainConfig::from_toml(text).unwrap_err().to_string();
        let env = "[env]\nobjects = 2\nlocations = 5\n";
        assert!(err(&format!("{env}[agent]\ncritic = \"entity\"")).contains(
            "env.encoding = raw is invalid: expected \"entity\" with agent.critic = \"entity\""
        ));
        let entity = format!("{env}encoding = \"entity\"\n[agent]\ncritic = \"entity\"\n");
        let c = TrainConfig::from_toml(&entity).unwrap();
        // (2,5): rows of 5 × 12 inputs, 7 actions; the default widths.
        assert_eq!(c.critic_sizes().unwrap(), [60, 64, 64, 64, 7]);
        assert!(err(&format!("{entity}time_aware = true")).contains("agent.time_aware = true"));
        assert!(
            err(&format!("{entity}[agent.entity]\nembed = []"))
                .contains("agent.entity.embed = [] is invalid: expected 1 to 16 widths")
        );
        assert!(
            err(&format!("{entity}[agent.entity]\nhead = [0]")).contains("agent.entity.head = [0]")
        );
        assert!(
            err(&format!("{entity}[agent.entity]\npooling = \"max\"")).contains("unknown variant")
        );
        assert!(
            err(&format!("{env}[agent.entity]\nembed = [8]"))
                .contains("absent unless agent.critic = \"entity\"")
        );
        assert!(
            err(&format!(
                "{env}encoding = \"entity\"\nbelief = true\n[env.noise]\nsensor = 0.1"
            ))
            .contains("env.encoding = entity is invalid")
        );
        // The default MLP leaves both fields out of a written config.
        let plain = TrainConfig::preset("fast-2obj").unwrap().to_toml();
        assert!(!plain.contains("critic") && !plain.contains("[agent.entity]"));
        assert_eq!(TrainConfig::from_toml(&c.to_toml()).unwrap(), c);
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
        let per = |rest: &str| err(&format!("[agent.prioritized_replay]\n{rest}"));
        assert!(
            per("priority_exponent = 1.5")
                .contains("agent.prioritized_replay.priority_exponent = 1.5")
        );
        assert!(
            per("initial_importance_sampling_exponent = -0.1")
                .contains("agent.prioritized_replay.initial_importance_sampling_exponent = -0.1")
        );
        assert!(
            per("num_annealing_steps = 0")
                .contains("agent.prioritized_replay.num_annealing_steps = 0")
        );
        assert!(per("alpha = 0.6").contains("unknown field `alpha`"));
        let sp = |env: &str, rest: &str| {
            err(&format!(
                "[env]\n{env}\n[training.start_prioritization]\n{rest}"
            ))
        };
        assert!(sp("", "replay_probability = 2").contains("replay_probability = 2"));
        assert!(sp("", "refresh_every = 0").contains("refresh_every = 0"));
        assert!(sp("kind = \"bit-flip\"", "").contains("need the lesson's task"));
        assert!(sp("[env.noise]\nsensor = 0.1", "").contains("under sensor noise"));
        assert!(
            err("[env.noise]\nsensor = 0.1\n[evaluator]\nexact = true")
                .contains("evaluator.exact = set is invalid: expected unset under sensor noise")
        );
        assert!(
            sp("objects = 4\nlocations = 12", "")
                .contains("at most 50000 starts, not 4 objects on 12 locations")
        );
        // Noise: probabilities, and none on the bit-flip task.
        assert!(err("[env.noise]\ngrasp = 1.5").contains("noise.grasp = 1.5"));
        assert!(
            err("[env]\nkind = \"bit-flip\"\n[env.noise]\nmove = 0.1")
                .contains("the bit-flip task has none")
        );
        // A belief agent: marginals need position slots, a small row and prior, no relabelling.
        let belief = |rest: &str| err(&format!("[env]\nbelief = true\n{rest}"));
        assert!(belief("").contains("env.encoding = raw is invalid: expected \"one-hot\""));
        let rel = "encoding = \"relational\"\n";
        assert!(belief(&format!("{rel}objects = 2\nlocations = 17")).contains("at most 16"));
        assert!(
            belief(&format!("{rel}objects = 6\nlocations = 14"))
                .contains("6 objects on 14 locations have 1235520")
        );
        assert!(
            belief(&format!(
                "{rel}objects = 2\nlocations = 6\n[agent.hindsight]"
            ))
            .contains("false with [agent.hindsight]")
        );
        assert!(err("[env]\nkind = \"bit-flip\"\nbelief = true").contains("no sensor to doubt"));
        assert!(
            TrainConfig::from_toml(&format!(
                "[env]\nbelief = true\n{rel}objects = 5\nlocations = 12"
            ))
            .is_ok()
        );
        // Names are plain: a run folder never lands outside runs/.
        for name in ["..", "../../x", "/tmp/x", "a/b", "", ".hidden", "a\\\\b"] {
            let e = err(&format!("name = \"{name}\""));
            assert!(e.contains("config field name = "), "{name}: {e}");
        }
        // Floats used as f32 must neither round to 0 nor to infinity.
        assert!(err("[agent.optimizer]\nlearn_rate = 1e-50").contains("normal f32"));
        assert!(
            err("[agent.optimizer]\nlearn_rate = 1e39")
                .contains("learn_rate = 1000000000000000000000000000000000000000 is invalid")
        );
        assert!(err("[agent.optimizer]\ngradient_threshold = 1e39").contains("inf (no clipping)"));
        assert!(
            TrainConfig::from_toml(
                "[agent.optimizer]\ngradient_threshold = inf\nl2_regularization_factor = 0.0"
            )
            .is_ok()
        );
        assert!(err("[agent.hindsight]\nnum_goal_samples = 1000000000").contains("1..=256"));
        assert!(err("[training]\nmax_steps_per_episode = 4000000000").contains("1..=1000000"));
        assert!(
            err("[agent]\nhidden = [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]")
                .contains("1 to 16 widths")
        );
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

    /// A noisy task round-trips through TOML; a noise-free one writes no `[env.noise]`, so its
    /// resolved config is what it was before noise existed.
    #[test]
    fn noise_is_written_only_when_there_is_some() {
        let noisy = TrainConfig::from_toml("[env.noise]\ngrasp = 0.1\nmove = 0.2").unwrap();
        assert_eq!(noisy.env.noise.grasp, 0.1);
        assert_eq!(TrainConfig::from_toml(&noisy.to_toml()).unwrap(), noisy);
        assert!(noisy.to_toml().contains("[env.noise]"));
        assert!(!TrainConfig::default().to_toml().contains("noise"));
    }

    #[test]
    fn one_seed_stands_for_a_run_of_seeds() {
        let ev = EvaluatorConfig {
            num_episodes: 3,
            random_seeds: vec![7],
            ..EvaluatorConfig::default()
        };
        assert_eq!(ev.seeds(), [7, 8, 9]);
        let lesson = TrainConfig::preset("lesson-1obj-dqn")
            .unwrap()
            .evaluator
            .unwrap();
        assert_eq!(lesson.seeds(), (101..=110).collect::<Vec<_>>());
    }
}
