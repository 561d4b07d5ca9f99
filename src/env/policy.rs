//! env::policy: the `Policy` trait, in the env stage so that everything above it (the planner,
//! the learner's greedy policy, evaluation, the CLI's `sim`) shares it without pulling in a
//! network, and the one policy that needs nothing but the environment: uniformly random actions.

use rand::Rng as _;

use super::Env;
use crate::seed;

/// Chooses actions in an environment's episodes.
///
/// A policy acts on an *observation* of the state, not on the state itself: today every
/// environment observes its state exactly (`obs` is the true state), while with sensor noise it
/// is a noisy reading of it, of the same type. `t` is the 0-based index of the step within the
/// episode (0 for the first action), which a finite-horizon policy needs. A runner calls
/// [`Policy::reset`] once at the start of every episode, before its first [`Policy::act`].
pub trait Policy<E: Env> {
    /// A new episode starts from observation `obs`: forget whatever was kept for the last one.
    /// Policies without per-episode state keep the default, which does nothing.
    fn reset(&mut self, _env: &E, _obs: &E::State) {}

    /// The action index to take at step `t` of the episode, having observed `obs`.
    fn act(&mut self, env: &E, obs: &E::State, t: u32) -> usize;
}

/// A uniformly random action, among the valid ones when `valid` is given (all when none is).
#[inline]
pub fn random_index(rng: &mut seed::Rng, num_actions: usize, valid: Option<&[bool]>) -> usize {
    if let Some(v) = valid {
        let count = v.iter().filter(|&&b| b).count();
        if count > 0 {
            let k = rng.random_range(0..count);
            return v
                .iter()
                .enumerate()
                .filter(|(_, b)| **b)
                .nth(k)
                .map(|(i, _)| i)
                .unwrap();
        }
    }
    rng.random_range(0..num_actions)
}

/// Uniformly random actions (the untrained agent), optionally among valid ones only. Its draws
/// run on across episodes: it keeps no per-episode state.
pub struct Random {
    rng: seed::Rng,
    valid_only: bool,
    valid: Vec<bool>,
}

impl Random {
    /// A random policy drawing from `rng`.
    pub fn new(rng: seed::Rng, valid_only: bool) -> Self {
        Random {
            rng,
            valid_only,
            valid: Vec::new(),
        }
    }
}

impl<E: Env> Policy<E> for Random {
    fn act(&mut self, env: &E, obs: &E::State, _t: u32) -> usize {
        let n = env.num_actions();
        if !self.valid_only {
            return self.rng.random_range(0..n);
        }
        self.valid.resize(n, false);
        env.valid_actions(obs, &mut self.valid);
        random_index(&mut self.rng, n, Some(&self.valid))
    }
}

/// How an agent sees an environment: its mask (none, the valid actions, or those and one no-op)
/// and its observation (the environment's encoding, and for a time-aware agent the fraction of
/// the step limit still left). Training, its replay memory and every greedy policy of the agent
/// see it through this one view.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AgentView {
    /// Actions that change nothing are masked out.
    pub mask_invalid: bool,
    /// With `mask_invalid`: the environment's no-op ([`Env::wait_action`]) stays open.
    pub keep_wait: bool,
    /// A time-aware agent's step limit T: the observation ends with (T − t)/T, and the step
    /// that reaches T ends the episode for its targets.
    pub time_limit: Option<u32>,
}

impl AgentView {
    /// The observation's length in `env`.
    pub fn obs_len<E: Env>(&self, env: &E) -> usize {
        env.obs_len() + self.time_limit.is_some() as usize
    }

    /// The observation of `state` after `t` steps of the episode into `out` (of
    /// [`AgentView::obs_len`]).
    pub fn encode<E: Env>(&self, env: &E, state: &E::State, t: u32, out: &mut [f32]) {
        let n = env.obs_len();
        env.encode(state, &mut out[..n]);
        if let Some(limit) = self.time_limit {
            out[n] = limit.saturating_sub(t) as f32 / limit as f32;
        }
    }

    /// The actions the agent may take in `state` into `mask`, when it masks at all (`None`:
    /// every action).
    pub fn mask<'m, E: Env>(
        &self,
        env: &E,
        state: &E::State,
        mask: &'m mut [bool],
    ) -> Option<&'m [bool]> {
        if !self.mask_invalid {
            return None;
        }
        env.valid_actions(state, mask);
        if self.keep_wait
            && let Some(a) = env.wait_action(state)
        {
            mask[a] = true;
        }
        Some(mask)
    }

    /// Whether the step to step index `next_t` ends the episode for the agent's targets: a
    /// time-aware agent's at its step limit.
    pub fn ends_at(&self, next_t: u32) -> bool {
        self.time_limit.is_some_and(|limit| next_t >= limit)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Encoding, PickPlace, RewardKind, Task};

    /// By hand: with one valid action out of three the draw can only be that one.
    #[test]
    fn random_respects_the_mask() {
        let mut rng = seed::stream(0, seed::Stream::Explore);
        for _ in 0..100 {
            assert_eq!(random_index(&mut rng, 3, Some(&[false, true, false])), 1);
        }
    }

    /// With `valid_only` every action the random policy picks changes the state.
    #[test]
    fn random_valid_only_picks_valid_actions() {
        let task = Task::new(2, 6).unwrap();
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let mut policy = Random::new(seed::stream(1, seed::Stream::Policy), true);
        let mut valid = vec![false; env.num_actions()];
        let mut state = env.reset(Some(3));
        for t in 0..200 {
            let a = policy.act(&env, &state, t);
            env.valid_actions(&state, &mut valid);
            assert!(valid[a], "step {t}: action {a} in {state:?}");
            state = env.step(a).state;
        }
    }
}
