//! env: the first stage of the flow (env → replay → learner → train/eval → optimum → run →
//! session → report/monitor → cli).
//! The `Env` trait, the goal view hindsight replay relabels through, the time limit, and the
//! environments themselves. Nothing here knows of networks or files.
//!
//! Actions are 0-based indices inside the crate (`index = lesson action − 1`); the lesson's
//! 1-based numbering is used at every outside edge (CLI, files, protocol).
//!
//! An environment may be noisy ([`noise`]): then [`Env::reset`], [`Env::step`] and
//! [`Env::state`] give the *observation*, [`Env::true_state`] the state that drives the dynamics
//! and the reward, and [`Env::outcomes`] every true next state a step can reach, with its
//! probability. Without sensor noise the observation is the true state; without any noise every
//! step has one outcome.

pub mod belief;
pub mod bit_flip;
pub mod check;
pub mod curriculum;
pub mod entities;
pub mod noise;
pub mod pick_place;
pub mod policy;

pub use bit_flip::BitFlip;
pub use noise::Noise;
pub use pick_place::{Action, Encoding, PickPlace, RewardKind, State, Task};

use std::fmt::Debug;

/// What one step returns, Gymnasium-style: `terminated` (the task is solved; do not bootstrap)
/// and `truncated` (cut by a time limit; the value of `state` still counts) are kept apart.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step<S> {
    /// The observation after the action: the state, unless the environment has sensor noise.
    pub state: S,
    /// The reward of the true transition (true state before, action, true state after).
    pub reward: f64,
    /// The episode ended because the goal was reached: computed on the true state after.
    pub terminated: bool,
    /// The episode was cut by a time limit without reaching the goal.
    pub truncated: bool,
}

/// One possible true next state of a step and its probability.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome<S> {
    /// The next state.
    pub state: S,
    /// Its probability, in (0, 1]; the outcomes of one (state, action) sum to 1 within 1e-12.
    pub probability: f64,
}

/// An episodic environment with a finite set of actions `0..num_actions()`.
pub trait Env {
    /// The full, copyable state (the observation is an encoding of it; an observation is a
    /// state too, which under sensor noise may differ from the true one).
    type State: Copy + PartialEq + Debug;

    /// Number of actions; valid indices are `0..num_actions()`.
    fn num_actions(&self) -> usize;

    /// Length of the encoded observation written by [`Env::encode`].
    fn obs_len(&self) -> usize;

    /// Starts an episode and returns its first observation. `Some(seed)` reseeds the
    /// environment's generator first, so the same seed always gives the same start (and, in a
    /// noisy environment, the same episode for the same actions); `None` draws the next start
    /// from the current generator.
    fn reset(&mut self, seed: Option<u64>) -> Self::State;

    /// Applies action index `action` (`< num_actions()`, else panics: edges validate first).
    fn step(&mut self, action: usize) -> Step<Self::State>;

    /// The current observation (the state, without sensor noise): what policies see.
    fn state(&self) -> Self::State;

    /// The current true state, which drives the dynamics, the reward and termination. The
    /// default is [`Env::state`], right for every environment without sensor noise.
    fn true_state(&self) -> Self::State {
        self.state()
    }

    /// Every true next state `step` can reach from true state `state` with `action`, each with
    /// its probability, when the environment can enumerate them (`step` then samples from
    /// exactly these); `None` (the default) when it cannot.
    fn outcomes(&self, _state: &Self::State, _action: usize) -> Option<Vec<Outcome<Self::State>>> {
        None
    }

    /// Writes into `mask` (length `num_actions()`) which actions change `state`. An action
    /// marked invalid has no effect of its own: it leaves the state unchanged, but for an
    /// external disturbance that does not depend on the action (PickPlace's push noise).
    fn valid_actions(&self, state: &Self::State, mask: &mut [bool]);

    /// An action that leaves `state` as it is — waiting, for an agent whose mask keeps one —
    /// if the environment has one (the default: none).
    fn wait_action(&self, _state: &Self::State) -> Option<usize> {
        None
    }

    /// Writes the network observation of `state` into `out` (length `obs_len()`).
    fn encode(&self, state: &Self::State, out: &mut [f32]);

    /// The environment's own random generator, from which resets without a seed and noise
    /// draw: what a training checkpoint saves and restores so that a resumed run sees the same
    /// episodes. `None` (the default) for an environment without one.
    fn generator(&mut self) -> Option<&mut crate::seed::Rng> {
        None
    }

    /// Starts an episode from `start`, a start of the lesson's task, observed exactly and
    /// drawing nothing (training replays the starts it prioritises this way); its first
    /// observation, or `None` (the default) for an environment that is not the lesson's task.
    fn reset_to(&mut self, _start: &pick_place::State) -> Option<Self::State> {
        None
    }

    /// The curriculum this environment is (`training.curriculum`: the training loop moves it
    /// on when the evaluator says so), or `None` (the default) for any other environment.
    fn as_curriculum(&mut self) -> Option<&mut curriculum::Curriculum> {
        None
    }
}

