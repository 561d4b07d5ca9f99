//! policy: how actions are chosen, shared by train/eval and the CLI's `sim`. A [`Policy`] acts on
//! an environment's state; the greedy one reads a Q-network from the learner stage.

use rand::Rng as _;

use crate::env::Env;
use crate::learner::dqn::argmax_where;
use crate::learner::qnet::Mlp;
use crate::seed;

/// Chooses an action index for `state` of `env`.
pub trait Policy<E: Env> {
    /// The action to take in `state`.
    fn act(&mut self, env: &E, state: &E::State) -> usize;
}

/// The best action by `q` among the valid ones when `valid` is given (all when none is valid);
/// the first on ties, as MATLAB's `max`.
#[inline]
pub fn greedy_index(q: &[f32], valid: Option<&[bool]>) -> usize {
    valid
        .and_then(|v| argmax_where(q, |i| v[i]))
        .or_else(|| argmax_where(q, |_| true))
        .expect("at least one action")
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

/// Greedy with respect to a Q-network, optionally masking invalid actions.
pub struct Greedy<'a> {
    net: &'a Mlp,
    mask_invalid: bool,
    obs: Vec<f32>,
    q: Vec<f32>,
    valid: Vec<bool>,
    scratch: [Vec<f32>; 2],
}

impl<'a> Greedy<'a> {
    /// The greedy policy of `net`.
    pub fn new(net: &'a Mlp, mask_invalid: bool) -> Self {
        Greedy {
            net,
            mask_invalid,
            obs: vec![0.0; net.inputs()],
            q: vec![0.0; net.outputs()],
            valid: vec![true; net.outputs()],
            scratch: [Vec::new(), Vec::new()],
        }
    }

    /// Q(state, ·).
    pub fn q_values<E: Env>(&mut self, env: &E, state: &E::State) -> &[f32] {
        env.encode(state, &mut self.obs);
        self.net
            .forward_one(&self.obs, &mut self.scratch, &mut self.q);
        &self.q
    }

    /// max over (valid) actions of Q(state, ·): MATLAB's "Episode Q0" at a start.
    pub fn max_q<E: Env>(&mut self, env: &E, state: &E::State) -> f32 {
        let a = self.act(env, state);
        self.q[a]
    }
}

impl<E: Env> Policy<E> for Greedy<'_> {
    fn act(&mut self, env: &E, state: &E::State) -> usize {
        self.q_values(env, state);
        if self.mask_invalid {
            env.valid_actions(state, &mut self.valid);
        }
        greedy_index(&self.q, self.mask_invalid.then_some(&self.valid[..]))
    }
}

/// Uniformly random actions (the untrained agent), optionally among valid ones only.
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
    fn act(&mut self, env: &E, state: &E::State) -> usize {
        let n = env.num_actions();
        if !self.valid_only {
            return self.rng.random_range(0..n);
        }
        self.valid.resize(n, false);
        env.valid_actions(state, &mut self.valid);
        random_index(&mut self.rng, n, Some(&self.valid))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn greedy_and_random_respect_the_mask() {
        let q = [5.0, 1.0, 3.0];
        assert_eq!(greedy_index(&q, None), 0);
        assert_eq!(greedy_index(&q, Some(&[false, true, true])), 2);
        assert_eq!(greedy_index(&q, Some(&[false, false, false])), 0);
        let mut rng = seed::stream(0, seed::Stream::Explore);
        for _ in 0..100 {
            assert_eq!(random_index(&mut rng, 3, Some(&[false, true, false])), 1);
        }
    }
}
