//! policy: the greedy policy of a learned critic, between learner and train/eval (it reads a
//! `Critic`). The `Policy` trait and the random policy live lower, in `env::policy`, so the planner
//! shares them without the learner; they are re-exported here so callers import every policy
//! from one place.

use crate::env::Env;
pub use crate::env::policy::{AgentView, Policy, Random, random_index};
use crate::learner::critic::{Critic, CriticScratch};
use crate::learner::dqn::argmax_where;

/// The best action by `q` among the valid ones when `valid` is given (all when none is valid);
/// the first on ties, as MATLAB's `max`.
#[inline]
pub fn greedy_index(q: &[f32], valid: Option<&[bool]>) -> usize {
    valid
        .and_then(|v| argmax_where(q, |i| v[i]))
        .or_else(|| argmax_where(q, |_| true))
        .expect("at least one action")
}

/// Greedy with respect to a Q-network, through an agent's view (its mask and observation). It
/// keeps no per-episode state.
pub struct Greedy<'a> {
    net: &'a Critic,
    view: AgentView,
    obs: Vec<f32>,
    q: Vec<f32>,
    valid: Vec<bool>,
    scratch: CriticScratch,
}

impl<'a> Greedy<'a> {
    /// The greedy policy of `net`, masking invalid actions when `mask_invalid` (and nothing
    /// else of a view).
    pub fn new(net: &'a Critic, mask_invalid: bool) -> Self {
        Greedy::with_view(
            net,
            AgentView {
                mask_invalid,
                ..AgentView::default()
            },
        )
    }

    /// The greedy policy of `net` through `view`.
    pub fn with_view(net: &'a Critic, view: AgentView) -> Self {
        Greedy {
            net,
            view,
            obs: vec![0.0; net.inputs()],
            q: vec![0.0; net.outputs()],
            valid: vec![true; net.outputs()],
            scratch: CriticScratch::default(),
        }
    }

    /// Q(obs, ·) after `t` steps of the episode.
    pub fn q_values<E: Env>(&mut self, env: &E, obs: &E::State, t: u32) -> &[f32] {
        self.view.encode(env, obs, t, &mut self.obs);
        self.net
            .forward_one(&self.obs, &mut self.scratch, &mut self.q);
        &self.q
    }

    /// max over the agent's actions of Q(obs, ·) at the episode's start: MATLAB's "Episode Q0".
    pub fn max_q<E: Env>(&mut self, env: &E, obs: &E::State) -> f32 {
        let a = self.choose(env, obs, 0);
        self.q[a]
    }

    fn choose<E: Env>(&mut self, env: &E, obs: &E::State, t: u32) -> usize {
        self.q_values(env, obs, t);
        let valid = self.view.mask(env, obs, &mut self.valid);
        greedy_index(&self.q, valid)
    }
}

impl<E: Env> Policy<E> for Greedy<'_> {
    fn act(&mut self, env: &E, obs: &E::State, t: u32) -> usize {
        self.choose(env, obs, t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// By hand: the largest of 5, 1, 3 is at 0; among indices 1 and 2 it is 3 at 2; with no
    /// valid action the mask is ignored.
    #[test]
    fn greedy_respects_the_mask() {
        let q = [5.0, 1.0, 3.0];
        assert_eq!(greedy_index(&q, None), 0);
        assert_eq!(greedy_index(&q, Some(&[false, true, true])), 2);
        assert_eq!(greedy_index(&q, Some(&[false, false, false])), 0);
    }
}
