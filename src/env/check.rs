//! env › check: an environment checker, as Gymnasium's `check_env`. Runs any [`GoalEnv`] through
//! seeded random episodes and verifies the contracts the rest of the flow (replay, hindsight
//! relabelling, training) relies on.

use rand::Rng as _;

use super::{Env, GoalEnv, Outcome, Step};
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
///   trajectory (observations, true states, rewards, flags), also after other episodes ran in
///   between — in a noisy environment too, whose outcomes and observations the seeded
///   generator draws;
/// - each step's reward equals [`GoalEnv::reward`] on the *true* transition (s, a, s') bit for
///   bit, and `terminated` equals [`GoalEnv::is_done`] on it; the base environment never sets
///   `truncated`; the step's observation is what [`Env::state`] then returns;
/// - when the environment enumerates [`Env::outcomes`]: they are distinct, their probabilities
///   are in (0, 1] and sum to 1 within 1e-12, and the sampled true next state is one of them;
/// - an action marked invalid by [`Env::valid_actions`] has no effect of its own: it leaves the
///   state unchanged or, when outcomes are enumerated, has the same outcomes as every other
///   invalid action there (only a disturbance that ignores the action can move anything);
/// - relabelling s' with its own achieved goal makes it done, and relabelling a state with its
///   own desired goal changes nothing;
/// - observations have `obs_len()` finite values and depend only on the state.
pub fn check_env<E: GoalEnv>(env: &mut E, opts: CheckOptions) -> Result<CheckReport, CheckError> {
    let n = env.num_actions();
    let mut scratch = Scratch {
        mask: vec![false; n],
        obs: vec![0.0f32; env.obs_len()],
        obs_again: vec![0.0f32; env.obs_len()],
    };
    let mut steps_checked = 0;
    for ep in 0..opts.episodes {
        let episode_seed = 1_000_003 * ep + 17;
        let actions = random_actions(episode_seed, n, opts.steps);
        let first = check_seeded_determinism(env, episode_seed, &actions)?;
        check_observation_is_state(episode_seed, &first)?;
        let mut s = first.true_start;
        for (i, (&a, &(step, next))) in actions.iter().zip(&first.steps).enumerate() {
            let t = Transition {
                seed: episode_seed,
                index: i,
                state: s,
                action: a,
                step,
                next,
            };
            check_reward_is_pure(env, &t)?;
            check_terminated_is_done(env, &t)?;
            check_not_truncated(&t)?;
            let outcomes = check_step_outcomes(env, &t)?;
            check_invalid_action_has_no_effect(env, &t, outcomes.as_deref(), &mut scratch.mask)?;
            check_relabelling(env, &t)?;
            check_observation_is_finite(env, &t, &mut scratch)?;
            s = next;
            steps_checked += 1;
        }
    }
    Ok(CheckReport {
        episodes: opts.episodes,
        steps: steps_checked,
    })
}

/// Buffers the per-step checks reuse: the action mask and two encodings of one observation.
struct Scratch {
    mask: Vec<bool>,
    obs: Vec<f32>,
    obs_again: Vec<f32>,
}

/// One step of a checked episode: where it is, and the true transition (s, a, s') with what
/// `step` returned for it.
struct Transition<S> {
    /// The episode's reset seed.
    seed: u64,
    /// The step's index in the episode (from 0).
    index: usize,
    /// The true state before the step.
    state: S,
    action: usize,
    /// What `step` returned.
    step: Step<S>,
    /// The true state after the step.
    next: S,
}

impl<S> Transition<S> {
    /// A [`CheckError::Contract`] at this step.
    fn contract(&self, what: String) -> CheckError {
        CheckError::Contract {
            seed: self.seed,
            step: self.index,
            what,
        }
    }
}

/// The `steps` random actions (out of `n`) an episode with reset seed `episode_seed` replays.
fn random_actions(episode_seed: u64, n: usize, steps: usize) -> Vec<usize> {
    let mut actions_rng = seed::stream(episode_seed, seed::Stream::Policy);
    (0..steps).map(|_| actions_rng.random_range(0..n)).collect()
}

