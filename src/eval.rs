//! eval: the evaluation half of the train/eval stage. Runs a [`Policy`] from given reset seeds
//! and summarises success, return and steps (MATLAB's `rlEvaluator` and `sim`).

use serde::Serialize;

use crate::config::Statistic;
use crate::env::{Env, Step};
use crate::policy::Policy;

/// What one episode did.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EpisodeResult {
    /// The reset seed it started from.
    pub seed: u64,
    /// Steps taken.
    pub steps: u32,
    /// Sum of rewards.
    pub reward: f64,
    /// The goal was reached (the episode terminated before the step limit cut it).
    pub success: bool,
    /// Actions that were invalid where they were taken (changed nothing).
    pub invalid_actions: u32,
}

/// One step as `run_episode` reports it to its observer.
#[derive(Clone, Copy, Debug)]
pub struct StepInfo<'a, S> {
    /// 1-based step number.
    pub t: u32,
    /// The state the action was taken in.
    pub state: &'a S,
    /// The action index.
    pub action: usize,
    /// Whether the action was valid in `state`.
    pub valid: bool,
    /// What the step returned (its `truncated` set by the step limit).
    pub step: &'a Step<S>,
}

/// Runs one episode of `policy` from reset seed `seed` for at most `max_steps` steps, telling
/// `on_step` about every step.
pub fn run_episode<E: Env, P: Policy<E>>(
    env: &mut E,
    policy: &mut P,
    seed: u64,
    max_steps: u32,
    mut on_step: impl FnMut(StepInfo<'_, E::State>),
) -> EpisodeResult {
    let mut state = env.reset(Some(seed));
    let mut valid = vec![false; env.num_actions()];
    let mut result = EpisodeResult {
        seed,
        steps: 0,
        reward: 0.0,
        success: false,
        invalid_actions: 0,
    };
    while result.steps < max_steps {
        let action = policy.act(env, &state);
        env.valid_actions(&state, &mut valid);
        let mut step = env.step(action);
        result.steps += 1;
        result.reward += step.reward;
        result.invalid_actions += !valid[action] as u32;
        step.truncated |= !step.terminated && result.steps >= max_steps;
        on_step(StepInfo {
            t: result.steps,
            state: &state,
            action,
            valid: valid[action],
            step: &step,
        });
        state = step.state;
        if step.terminated {
            result.success = true;
            break;
        }
        if step.truncated {
            break;
        }
    }
    result
}

/// A set of evaluation episodes and their summary.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalSummary {
    /// Number of episodes.
    pub episodes: usize,
    /// Share of episodes that reached the goal.
    pub success_rate: f64,
    /// Mean episode reward (return).
    pub mean_return: f64,
    /// Median episode reward.
    pub median_return: f64,
    /// Smallest episode reward.
    pub min_return: f64,
    /// Largest episode reward.
    pub max_return: f64,
    /// Mean steps over all episodes (a failed one counts its full length).
    pub mean_steps: f64,
    /// Mean steps over the successful episodes (NaN if none).
    pub mean_steps_success: f64,
    /// Share of actions that were invalid where taken.
    pub invalid_action_rate: f64,
    /// Each episode.
    #[serde(skip)]
    pub results: Vec<EpisodeResult>,
}

