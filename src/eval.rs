//! eval: the evaluation half of the train/eval stage. Runs a [`Policy`] from given reset seeds
//! and summarises success, return and steps (MATLAB's `rlEvaluator` and `sim`): the one
//! definition of the evaluation figures that training, `pickplace eval`, the experiments and
//! every later reader share. The comparison with the optimum sits above, in `optimum`.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::config::Statistic;
use crate::env::policy::Policy;
use crate::env::{Env, Step};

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
    /// The observation the action was taken on (the state, without sensor noise).
    pub state: &'a S,
    /// The true state the action was taken in.
    pub true_state: S,
    /// The true state after the step (what `step.state` observes).
    pub true_next: S,
    /// The action index.
    pub action: usize,
    /// Whether the action was valid in `state`.
    pub valid: bool,
    /// What the step returned (its `truncated` set by the step limit).
    pub step: &'a Step<S>,
}

/// Runs one episode of `policy` from reset seed `seed` for at most `max_steps` steps, telling
/// `on_step` about every step. The policy is reset at the start and then asked for steps
/// t = 0, 1, … with the state as its observation (environments here observe exactly). The
/// episode ends when the goal is reached or after `max_steps` steps — so a failed episode
/// counts `max_steps` steps, unless the environment truncates earlier on its own (a shorter
/// [`crate::env::TimeLimit`]; none of the evaluation callers use one).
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
    let mut true_state = env.true_state();
    policy.reset(env, &state);
    let mut valid = vec![false; env.num_actions()];
    let mut result = EpisodeResult {
        seed: id,
        steps: 0,
        reward: 0.0,
        success: false,
        invalid_actions: 0,
    };
    while result.steps < max_steps {
        let action = policy.act(env, &state, result.steps);
        env.valid_actions(&state, &mut valid);
        let mut step = env.step(action);
        result.steps += 1;
        result.reward += step.reward;
        result.invalid_actions += !valid[action] as u32;
        step.truncated |= !step.terminated && result.steps >= max_steps;
        let true_next = env.true_state();
        on_step(StepInfo {
            t: result.steps,
            state: &state,
            true_state,
            true_next,
            action,
            valid: valid[action],
            step: &step,
        });
        state = step.state;
        true_state = true_next;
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

/// A set of evaluation episodes and their summary: the evaluation figures. Every average is
/// weighted by the episodes' weights (1 each, or the reset probabilities of an exhaustive
/// evaluation); the optimality gap, which needs the planner, is built on `mean_steps` in
/// `optimum`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// Number of episodes.
    pub episodes: usize,
    /// Share of episodes that reached the goal.
    #[serde(deserialize_with = "crate::records::f64_or_nan")]
    pub success_rate: f64,
    /// Mean episode reward (return).
    #[serde(deserialize_with = "crate::records::f64_or_nan")]
    pub mean_return: f64,
    /// Median episode reward.
    #[serde(deserialize_with = "crate::records::f64_or_nan")]
    pub median_return: f64,
    /// Smallest episode reward.
    #[serde(deserialize_with = "crate::records::f64_or_nan")]
    pub min_return: f64,
    /// Largest episode reward.
    #[serde(deserialize_with = "crate::records::f64_or_nan")]
    pub max_return: f64,
    /// Mean steps over all episodes, a failed one counted at the step limit T (the length
    /// [`run_episode`] runs it to).
    #[serde(deserialize_with = "crate::records::f64_or_nan")]
    pub mean_steps: f64,
    /// Mean steps over the successful episodes (NaN if none).
    #[serde(deserialize_with = "crate::records::f64_or_nan")]
    pub mean_steps_success: f64,
    /// Share of actions that were invalid where taken.
    #[serde(deserialize_with = "crate::records::f64_or_nan")]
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
    /// probability in an exhaustive evaluation). With equal weights the mean and median return
    /// are [`Statistic::of`] the returns (the median of an even count the mean of the middle
    /// two, as MATLAB's); otherwise the weighted mean and the lower weighted median.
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
        let returns: Vec<f64> = results.iter().map(|r| r.reward).collect();
        let equal = weights.windows(2).all(|w| w[0] == w[1]);
        let (mean_return, median_return) = if equal {
            (Statistic::Mean.of(&returns), Statistic::Median.of(&returns))
        } else {
            let mut by_return: Vec<(f64, f64)> = returns
                .iter()
                .copied()
                .zip(weights.iter().copied())
                .collect();
            by_return.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut acc = 0.0;
            let median = by_return
                .iter()
                .find(|(_, w)| {
                    acc += w;
                    acc >= 0.5 * total
                })
                .map_or(f64::NAN, |x| x.0);
            (mean(&|r| r.reward), median)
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
            mean_return,
            median_return,
            min_return: Statistic::Min.of(&returns),
            max_return: Statistic::Max.of(&returns),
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

    /// The evaluator statistic of the episode rewards: [`Statistic::of`] the returns when the
    /// episodes weigh the same (always so for [`evaluate`], the evaluator's case).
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

/// How many threads [`evaluate_split`] spreads a greedy evaluation over when its caller asks
/// for the process's setting: 1 (the default, as experiments, sweeps, Python and the tests run)
/// until [`set_threads`] changes it — the CLI's `train` sets it from `PICKPLACE_THREADS`, else
/// the cores available. Results never depend on it.
static THREADS: AtomicUsize = AtomicUsize::new(1);

/// Sets the process's evaluation threads (at least 1).
pub fn set_threads(threads: usize) {
    THREADS.store(threads.max(1), Ordering::Relaxed);
}

/// The process's evaluation threads ([`set_threads`]).
pub fn threads() -> usize {
    THREADS.load(Ordering::Relaxed)
}

/// [`evaluate`] of a policy without memory across episodes (each episode's actions depend on
/// its own start and seed only, as a greedy agent's do), with the seeds split into `threads`
/// consecutive parts, each run on a thread of its own with a copy of `env` and a policy from
/// `policy`, while the caller waits. Every episode reseeds its copy, so each one is the episode
/// [`evaluate`] runs, and the results are kept in seed order: the summary is the same, bit for
/// bit, for any thread count (a test checks 1 to 3).
pub fn evaluate_split<E, P>(
    env: &E,
    policy: impl Fn() -> P + Sync,
    seeds: &[u64],
    max_steps: u32,
    threads: usize,
) -> EvalSummary
where
    E: Env + Clone + Send + Sync,
    P: Policy<E>,
{
    let threads = threads.clamp(1, seeds.len().max(1));
    let run = |part: &[u64]| {
        let (mut env, mut policy) = (env.clone(), policy());
        part.iter()
            .map(|&seed| run_episode(&mut env, &mut policy, seed, max_steps, |_| {}))
            .collect::<Vec<_>>()
    };
    if threads == 1 {
        return EvalSummary::new(run(seeds));
    }
    let part = seeds.len().div_ceil(threads);
    let results = std::thread::scope(|scope| {
        let handles: Vec<_> = seeds
            .chunks(part)
            .map(|p| scope.spawn(move || run(p)))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    EvalSummary::new(results)
}

/// A policy whose decisions are timed: [`Policy::act`] calls, not resets (where the optimal
/// policy does its precomputation).
pub struct Timed<P> {
    /// The policy.
    pub inner: P,
    /// Decisions taken.
    pub decisions: u64,
    /// Time spent in them.
    pub time: Duration,
}

impl<P> Timed<P> {
    /// Times `inner`'s decisions.
    pub fn new(inner: P) -> Self {
        Timed {
            inner,
            decisions: 0,
            time: Duration::ZERO,
        }
    }

    /// Mean microseconds per decision (NaN before the first).
    pub fn us_per_decision(&self) -> f64 {
        if self.decisions == 0 {
            f64::NAN
        } else {
            1e6 * self.time.as_secs_f64() / self.decisions as f64
        }
    }
}

impl<E: Env, P: Policy<E>> Policy<E> for Timed<P> {
    fn reset(&mut self, env: &E, obs: &E::State) {
        self.inner.reset(env, obs)
    }

    fn act(&mut self, env: &E, obs: &E::State, t: u32) -> usize {
        let clock = Instant::now();
        let a = self.inner.act(env, obs, t);
        self.time += clock.elapsed();
        self.decisions += 1;
        a
    }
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
    use crate::env::policy::Random;
    use crate::env::{Action, Encoding, PickPlace, RewardKind, State, Task};
    use crate::seed;

    /// A greedy evaluation split over 1, 2 or 3 threads is the sequential one, bit for bit
    /// (episode by episode and in the summary): under push and sensor noise, on the plain
    /// environment and on the belief MDP, with seeds that do not split evenly.
    #[test]
    fn a_split_evaluation_is_the_sequential_one() {
        use crate::env::Noise;
        use crate::env::belief::BeliefEnv;
        use crate::learner::qnet::Mlp;
        use crate::policy::{AgentView, Greedy};
        let task = Task::new(2, 6).unwrap();
        let noise = Noise {
            push: 0.3,
            sensor: 0.2,
            ..Noise::default()
        };
        let env =
            PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Relational, noise).unwrap();
        let net = crate::learner::critic::Critic::from(Mlp::new(
            &[Encoding::Relational.len(task), 16, task.num_actions()],
            &mut seed::stream(3, seed::Stream::Init),
        ));
        let view = AgentView {
            mask_invalid: true,
            ..AgentView::default()
        };
        let seeds: Vec<u64> = (100..161).collect();
        let bits = |s: &EvalSummary| format!("{:?}", s.results);
        let mut plain = env.clone();
        let want = evaluate(&mut plain, &mut Greedy::with_view(&net, view), &seeds, 30);
        let mut belief = BeliefEnv::new(env.clone());
        let want_belief = evaluate(&mut belief, &mut Greedy::with_view(&net, view), &seeds, 30);
        assert_ne!(bits(&want), bits(&want_belief));
        for threads in 1..=3 {
            let got = evaluate_split(&env, || Greedy::with_view(&net, view), &seeds, 30, threads);
            assert_eq!(bits(&got), bits(&want), "{threads} threads");
            assert_eq!(got.mean_return.to_bits(), want.mean_return.to_bits());
            let got = evaluate_split(
                &BeliefEnv::new(env.clone()),
                || Greedy::with_view(&net, view),
                &seeds,
                30,
                threads,
            );
            assert_eq!(bits(&got), bits(&want_belief), "{threads} threads, belief");
        }
    }

    /// By hand: returns 0, −9, −1, −2 sorted are −9, −2, −1, 0 (median −1.5, the mean of the
    /// middle two); an odd count takes the middle one; nothing gives NaN.
    #[test]
    fn statistics_of_returns_by_hand() {
        let returns = [0.0, -9.0, -1.0, -2.0];
        assert_eq!(Statistic::Mean.of(&returns), -3.0);
        assert_eq!(Statistic::Median.of(&returns), -1.5);
        assert_eq!(Statistic::Min.of(&returns), -9.0);
        assert_eq!(Statistic::Max.of(&returns), 0.0);
        assert_eq!(Statistic::Median.of(&[2.0, -1.0, 5.0]), 2.0);
        for stat in [
            Statistic::Mean,
            Statistic::Median,
            Statistic::Min,
            Statistic::Max,
        ] {
            assert!(stat.of(&[]).is_nan());
        }
    }

    /// Moves to the arm's own location forever (never solves anything), recording the calls.
    #[derive(Default)]
    struct Stay {
        resets: u32,
        steps: Vec<u32>,
    }

    impl Policy<PickPlace> for Stay {
        fn reset(&mut self, _env: &PickPlace, _obs: &State) {
            self.resets += 1;
        }
        fn act(&mut self, _env: &PickPlace, obs: &State, t: u32) -> usize {
            self.steps.push(t);
            Action::MoveTo(obs.arm_pos).index()
        }
    }

    /// A failed episode runs to the step limit T, so mean steps count it at T; the policy is
    /// reset once per episode and asked for steps 0..T.
    #[test]
    fn a_failed_episode_counts_the_step_limit() {
        let task = Task::new(2, 6).unwrap();
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let mut policy = Stay::default();
        let s = evaluate(&mut env, &mut policy, &[1, 2, 3], 7);
        assert_eq!(s.success_rate, 0.0);
        assert_eq!(s.mean_steps, 7.0);
        assert!(s.results.iter().all(|r| r.steps == 7 && !r.success));
        assert_eq!(policy.resets, 3);
        assert_eq!(policy.steps, [0, 1, 2, 3, 4, 5, 6].repeat(3));
    }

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