/// Seeded determinism: the episode of `episode_seed` run twice with `actions`, another episode
/// in between, gives the same start and the same trajectory (observations, true states,
/// rewards, flags). Returns the first run.
fn check_seeded_determinism<E: Env>(
    env: &mut E,
    episode_seed: u64,
    actions: &[usize],
) -> Result<Trajectory<E::State>, CheckError> {
    let first = run(env, episode_seed, actions);
    // Another episode in between must not change what the seed gives.
    env.reset(None);
    let second = run(env, episode_seed, actions);
    if (first.start, first.true_start) != (second.start, second.true_start) {
        return Err(CheckError::ResetNotDeterministic {
            seed: episode_seed,
            first: format!("{:?} (true {:?})", first.start, first.true_start),
            second: format!("{:?} (true {:?})", second.start, second.true_start),
        });
    }
    for (i, (a, b)) in first.steps.iter().zip(&second.steps).enumerate() {
        let same_step = a.0 == b.0 || (a.0.reward.is_nan() && b.0.reward.is_nan());
        if !same_step || a.1 != b.1 {
            return Err(CheckError::StepNotDeterministic {
                seed: episode_seed,
                step: i,
                first: format!("{a:?}"),
                second: format!("{b:?}"),
            });
        }
    }
    Ok(first)
}

/// The observations `reset` and `step` returned are what [`Env::state`] then gave.
fn check_observation_is_state<S>(
    episode_seed: u64,
    trajectory: &Trajectory<S>,
) -> Result<(), CheckError> {
    match &trajectory.observation_mismatch {
        Some((i, what)) => Err(CheckError::Contract {
            seed: episode_seed,
            step: *i,
            what: what.clone(),
        }),
        None => Ok(()),
    }
}

/// The step's reward equals [`GoalEnv::reward`] on the true transition, bit for bit.
fn check_reward_is_pure<E: GoalEnv>(env: &E, t: &Transition<E::State>) -> Result<(), CheckError> {
    let pure = env.reward(&t.state, t.action, &t.next);
    if pure.to_bits() != t.step.reward.to_bits() {
        return Err(CheckError::RewardMismatch {
            seed: t.seed,
            step: t.index,
            step_reward: t.step.reward,
            pure,
        });
    }
    Ok(())
}

/// The step's `terminated` equals [`GoalEnv::is_done`] on the true transition.
fn check_terminated_is_done<E: GoalEnv>(
    env: &E,
    t: &Transition<E::State>,
) -> Result<(), CheckError> {
    let done = env.is_done(&t.state, t.action, &t.next);
    if done != t.step.terminated {
        return Err(CheckError::DoneMismatch {
            seed: t.seed,
            step: t.index,
            terminated: t.step.terminated,
            is_done: done,
        });
    }
    Ok(())
}

/// The base environment never sets `truncated` (time limits are a wrapper's).
fn check_not_truncated<S>(t: &Transition<S>) -> Result<(), CheckError> {
    if t.step.truncated {
        return Err(t.contract("the base environment set truncated".into()));
    }
    Ok(())
}

/// When the environment enumerates the step's [`Env::outcomes`], they are a distribution over
/// distinct states that contains the sampled true next state ([`check_outcomes`]). Returns
/// them.
fn check_step_outcomes<E: GoalEnv>(
    env: &E,
    t: &Transition<E::State>,
) -> Result<Option<Vec<Outcome<E::State>>>, CheckError> {
    let outcomes = env.outcomes(&t.state, t.action);
    if let Some(list) = &outcomes {
        check_outcomes(list, &t.state, t.action, &t.next).map_err(|what| t.contract(what))?;
    }
    Ok(outcomes)
}

/// An action marked invalid by [`Env::valid_actions`] has no effect of its own: it leaves the
/// state unchanged or, when `outcomes` are enumerated, has the same outcomes as every other
/// invalid action there. `mask` is scratch space of `num_actions()`.
fn check_invalid_action_has_no_effect<E: GoalEnv>(
    env: &E,
    t: &Transition<E::State>,
    outcomes: Option<&[Outcome<E::State>]>,
    mask: &mut [bool],
) -> Result<(), CheckError> {
    let (s, a, next) = (&t.state, t.action, &t.next);
    env.valid_actions(s, mask);
    if mask[a] {
        return Ok(());
    }
    match outcomes {
        None if next != s => Err(t.contract(format!(
            "action {a} is marked invalid but changed {s:?} into {next:?}"
        ))),
        None => Ok(()),
        Some(list) => {
            for b in (0..env.num_actions()).filter(|&b| !mask[b] && b != a) {
                if env.outcomes(s, b).as_deref() != Some(list) {
                    return Err(t.contract(format!(
                        "invalid actions {a} and {b} have different outcomes from {s:?}: an \
                         invalid action must have no effect of its own"
                    )));
                }
            }
            Ok(())
        }
    }
}

