//! env › check: an environment checker, as Gymnasium's `check_env`. Runs any [`GoalEnv`] through
//! seeded random episodes and verifies the contracts the rest of the flow (replay, hindsight
//! relabelling, training) relies on.

use rand::Rng as _;

use super::{Env, GoalEnv, Step};
use crate::seed;

/// How much the checker explores.
#[derive(Clone, Copy, Debug)]
pub struct CheckOptions {
    /// Number of seeded episodes (seeds `0..episodes`).
    pub episodes: u64,
    /// Random actions per episode.
    pub steps: usize,
}

impl Default for CheckOptions {
    fn default() -> Self {
        CheckOptions {
            episodes: 50,
            steps: 100,
        }
    }
}

/// What a passing check covered.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CheckReport {
    /// Episodes run (each twice, to compare).
    pub episodes: u64,
    /// Steps verified.
    pub steps: usize,
}

/// A broken contract, with the seed and step that show it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckError {
    #[error("seed {seed}: reset(Some(seed)) gave {first} then {second}")]
    ResetNotDeterministic {
        seed: u64,
        first: String,
        second: String,
    },
    #[error("seed {seed}, step {step}: replaying the same actions diverged ({first} vs {second})")]
    StepNotDeterministic {
        seed: u64,
        step: usize,
        first: String,
        second: String,
    },
    #[error(
        "seed {seed}, step {step}: step reward {step_reward:?} != pure reward function {pure:?}"
    )]
    RewardMismatch {
        seed: u64,
        step: usize,
        step_reward: f64,
        pure: f64,
    },
    #[error("seed {seed}, step {step}: terminated = {terminated} but is_done = {is_done}")]
    DoneMismatch {
        seed: u64,
        step: usize,
        terminated: bool,
        is_done: bool,
    },
    #[error("seed {seed}, step {step}: {what}")]
    Contract {
        seed: u64,
        step: usize,
        what: String,
    },
}

/// Checks, over `opts.episodes` seeded episodes of random actions:
/// - the same seed gives the same start and, replayed with the same actions, the same
///   trajectory (states, rewards, flags), also after other episodes ran in between;
/// - each step's reward equals [`GoalEnv::reward`] on (s, a, s') bit for bit, and `terminated`
///   equals [`GoalEnv::is_done`]; the base environment never sets `truncated`;
/// - an action marked invalid by [`Env::valid_actions`] leaves the state unchanged;
/// - relabelling s' with its own achieved goal makes it done, and relabelling a state with its
///   own desired goal changes nothing;
/// - observations have `obs_len()` finite values and depend only on the state.
pub fn check_env<E: GoalEnv>(env: &mut E, opts: CheckOptions) -> Result<CheckReport, CheckError> {
    let n = env.num_actions();
    let mut mask = vec![false; n];
    let mut obs = vec![0.0f32; env.obs_len()];
    let mut obs_again = vec![0.0f32; env.obs_len()];
    let mut steps_checked = 0;
    let contract = |seed, step, what: String| CheckError::Contract { seed, step, what };

    for ep in 0..opts.episodes {
        let episode_seed = 1_000_003 * ep + 17;
        let mut actions_rng = seed::stream(episode_seed, seed::Stream::Policy);
        let actions: Vec<usize> = (0..opts.steps)
            .map(|_| actions_rng.random_range(0..n))
            .collect();

        let first = run(env, episode_seed, &actions);
        // Another episode in between must not change what the seed gives.
        env.reset(None);
        let second = run(env, episode_seed, &actions);
        if first.start != second.start {
            return Err(CheckError::ResetNotDeterministic {
                seed: episode_seed,
                first: format!("{:?}", first.start),
                second: format!("{:?}", second.start),
            });
        }
        for (i, (a, b)) in first.steps.iter().zip(&second.steps).enumerate() {
            if a != b && !(a.reward.is_nan() && b.reward.is_nan()) {
                return Err(CheckError::StepNotDeterministic {
                    seed: episode_seed,
                    step: i,
                    first: format!("{a:?}"),
                    second: format!("{b:?}"),
                });
            }
        }

        let mut s = first.start;
        for (i, (&a, step)) in actions.iter().zip(&first.steps).enumerate() {
            let next = step.state;
            let pure = env.reward(&s, a, &next);
            if pure.to_bits() != step.reward.to_bits() {
                return Err(CheckError::RewardMismatch {
                    seed: episode_seed,
                    step: i,
                    step_reward: step.reward,
                    pure,
                });
            }
            let done = env.is_done(&s, a, &next);
            if done != step.terminated {
                return Err(CheckError::DoneMismatch {
                    seed: episode_seed,
                    step: i,
                    terminated: step.terminated,
                    is_done: done,
                });
            }
            if step.truncated {
                return Err(contract(
                    episode_seed,
                    i,
                    "the base environment set truncated".into(),
                ));
            }
            env.valid_actions(&s, &mut mask);
            if !mask[a] && next != s {
                return Err(contract(
                    episode_seed,
                    i,
                    format!("action {a} is marked invalid but changed {s:?} into {next:?}"),
                ));
            }
            let relabelled = env.with_desired_goal(&next, env.achieved_goal(&next));
            if !env.is_done(&s, a, &relabelled) {
                return Err(contract(
                    episode_seed,
                    i,
                    format!("{next:?} relabelled with its achieved goal is not done"),
                ));
            }
            if env.with_desired_goal(&s, env.desired_goal(&s)) != s {
                return Err(contract(
                    episode_seed,
                    i,
                    format!("{s:?} relabelled with its own desired goal changed"),
                ));
            }
            env.encode(&next, &mut obs);
            env.encode(&next, &mut obs_again);
            if obs.iter().any(|x| !x.is_finite()) || obs != obs_again {
                return Err(contract(
                    episode_seed,
                    i,
                    format!("observation of {next:?} is not finite or not repeatable: {obs:?}"),
                ));
            }
            s = next;
            steps_checked += 1;
        }
    }
    Ok(CheckReport {
        episodes: opts.episodes,
        steps: steps_checked,
    })
}