impl EvalSummary {
    /// Summarises `results`.
    pub fn new(results: Vec<EpisodeResult>) -> EvalSummary {
        let n = results.len().max(1) as f64;
        let mut returns: Vec<f64> = results.iter().map(|r| r.reward).collect();
        returns.sort_by(f64::total_cmp);
        let median = match returns.len() {
            0 => f64::NAN,
            k if k % 2 == 1 => returns[k / 2],
            k => 0.5 * (returns[k / 2 - 1] + returns[k / 2]),
        };
        let successes: Vec<&EpisodeResult> = results.iter().filter(|r| r.success).collect();
        let total_steps: u64 = results.iter().map(|r| r.steps as u64).sum();
        EvalSummary {
            episodes: results.len(),
            success_rate: successes.len() as f64 / n,
            mean_return: returns.iter().sum::<f64>() / n,
            median_return: median,
            min_return: returns.first().copied().unwrap_or(f64::NAN),
            max_return: returns.last().copied().unwrap_or(f64::NAN),
            mean_steps: total_steps as f64 / n,
            mean_steps_success: if successes.is_empty() {
                f64::NAN
            } else {
                successes.iter().map(|r| r.steps as f64).sum::<f64>() / successes.len() as f64
            },
            invalid_action_rate: results
                .iter()
                .map(|r| r.invalid_actions as f64)
                .sum::<f64>()
                / total_steps.max(1) as f64,
            results,
        }
    }

    /// The evaluator statistic of the episode rewards.
    pub fn statistic(&self, kind: Statistic) -> f64 {
        match kind {
            Statistic::Mean => self.mean_return,
            Statistic::Median => self.median_return,
            Statistic::Min => self.min_return,
            Statistic::Max => self.max_return,
        }
    }
}

/// Runs `policy` once from each reset seed in `seeds`, at most `max_steps` steps each.
pub fn evaluate<E: Env, P: Policy<E>>(
    env: &mut E,
    policy: &mut P,
    seeds: &[u64],
    max_steps: u32,
) -> EvalSummary {
    let results = seeds
        .iter()
        .map(|&seed| run_episode(env, policy, seed, max_steps, |_| {}))
        .collect();
    EvalSummary::new(results)
}

/// Reset seeds of held-out evaluation starts: `HOLDOUT_SEED_BASE + i`. Training draws its starts
/// from the run seed's env stream and its evaluator from the config's `random_seeds`; these
/// seeds are used by neither (unless a config names them).
pub const HOLDOUT_SEED_BASE: u64 = 1_000_000_000;

/// `count` held-out reset seeds starting at `first` (default [`HOLDOUT_SEED_BASE`]).
pub fn holdout_seeds(first: Option<u64>, count: usize) -> Vec<u64> {
    let first = first.unwrap_or(HOLDOUT_SEED_BASE);
    (0..count as u64).map(|i| first.wrapping_add(i)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Encoding, PickPlace, RewardKind, Task};
    use crate::policy::Random;
    use crate::seed;

    #[test]
    fn summary_statistics_by_hand() {
        let r = |reward, steps, success| EpisodeResult {
            seed: 0,
            steps,
            reward,
            success,
            invalid_actions: 1,
        };
        let s = EvalSummary::new(vec![
            r(-1.0, 4, true),
            r(-9.0, 20, false),
            r(0.0, 6, true),
            r(-2.0, 10, true),
        ]);
        assert_eq!(s.success_rate, 0.75);
        assert_eq!(s.mean_return, -3.0);
        assert_eq!(s.median_return, -1.5); // sorted −9, −2, −1, 0
        assert_eq!((s.min_return, s.max_return), (-9.0, 0.0));
        assert_eq!(s.mean_steps, 10.0);
        assert!((s.mean_steps_success - 20.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.invalid_action_rate, 4.0 / 40.0);
        assert_eq!(s.statistic(Statistic::Median), -1.5);
    }

    #[test]
    fn episodes_stop_at_the_limit_and_repeat_from_their_seed() {
        let task = Task::new(2, 6).unwrap();
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let run = |env: &mut PickPlace| {
            let mut policy = Random::new(seed::stream(4, seed::Stream::Policy), false);
            let mut last_truncated = false;
            let r = run_episode(env, &mut policy, 9, 7, |info| {
                last_truncated = info.step.truncated
            });
            (r, last_truncated)
        };
        let (a, truncated) = run(&mut env);
        assert_eq!(a, run(&mut env).0);
        assert!(a.steps <= 7);
        assert_eq!(truncated, !a.success);
    }
}