/// Relabelling: the step's observation and s' relabelled with their own achieved goals are
/// done, and s relabelled with its own desired goal is unchanged.
fn check_relabelling<E: GoalEnv>(env: &E, t: &Transition<E::State>) -> Result<(), CheckError> {
    let s = &t.state;
    for state in [t.step.state, t.next] {
        let relabelled = env.with_desired_goal(&state, env.achieved_goal(&state));
        if !env.is_done(s, t.action, &relabelled) {
            return Err(t.contract(format!(
                "{state:?} relabelled with its achieved goal is not done"
            )));
        }
    }
    if env.with_desired_goal(s, env.desired_goal(s)) != *s {
        return Err(t.contract(format!(
            "{s:?} relabelled with its own desired goal changed"
        )));
    }
    Ok(())
}

/// The step's observation encodes to `obs_len()` finite values, the same twice.
fn check_observation_is_finite<E: Env>(
    env: &E,
    t: &Transition<E::State>,
    scratch: &mut Scratch,
) -> Result<(), CheckError> {
    let (obs, obs_again) = (&mut scratch.obs, &mut scratch.obs_again);
    env.encode(&t.step.state, obs);
    env.encode(&t.step.state, obs_again);
    if obs.iter().any(|x| !x.is_finite()) || obs != obs_again {
        return Err(t.contract(format!(
            "observation of {:?} is not finite or not repeatable: {obs:?}",
            t.step.state
        )));
    }
    Ok(())
}

/// The outcomes of (s, a) are a distribution over distinct states that contains `next`.
fn check_outcomes<S: Copy + PartialEq + std::fmt::Debug>(
    list: &[Outcome<S>],
    s: &S,
    a: usize,
    next: &S,
) -> Result<(), String> {
    let total: f64 = list.iter().map(|o| o.probability).sum();
    if (total - 1.0).abs() > 1e-12 {
        return Err(format!(
            "the outcomes of action {a} from {s:?} sum to {total}, expected 1: {list:?}"
        ));
    }
    if let Some(o) = list
        .iter()
        .find(|o| !(o.probability > 0.0 && o.probability <= 1.0))
    {
        return Err(format!(
            "outcome {o:?} of action {a} from {s:?} has a probability outside (0, 1]"
        ));
    }
    for (k, o) in list.iter().enumerate() {
        if list[..k].iter().any(|p| p.state == o.state) {
            return Err(format!(
                "the outcomes of action {a} from {s:?} list {:?} twice",
                o.state
            ));
        }
    }
    if !list.iter().any(|o| o.state == *next) {
        return Err(format!(
            "the step drew {next:?} from {s:?} with action {a}, which is not among its outcomes \
             {list:?}"
        ));
    }
    Ok(())
}

struct Trajectory<S> {
    start: S,
    true_start: S,
    /// Each step and the true state after it.
    steps: Vec<(Step<S>, S)>,
    /// The first step whose observation `state()` did not repeat.
    observation_mismatch: Option<(usize, String)>,
}

