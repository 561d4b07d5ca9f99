//! replay: the second stage of the flow (env → replay → learner). A fixed-capacity ring
//! buffer of encoded transitions, sampled uniformly into a reusable [`Batch`]. It knows
//! observations as f32 rows and nothing of the environment that made them.

pub mod hindsight;

use rand::Rng as _;
use serde::{Deserialize, Serialize};

use crate::seed;

/// One transition to store, borrowed.
#[derive(Clone, Copy, Debug)]
pub struct TransitionRef<'a> {
    /// Encoded observation of s.
    pub obs: &'a [f32],
    /// Action index taken in s.
    pub action: usize,
    /// Reward of (s, a, s').
    pub reward: f32,
    /// Encoded observation of s'.
    pub next_obs: &'a [f32],
    /// s' solved the task: the target does not bootstrap from it. (A time-limit cut is not
    /// termination and bootstraps as usual.)
    pub terminated: bool,
    /// Valid actions in s', when the buffer keeps them (action masking).
    pub next_valid: Option<&'a [bool]>,
    /// The discount of the bootstrapped term, γᵏ for a k-step transition, when the buffer
    /// keeps discounts (n-step returns); `None` otherwise (the learner's γ applies).
    pub discount: Option<f32>,
}

/// A sampled mini-batch, laid out for the learner: `x` holds the `size` observations of s
/// followed by the `size` observations of s', so one forward pass can cover both.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// Number of transitions.
    pub size: usize,
    /// `2 · size` rows of `obs_len`: s rows, then s' rows.
    pub x: Vec<f32>,
    /// Action index per transition.
    pub actions: Vec<usize>,
    /// Reward per transition.
    pub rewards: Vec<f32>,
    /// Termination flag per transition.
    pub terminated: Vec<bool>,
    /// `size` rows of `num_actions` valid flags for s' (empty when masks are not kept).
    pub next_valid: Vec<bool>,
    /// Discount of the bootstrapped term per transition (empty when discounts are not kept:
    /// every transition is one step and the learner's γ applies).
    pub discounts: Vec<f32>,
}

impl Batch {
    /// The observations of s (`size × obs_len`).
    pub fn obs(&self) -> &[f32] {
        &self.x[..self.x.len() / 2]
    }

    /// The observations of s' (`size × obs_len`).
    pub fn next_obs(&self) -> &[f32] {
        &self.x[self.x.len() / 2..]
    }
}

/// The ring buffer: once full, each push overwrites the oldest transition. It serialises whole
/// (contents and write position) for a training checkpoint; [`ReplayBuffer::check`] verifies a
/// deserialised one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_len: usize,
    num_actions: usize,
    keep_masks: bool,
    len: usize,
    head: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<u32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    next_valid: Vec<bool>,
    /// Per-transition discounts (n-step returns), empty unless [`ReplayBuffer::keep_discounts`].
    discounts: Vec<f32>,
}

impl ReplayBuffer {
    /// A buffer of `capacity` transitions of `obs_len`-long observations; with `keep_masks`
    /// it also keeps each s' valid-action mask (`num_actions` flags).
    pub fn new(capacity: usize, obs_len: usize, num_actions: usize, keep_masks: bool) -> Self {
        assert!(capacity > 0, "replay capacity must be positive");
        ReplayBuffer {
            capacity,
            obs_len,
            num_actions,
            keep_masks,
            len: 0,
            head: 0,
            obs: vec![0.0; capacity * obs_len],
            next_obs: vec![0.0; capacity * obs_len],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminated: vec![false; capacity],
            next_valid: vec![
                false;
                if keep_masks {
                    capacity * num_actions
                } else {
                    0
                }
            ],
            discounts: Vec::new(),
        }
    }

    /// Makes the buffer keep a discount per transition (for n-step returns, whose bootstrapped
    /// term is discounted by γᵏ, k ≤ n). Call before the first push.
    pub fn keep_discounts(&mut self) {
        debug_assert!(self.is_empty());
        self.discounts = vec![0.0; self.capacity];
    }