struct Trajectory<S> {
    start: S,
    steps: Vec<Step<S>>,
}

fn run<E: Env>(env: &mut E, seed: u64, actions: &[usize]) -> Trajectory<E::State> {
    let start = env.reset(Some(seed));
    let steps = actions.iter().map(|&a| env.step(a)).collect();
    Trajectory { start, steps }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Encoding, PickPlace, RewardKind, State, Task};

    #[test]
    fn pick_place_passes_for_every_reward_and_encoding() {
        for (n, m) in [(1, 3), (2, 6), (3, 8)] {
            for reward in [RewardKind::Shaped, RewardKind::Sparse] {
                for encoding in [Encoding::Raw, Encoding::OneHot] {
                    let mut env = PickPlace::new(Task::new(n, m).unwrap(), reward, encoding);
                    let report = check_env(&mut env, CheckOptions::default()).unwrap();
                    assert_eq!(report.steps, 50 * 100);
                }
            }
        }
    }

    /// An environment whose step reward drifts from its pure reward: the checker must say so.
    struct Drifting(PickPlace);

    impl Env for Drifting {
        type State = State;
        fn num_actions(&self) -> usize {
            self.0.num_actions()
        }
        fn obs_len(&self) -> usize {
            self.0.obs_len()
        }
        fn reset(&mut self, seed: Option<u64>) -> State {
            self.0.reset(seed)
        }
        fn step(&mut self, action: usize) -> Step<State> {
            let mut s = self.0.step(action);
            s.reward += 1e-12;
            s
        }
        fn state(&self) -> State {
            self.0.state()
        }
        fn valid_actions(&self, state: &State, mask: &mut [bool]) {
            self.0.valid_actions(state, mask)
        }
        fn encode(&self, state: &State, out: &mut [f32]) {
            self.0.encode(state, out)
        }
    }

    impl GoalEnv for Drifting {
        type Goal = <PickPlace as GoalEnv>::Goal;
        fn achieved_goal(&self, s: &State) -> Self::Goal {
            self.0.achieved_goal(s)
        }
        fn desired_goal(&self, s: &State) -> Self::Goal {
            self.0.desired_goal(s)
        }
        fn with_desired_goal(&self, s: &State, g: Self::Goal) -> State {
            self.0.with_desired_goal(s, g)
        }
        fn reward(&self, s: &State, a: usize, n: &State) -> f64 {
            self.0.reward(s, a, n)
        }
        fn is_done(&self, s: &State, a: usize, n: &State) -> bool {
            self.0.is_done(s, a, n)
        }
    }

    #[test]
    fn a_reward_that_differs_from_the_pure_function_fails() {
        let env = PickPlace::new(Task::new(1, 3).unwrap(), RewardKind::Shaped, Encoding::Raw);
        let err = check_env(&mut Drifting(env), CheckOptions::default()).unwrap_err();
        assert!(
            matches!(err, CheckError::RewardMismatch { step: 0, .. }),
            "{err}"
        );
    }
}