/// The goal view hindsight replay needs (MATLAB's `GoalConditionInfo` plus the reward and
/// is-done functions), all pure functions of their arguments.
pub trait GoalEnv: Env {
    /// An achieved or desired goal.
    type Goal: Copy + PartialEq + Debug;

    /// The goal `state` has achieved (PickPlace: `objects_pos`).
    fn achieved_goal(&self, state: &Self::State) -> Self::Goal;

    /// The goal `state` asks for (PickPlace: `target_pos`).
    fn desired_goal(&self, state: &Self::State) -> Self::Goal;

    /// `state` with its desired goal replaced by `goal`.
    fn with_desired_goal(&self, state: &Self::State, goal: Self::Goal) -> Self::State;

    /// The reward of (state, action, next) — the same function `step` uses.
    fn reward(&self, state: &Self::State, action: usize, next: &Self::State) -> f64;

    /// Whether `next` solves the task — the same function `step` uses for `terminated`.
    fn is_done(&self, state: &Self::State, action: usize, next: &Self::State) -> bool;

    /// How far `state` is from its desired goal (PickPlace: the objects not on their targets,
    /// a carried one included; bit flip: the bits that differ): the unit of potential-based
    /// reward shaping's Φ(s) = −k · distance.
    fn goal_distance(&self, state: &Self::State) -> u32;

    /// Whether an achieved goal is one the task could ask for (PickPlace: no object carried).
    /// Hindsight relabelling skips the others unless told to keep them.
    fn is_valid_goal(&self, _goal: &Self::Goal) -> bool {
        true
    }
}

/// Gymnasium's `TimeLimit`: truncates an episode after `max_steps` steps. A step that reaches
/// the goal is `terminated`, never also `truncated`; one that reaches the limit without the goal
/// is `truncated`, never `terminated`. Stepping past the limit is allowed and stays truncated.
#[derive(Clone, Debug)]
pub struct TimeLimit<E> {
    /// The wrapped environment.
    pub env: E,
    /// Steps after which an episode is truncated.
    pub max_steps: u32,
    elapsed: u32,
}

impl<E: Env> TimeLimit<E> {
    /// Wraps `env`; an episode is truncated after `max_steps` steps.
    pub fn new(env: E, max_steps: u32) -> Self {
        TimeLimit {
            env,
            max_steps,
            elapsed: 0,
        }
    }

    /// Steps taken since the last reset.
    pub fn elapsed(&self) -> u32 {
        self.elapsed
    }

    /// Sets the steps taken (a restored copy of an episode in progress).
    pub fn set_elapsed(&mut self, elapsed: u32) {
        self.elapsed = elapsed;
    }
}

impl<E: Env> Env for TimeLimit<E> {
    type State = E::State;

    fn num_actions(&self) -> usize {
        self.env.num_actions()
    }
    fn obs_len(&self) -> usize {
        self.env.obs_len()
    }
    fn reset(&mut self, seed: Option<u64>) -> Self::State {
        self.elapsed = 0;
        self.env.reset(seed)
    }
    fn step(&mut self, action: usize) -> Step<Self::State> {
        let mut step = self.env.step(action);
        self.elapsed = self.elapsed.saturating_add(1);
        step.truncated = !step.terminated && self.elapsed >= self.max_steps;
        step
    }
    fn state(&self) -> Self::State {
        self.env.state()
    }
    fn true_state(&self) -> Self::State {
        self.env.true_state()
    }
    fn outcomes(&self, state: &Self::State, action: usize) -> Option<Vec<Outcome<Self::State>>> {
        self.env.outcomes(state, action)
    }
    fn valid_actions(&self, state: &Self::State, mask: &mut [bool]) {
        self.env.valid_actions(state, mask)
    }
    fn wait_action(&self, state: &Self::State) -> Option<usize> {
        self.env.wait_action(state)
    }
    fn encode(&self, state: &Self::State, out: &mut [f32]) {
        self.env.encode(state, out)
    }
    fn generator(&mut self) -> Option<&mut crate::seed::Rng> {
        self.env.generator()
    }
    fn reset_to(&mut self, start: &pick_place::State) -> Option<Self::State> {
        let first = self.env.reset_to(start)?;
        self.elapsed = 0;
        Some(first)
    }
    fn as_curriculum(&mut self) -> Option<&mut curriculum::Curriculum> {
        self.env.as_curriculum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_limit_truncates_and_never_terminates_on_the_cut() {
        let task = Task::new(2, 6).unwrap();
        let mut env = TimeLimit::new(PickPlace::new(task, RewardKind::Shaped, Encoding::Raw), 3);
        let start = env.reset(Some(5));
        // Moving to the arm's own location is always a no-op, never solving the task.
        let stay = Action::MoveTo(start.arm_pos).index();
        let flags: Vec<(bool, bool)> = (0..4)
            .map(|_| {
                let s = env.step(stay);
                (s.terminated, s.truncated)
            })
            .collect();
        assert_eq!(
            flags,
            [(false, false), (false, false), (false, true), (false, true)]
        );
        env.reset(None);
        assert_eq!(env.elapsed(), 0);
    }
}