    /// Whether the buffer keeps per-transition discounts.
    pub fn keeps_discounts(&self) -> bool {
        !self.discounts.is_empty()
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is held yet.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Most transitions held at once.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Checks that a buffer read from a checkpoint is one [`ReplayBuffer::new`] would make with
    /// these arguments and pushes of actions below `num_actions` could fill: its fields, the
    /// lengths of its arrays, its count and write position. An error names the first problem.
    pub fn check(
        &self,
        capacity: usize,
        obs_len: usize,
        num_actions: usize,
        keep_masks: bool,
        keep_discounts: bool,
    ) -> Result<(), String> {
        let shape = (
            self.capacity,
            self.obs_len,
            self.num_actions,
            self.keep_masks,
        );
        if shape != (capacity, obs_len, num_actions, keep_masks) {
            return Err(format!(
                "replay buffer of (capacity, observation length, actions, masks) {shape:?}, \
                 expected {:?}",
                (capacity, obs_len, num_actions, keep_masks)
            ));
        }
        let masks = if keep_masks {
            capacity * num_actions
        } else {
            0
        };
        for (name, got, expected) in [
            ("observations", self.obs.len(), capacity * obs_len),
            ("next observations", self.next_obs.len(), capacity * obs_len),
            ("actions", self.actions.len(), capacity),
            ("rewards", self.rewards.len(), capacity),
            ("termination flags", self.terminated.len(), capacity),
            ("valid-action flags", self.next_valid.len(), masks),
            (
                "discounts (n-step returns)",
                self.discounts.len(),
                if keep_discounts { capacity } else { 0 },
            ),
        ] {
            if got != expected {
                return Err(format!(
                    "replay buffer holds {got} {name}, expected {expected}"
                ));
            }
        }
        if self.len > capacity
            || self.head >= capacity
            || (self.len < capacity && self.head != self.len)
        {
            return Err(format!(
                "replay buffer count {} and write position {} do not fit its capacity {capacity}",
                self.len, self.head
            ));
        }
        if let Some(a) = self.actions[..self.len]
            .iter()
            .find(|&&a| a as usize >= num_actions)
        {
            return Err(format!(
                "replay buffer holds action index {a}, expected below {num_actions}"
            ));
        }
        Ok(())
    }

    /// Stores `t`, overwriting the oldest transition when full.
    pub fn push(&mut self, t: TransitionRef<'_>) {
        debug_assert_eq!(t.obs.len(), self.obs_len);
        debug_assert_eq!(t.next_obs.len(), self.obs_len);
        let i = self.head;
        let rows = i * self.obs_len..(i + 1) * self.obs_len;
        self.obs[rows.clone()].copy_from_slice(t.obs);
        self.next_obs[rows].copy_from_slice(t.next_obs);
        self.actions[i] = t.action as u32;
        self.rewards[i] = t.reward;
        self.terminated[i] = t.terminated;
        if self.keep_masks {
            let mask = t.next_valid.expect("this buffer keeps valid-action masks");
            self.next_valid[i * self.num_actions..(i + 1) * self.num_actions].copy_from_slice(mask);
        }
        if let Some(d) = self.discounts.get_mut(i) {
            *d = t.discount.expect("this buffer keeps discounts");
        }
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Fills `batch` with `size` transitions drawn uniformly, with replacement, from those
    /// held. Reuses `batch`'s allocations.
    pub fn sample(&self, size: usize, rng: &mut seed::Rng, batch: &mut Batch) {
        assert!(!self.is_empty(), "sampling from an empty replay buffer");
        let d = self.obs_len;
        batch.size = size;
        batch.x.resize(2 * size * d, 0.0);
        batch.actions.clear();
        batch.rewards.clear();
        batch.terminated.clear();
        batch.next_valid.clear();
        batch.discounts.clear();
        let (obs_rows, next_rows) = batch.x.split_at_mut(size * d);
        for k in 0..size {
            let i = rng.random_range(0..self.len);
            obs_rows[k * d..(k + 1) * d].copy_from_slice(&self.obs[i * d..(i + 1) * d]);
            next_rows[k * d..(k + 1) * d].copy_from_slice(&self.next_obs[i * d..(i + 1) * d]);
            batch.actions.push(self.actions[i] as usize);
            batch.rewards.push(self.rewards[i]);
            batch.terminated.push(self.terminated[i]);
            if self.keep_masks {
                let a = self.num_actions;
                batch
                    .next_valid
                    .extend_from_slice(&self.next_valid[i * a..(i + 1) * a]);
            }
            if let Some(&d) = self.discounts.get(i) {
                batch.discounts.push(d);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn push_n(buf: &mut ReplayBuffer, from: usize, to: usize) {
        for k in from..to {
            let v = [k as f32, -(k as f32)];
            let next = [k as f32 + 0.5, 0.0];
            let mask = [k % 2 == 0, true, false];
            buf.push(TransitionRef {
                obs: &v,
                action: k % 3,
                reward: k as f32,
                next_obs: &next,
                terminated: k % 5 == 0,
                next_valid: Some(&mask),
                discount: buf.keeps_discounts().then_some(0.5 + k as f32),
            });
        }
    }

    #[test]
    fn push_overwrites_when_full() {
        let mut buf = ReplayBuffer::new(4, 2, 3, true);
        push_n(&mut buf, 0, 6);
        assert_eq!(buf.len(), 4);
        // Transitions 0 and 1 were overwritten by 4 and 5; 2..6 remain.
        let mut held: Vec<f32> = buf.rewards.clone();
        held.sort_by(f32::total_cmp);
        assert_eq!(held, [2.0, 3.0, 4.0, 5.0]);
    }

    #[test]
    fn samples_keep_each_transition_whole_and_come_only_from_held_ones() {
        let mut buf = ReplayBuffer::new(8, 2, 3, true);
        push_n(&mut buf, 0, 5);
        let mut batch = Batch::default();
        let mut rng = seed::stream(0, seed::Stream::Replay);
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..50 {
            buf.sample(4, &mut rng, &mut batch);
            assert_eq!(batch.x.len(), 2 * 4 * 2);
            for j in 0..4 {
                let k = batch.rewards[j];
                seen.insert(k as usize);
                assert_eq!(&batch.obs()[2 * j..2 * j + 2], &[k, -k]);
                assert_eq!(&batch.next_obs()[2 * j..2 * j + 2], &[k + 0.5, 0.0]);
                assert_eq!(batch.actions[j], k as usize % 3);
                assert_eq!(batch.terminated[j], (k as usize).is_multiple_of(5));
                assert_eq!(batch.next_valid[3 * j], (k as usize).is_multiple_of(2));
            }
        }
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), [0, 1, 2, 3, 4]);
    }

    #[test]
    fn kept_discounts_travel_with_their_transitions() {
        let mut buf = ReplayBuffer::new(8, 2, 3, true);
        buf.keep_discounts();
        push_n(&mut buf, 0, 5);
        let mut batch = Batch::default();
        buf.sample(16, &mut seed::stream(3, seed::Stream::Replay), &mut batch);
        assert_eq!(batch.discounts.len(), 16);
        for (r, d) in batch.rewards.iter().zip(&batch.discounts) {
            assert_eq!(*d, 0.5 + r);
        }
        let mut plain = ReplayBuffer::new(8, 2, 3, true);
        push_n(&mut plain, 0, 5);
        plain.sample(4, &mut seed::stream(3, seed::Stream::Replay), &mut batch);
        assert!(batch.discounts.is_empty());
    }

    #[test]
    fn sampling_is_reproducible_from_the_seed() {
        let mut buf = ReplayBuffer::new(16, 2, 3, false);
        push_n(&mut buf, 0, 16);
        let draw = |seed| {
            let mut b = Batch::default();
            buf.sample(8, &mut seed::stream(seed, seed::Stream::Replay), &mut b);
            b.rewards
        };
        assert_eq!(draw(1), draw(1));
        assert_ne!(draw(1), draw(2));
    }
}