fn run<E: Env>(env: &mut E, seed: u64, actions: &[usize]) -> Trajectory<E::State> {
    let start = env.reset(Some(seed));
    let true_start = env.true_state();
    let mut observation_mismatch = (env.state() != start).then(|| {
        (
            0,
            format!("reset returned {start:?} but state() is {:?}", env.state()),
        )
    });
    let mut steps = Vec::with_capacity(actions.len());
    for (i, &a) in actions.iter().enumerate() {
        let step = env.step(a);
        if observation_mismatch.is_none() && env.state() != step.state {
            observation_mismatch = Some((
                i,
                format!(
                    "step returned observation {:?} but state() is {:?}",
                    step.state,
                    env.state()
                ),
            ));
        }
        steps.push((step, env.true_state()));
    }
    Trajectory {
        start,
        true_start,
        steps,
        observation_mismatch,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Encoding, Noise, PickPlace, RewardKind, State, Task};

    #[test]
    fn pick_place_passes_for_every_reward_and_encoding() {
        for (n, m) in [(1, 3), (2, 6), (3, 8)] {
            for reward in [RewardKind::Shaped, RewardKind::Sparse] {
                for encoding in [
                    Encoding::Raw,
                    Encoding::OneHot,
                    Encoding::OneHotSorted,
                    Encoding::Relational,
                ] {
                    let mut env = PickPlace::new(Task::new(n, m).unwrap(), reward, encoding);
                    let report = check_env(&mut env, CheckOptions::default()).unwrap();
                    assert_eq!(report.steps, 50 * 100);
                }
            }
        }
    }

    #[test]
    fn noisy_pick_place_passes_too() {
        let noises = [
            "grasp=0.3",
            "slip=0.3",
            "move=0.3",
            "push=0.3",
            "sensor=0.3",
            "grasp=0.1,slip=0.05,move=0.1,push=0.02,sensor=0.05",
            "grasp=1,slip=1,move=1,push=1,sensor=1",
        ];
        for (n, m) in [(1, 3), (2, 6), (3, 8)] {
            for text in noises {
                for reward in [RewardKind::Shaped, RewardKind::Sparse] {
                    let noise: Noise = text.parse().unwrap();
                    let task = Task::new(n, m).unwrap();
                    let mut env =
                        PickPlace::with_noise(task, reward, Encoding::OneHot, noise).unwrap();
                    let opts = CheckOptions {
                        episodes: 20,
                        steps: 100,
                    };
                    let report = check_env(&mut env, opts)
                        .unwrap_or_else(|e| panic!("({n},{m}) {text} {reward}: {e}"));
                    assert_eq!(report.steps, 20 * 100);
                }
            }
        }
    }

    /// A noisy environment that reports the outcomes of another (here noise-free) model.
    struct Misreporting {
        env: PickPlace,
        model: PickPlace,
    }

    impl Env for Misreporting {
        type State = State;
        fn num_actions(&self) -> usize {
            self.env.num_actions()
        }
        fn obs_len(&self) -> usize {
            self.env.obs_len()
        }
        fn reset(&mut self, seed: Option<u64>) -> State {
            self.env.reset(seed)
        }
        fn step(&mut self, action: usize) -> Step<State> {
            self.env.step(action)
        }
        fn state(&self) -> State {
            self.env.state()
        }
        fn outcomes(&self, s: &State, a: usize) -> Option<Vec<Outcome<State>>> {
            self.model.outcomes(s, a)
        }
        fn valid_actions(&self, state: &State, mask: &mut [bool]) {
            self.env.valid_actions(state, mask)
        }
        fn encode(&self, state: &State, out: &mut [f32]) {
            self.env.encode(state, out)
        }
    }

    impl GoalEnv for Misreporting {
        type Goal = <PickPlace as GoalEnv>::Goal;
        fn achieved_goal(&self, s: &State) -> Self::Goal {
            self.env.achieved_goal(s)
        }
        fn desired_goal(&self, s: &State) -> Self::Goal {
            self.env.desired_goal(s)
        }
        fn with_desired_goal(&self, s: &State, g: Self::Goal) -> State {
            self.env.with_desired_goal(s, g)
        }
        fn reward(&self, s: &State, a: usize, n: &State) -> f64 {
            self.env.reward(s, a, n)
        }
        fn is_done(&self, s: &State, a: usize, n: &State) -> bool {
            self.env.is_done(s, a, n)
        }
        fn goal_distance(&self, s: &State) -> u32 {
            self.env.goal_distance(s)
        }
    }

    #[test]
    fn a_sampler_outside_its_outcomes_fails() {
        let task = Task::new(2, 6).unwrap();
        let model = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let noisy = |text: &str| {
            PickPlace::with_noise(
                task,
                RewardKind::Shaped,
                Encoding::Raw,
                text.parse().unwrap(),
            )
            .unwrap()
        };
        let mut env = Misreporting {
            env: noisy("move=0.5"),
            model: model.clone(),
        };
        let err = check_env(&mut env, CheckOptions::default()).unwrap_err();
        assert!(
            err.to_string().contains("which is not among its outcomes"),
            "{err}"
        );
        // Pushes move objects after invalid actions too, which a noise-free model does not
        // allow; the reverse (a noisy model of a noise-free env) lists outcomes never drawn,
        // which is no contract breach.
        let mut env = Misreporting {
            env: noisy("push=0.5"),
            model: model.clone(),
        };
        assert!(check_env(&mut env, CheckOptions::default()).is_err());
        let mut env = Misreporting {
            env: model,
            model: noisy("push=0.5"),
        };
        assert!(check_env(&mut env, CheckOptions::default()).is_ok());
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
        fn goal_distance(&self, s: &State) -> u32 {
            self.0.goal_distance(s)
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
