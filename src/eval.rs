//! eval: the evaluation half of the train/eval stage. Runs a [`Policy`] from given reset seeds
//! and summarises success, return and steps (MATLAB's `rlEvaluator` and `sim`).

use serde::Serialize;

use crate::config::Statistic;
use crate::env::{Env, PickPlace, State, Step, Task};
use crate::learner::qnet::Mlp;
use crate::plan::{Objective, PlanError, Planner};
use crate::policy::{Greedy, Policy};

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
    on_step: impl FnMut(StepInfo<'_, E::State>),
) -> EpisodeResult {
    run_episode_with(
        env,
        policy,
        seed,
        |env| env.reset(Some(seed)),
        max_steps,
        on_step,
    )
}

/// As [`run_episode`], starting from whatever state `reset` puts the environment in; the
/// result's `seed` field is `id`.
pub fn run_episode_with<E: Env, P: Policy<E>>(
    env: &mut E,
    policy: &mut P,
    id: u64,
    reset: impl FnOnce(&mut E) -> E::State,
    max_steps: u32,
    mut on_step: impl FnMut(StepInfo<'_, E::State>),
) -> EpisodeResult {
    let mut state = reset(env);
    let mut valid = vec![false; env.num_actions()];
    let mut result = EpisodeResult {
        seed: id,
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
    /// Summarises `results`, each episode counting the same.
    pub fn new(results: Vec<EpisodeResult>) -> EvalSummary {
        let w = vec![1.0; results.len()];
        EvalSummary::weighted(results, &w)
    }

    /// Summarises `results` with episode i weighted by `weights[i]` (e.g. its reset
    /// probability in an exhaustive evaluation). With equal weights the median of an even
    /// count is the mean of the middle two, as MATLAB's; otherwise the lower weighted median.
    pub fn weighted(results: Vec<EpisodeResult>, weights: &[f64]) -> EvalSummary {
        let total: f64 = weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
        let mean = |f: &dyn Fn(&EpisodeResult) -> f64| {
            results
                .iter()
                .zip(weights)
                .map(|(r, w)| w * f(r))
                .sum::<f64>()
                / total
        };
        let mut by_return: Vec<(f64, f64)> = results
            .iter()
            .zip(weights)
            .map(|(r, &w)| (r.reward, w))
            .collect();
        by_return.sort_by(|a, b| a.0.total_cmp(&b.0));
        let equal = weights.windows(2).all(|w| w[0] == w[1]);
        let k = by_return.len();
        let median = if k == 0 {
            f64::NAN
        } else if equal {
            if k % 2 == 1 {
                by_return[k / 2].0
            } else {
                0.5 * (by_return[k / 2 - 1].0 + by_return[k / 2].0)
            }
        } else {
            let mut acc = 0.0;
            by_return
                .iter()
                .find(|(_, w)| {
                    acc += w;
                    acc >= 0.5 * total
                })
                .map_or(f64::NAN, |x| x.0)
        };
        // An empty f64 `sum()` is −0.0, which would print as "-0": start folds from +0.0.
        let success_weight: f64 = results
            .iter()
            .zip(weights)
            .filter(|(r, _)| r.success)
            .fold(0.0, |a, (_, w)| a + w);
        let success_steps: f64 = results
            .iter()
            .zip(weights)
            .filter(|(r, _)| r.success)
            .map(|(r, w)| w * r.steps as f64)
            .sum();
        let step_weight: f64 = results
            .iter()
            .zip(weights)
            .map(|(r, w)| w * r.steps as f64)
            .sum();
        let invalid_weight: f64 = results
            .iter()
            .zip(weights)
            .map(|(r, w)| w * r.invalid_actions as f64)
            .sum();
        EvalSummary {
            episodes: results.len(),
            success_rate: success_weight / total,
            mean_return: mean(&|r| r.reward),
            median_return: median,
            min_return: by_return.first().map_or(f64::NAN, |x| x.0),
            max_return: by_return.last().map_or(f64::NAN, |x| x.0),
            mean_steps: mean(&|r| r.steps as f64),
            mean_steps_success: if success_weight > 0.0 {
                success_steps / success_weight
            } else {
                f64::NAN
            },
            invalid_action_rate: if step_weight > 0.0 {
                invalid_weight / step_weight
            } else {
                0.0
            },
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

/// One start of an evaluation against the optimum.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Start {
    /// Its reset seed, or its index in an exhaustive list.
    pub id: u64,
    /// The starting state.
    pub state: State,
    /// Its weight (1 for sampled starts, the reset probability for exhaustive ones).
    pub weight: f64,
}

/// The starts reset seeds `seeds` give, weight 1 each.
pub fn seeded_starts(env: &mut PickPlace, seeds: &[u64]) -> Vec<Start> {
    seeds
        .iter()
        .map(|&id| Start {
            id,
            state: env.reset(Some(id)),
            weight: 1.0,
        })
        .collect()
}

/// Every start the reset can draw, weighted by its probability; `None` when there are more
/// than `limit` of them.
pub fn all_starts(task: Task, limit: usize) -> Option<Vec<Start>> {
    let starts = task.starts(limit)?;
    Some(
        starts
            .into_iter()
            .enumerate()
            .map(|(i, (state, weight))| Start {
                id: i as u64,
                state,
                weight,
            })
            .collect(),
    )
}

/// One start of an evaluation against the optimum, as `eval --json --per-start` lists it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StartReport {
    /// Reset seed or exhaustive index.
    pub id: u64,
    /// The lesson's state vector of the start.
    pub state: Vec<i64>,
    /// Its weight.
    pub weight: f64,
    /// Steps the policy took.
    pub steps: u32,
    /// It reached the goal.
    pub success: bool,
    /// Its return.
    pub reward: f64,
    /// Steps of a shortest plan.
    pub optimal_steps: usize,
    /// Return of a best-return plan.
    pub optimal_return: f64,
    /// The agent's max_a Q(s0, a), when the policy is an agent.
    pub q0: Option<f32>,
    /// The optimal discounted return V*(s0) under the training discount (None if too large).
    pub v_star: Option<f64>,
}

/// How far a policy is from optimal over a set of starts.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OptimumSummary {
    /// Mean steps of shortest plans.
    pub optimal_mean_steps: f64,
    /// Mean return of best-return plans.
    pub optimal_mean_return: f64,
    /// Σ agent steps ÷ Σ optimal steps over the successful episodes (1 = optimal).
    pub optimality_gap: f64,
    /// Share of episodes solved in exactly the optimal number of steps.
    pub optimal_share: f64,
    /// Mean Episode Q0 (agents only).
    pub q0_mean: Option<f64>,
    /// Mean V*(s0) under the training discount.
    pub v_star_mean: Option<f64>,
    /// Mean |Q0 − V*|.
    pub q0_mean_abs_error: Option<f64>,
}

/// Runs `policy` from each start and compares with the planner's optimum. With `agent =
/// Some((critic, mask, discount))` it also compares the critic's Q0 with V*(s0).
pub fn evaluate_against_optimum(
    env: &mut PickPlace,
    policy: &mut impl Policy<PickPlace>,
    starts: &[Start],
    max_steps: u32,
    planner: &Planner,
    agent: Option<(&Mlp, bool, f64)>,
) -> Result<(EvalSummary, OptimumSummary, Vec<StartReport>), PlanError> {
    let mut results = Vec::with_capacity(starts.len());
    let mut reports = Vec::with_capacity(starts.len());
    let mut q_policy = agent.map(|(net, mask, _)| Greedy::new(net, mask));
    let value_planner = Planner {
        max_states: 200_000,
        ..planner.clone()
    };
    for start in starts {
        let r = run_episode_with(
            env,
            policy,
            start.id,
            |e| {
                e.set_state(start.state).expect("starts are valid states");
                start.state
            },
            max_steps,
            |_| {},
        );
        let shortest = planner.plan(&start.state, Objective::Steps)?;
        let best = planner.plan(&start.state, Objective::Return)?;
        let q0 = q_policy.as_mut().map(|g| g.max_q(env, &start.state));
        let v_star =
            agent.and_then(|(_, _, gamma)| value_planner.optimal_value(&start.state, gamma).ok());
        reports.push(StartReport {
            id: start.id,
            state: env.task.state_vec(&start.state),
            weight: start.weight,
            steps: r.steps,
            success: r.success,
            reward: r.reward,
            optimal_steps: shortest.steps(),
            optimal_return: best.total_return(),
            q0,
            v_star,
        });
        results.push(r);
    }
    let weights: Vec<f64> = starts.iter().map(|s| s.weight).collect();
    let total: f64 = weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    let wmean = |f: &dyn Fn(&StartReport) -> f64| {
        reports.iter().map(|r| r.weight * f(r)).sum::<f64>() / total
    };
    let solved = reports.iter().filter(|r| r.success);
    let (agent_steps, optimal_steps) = solved.fold((0.0, 0.0), |(a, o), r| {
        (
            a + r.weight * r.steps as f64,
            o + r.weight * r.optimal_steps as f64,
        )
    });
    let all_some = |f: &dyn Fn(&StartReport) -> Option<f64>| {
        reports
            .iter()
            .map(f)
            .collect::<Option<Vec<f64>>>()
            .filter(|v| !v.is_empty())
            .map(|v| v.iter().zip(&weights).map(|(x, w)| x * w).sum::<f64>() / total)
    };
    let summary = OptimumSummary {
        optimal_mean_steps: wmean(&|r| r.optimal_steps as f64),
        optimal_mean_return: wmean(&|r| r.optimal_return),
        optimality_gap: if optimal_steps > 0.0 {
            agent_steps / optimal_steps
        } else {
            f64::NAN
        },
        optimal_share: wmean(&|r| (r.success && r.steps as usize == r.optimal_steps) as u8 as f64),
        q0_mean: all_some(&|r| r.q0.map(f64::from)),
        v_star_mean: all_some(&|r| r.v_star),
        q0_mean_abs_error: all_some(&|r| Some((r.q0? as f64 - r.v_star?).abs())),
    };
    Ok((EvalSummary::weighted(results, &weights), summary, reports))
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
    use crate::env::{Encoding, RewardKind};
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

    /// The planner against itself: gap 1, every episode optimal; exhaustive weights sum to 1.
    #[test]
    fn the_planner_is_optimal_over_every_start() {
        use crate::plan::PlannerPolicy;
        let task = Task::new(2, 6).unwrap();
        let planner = Planner::new(task, RewardKind::Shaped);
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let starts = all_starts(task, 10_000).unwrap();
        assert!((starts.iter().map(|s| s.weight).sum::<f64>() - 1.0).abs() < 1e-12);
        let mut policy = PlannerPolicy::new(planner.clone(), Objective::Return);
        let (s, opt, reports) =
            evaluate_against_optimum(&mut env, &mut policy, &starts, 45, &planner, None).unwrap();
        assert_eq!(s.success_rate, 1.0);
        assert!((opt.optimality_gap - 1.0).abs() < 1e-12);
        assert!((opt.optimal_share - 1.0).abs() < 1e-12);
        assert!((opt.optimal_mean_steps - 8.16).abs() < 1e-9);
        assert!((s.mean_steps - 8.16).abs() < 1e-9);
        assert_eq!(reports.len(), 2520);
        assert_eq!(opt.q0_mean, None);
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
