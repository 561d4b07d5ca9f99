//! replay: the second stage of the flow (env → replay → learner). A fixed-capacity ring
//! buffer of encoded transitions, sampled uniformly into a reusable [`Batch`]. It knows
//! observations as f32 rows and nothing of the environment that made them.

pub mod hindsight;
pub mod prioritized;

use rand::Rng as _;
use serde::{Deserialize, Serialize};

use crate::seed;
use prioritized::{Priorities, StoredPriorities};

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
    /// The buffer slot each transition was drawn from (for the priorities' update).
    pub indices: Vec<usize>,
    /// Importance-sampling weight per transition (empty when the draw was uniform: every
    /// weight is 1).
    pub weights: Vec<f32>,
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

/// The ring buffer: once full, each push overwrites the oldest transition. A training
/// checkpoint stores its filled part ([`ReplayBuffer::stored`]), from which
/// [`ReplayBuffer::restore`] rebuilds it after checking it against the config.
#[derive(Clone, Debug, PartialEq)]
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
    /// The transitions' priorities (prioritized replay), `None` unless
    /// [`ReplayBuffer::prioritize`].
    priorities: Option<Priorities>,
}

/// A replay buffer as a training state stores it: its shape, count and write position, and the
/// filled part of each array as little-endian bytes, one byte string per array (written and
/// hashed in one piece each). A buffer that is not yet full holds its transitions at `0..len`
/// (its write position is `len`), so only those are stored: a run with a memory of 10⁷
/// transitions that has seen 300 stores 300.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredReplay {
    capacity: usize,
    obs_len: usize,
    num_actions: usize,
    keep_masks: bool,
    keep_discounts: bool,
    len: usize,
    head: usize,
    #[serde(with = "serde_bytes")]
    obs: Vec<u8>,
    #[serde(with = "serde_bytes")]
    next_obs: Vec<u8>,
    #[serde(with = "serde_bytes")]
    actions: Vec<u8>,
    #[serde(with = "serde_bytes")]
    rewards: Vec<u8>,
    #[serde(with = "serde_bytes")]
    terminated: Vec<u8>,
    #[serde(with = "serde_bytes")]
    next_valid: Vec<u8>,
    #[serde(with = "serde_bytes")]
    discounts: Vec<u8>,
    /// The priorities of the filled part (prioritized replay).
    priorities: Option<StoredPriorities>,
}

/// The little-endian bytes of `values`.
fn le_bytes<T: Copy, const N: usize>(values: &[T], bytes: fn(T) -> [u8; N]) -> Vec<u8> {
    let mut out = Vec::with_capacity(values.len() * N);
    for &v in values {
        out.extend_from_slice(&bytes(v));
    }
    out
}

/// `bytes` as `count` values of `N` bytes each into `out`, or an error naming `what` when it
/// holds another number of bytes.
fn from_le_bytes<T, const N: usize>(
    bytes: &[u8],
    out: &mut [T],
    what: &str,
    value: fn([u8; N]) -> Result<T, String>,
) -> Result<(), String> {
    if bytes.len() != out.len() * N {
        return Err(format!(
            "replay buffer holds {} bytes of {what}, expected {} ({} values)",
            bytes.len(),
            out.len() * N,
            out.len()
        ));
    }
    for (o, chunk) in out.iter_mut().zip(bytes.chunks_exact(N)) {
        *o = value(chunk.try_into().expect("chunks of N bytes"))?;
    }
    Ok(())
}

/// A stored flag: 0 or 1.
fn flag([b]: [u8; 1]) -> Result<bool, String> {
    match b {
        0 => Ok(false),
        1 => Ok(true),
        other => Err(format!(
            "replay buffer holds the flag byte {other}, expected 0 or 1"
        )),
    }
}

impl ReplayBuffer {
    /// The filled part of the buffer, for a training state (see [`StoredReplay`]).
    pub fn stored(&self) -> StoredReplay {
        let (n, d, a) = (self.len, self.obs_len, self.num_actions);
        let masks = if self.keep_masks { n * a } else { 0 };
        StoredReplay {
            capacity: self.capacity,
            obs_len: d,
            num_actions: a,
            keep_masks: self.keep_masks,
            keep_discounts: self.keeps_discounts(),
            len: n,
            head: self.head,
            obs: le_bytes(&self.obs[..n * d], f32::to_le_bytes),
            next_obs: le_bytes(&self.next_obs[..n * d], f32::to_le_bytes),
            actions: le_bytes(&self.actions[..n], u32::to_le_bytes),
            rewards: le_bytes(&self.rewards[..n], f32::to_le_bytes),
            terminated: le_bytes(&self.terminated[..n], |b| [b as u8]),
            next_valid: le_bytes(&self.next_valid[..masks], |b| [b as u8]),
            discounts: if self.keeps_discounts() {
                le_bytes(&self.discounts[..n], f32::to_le_bytes)
            } else {
                Vec::new()
            },
            priorities: self.priorities.as_ref().map(|p| p.stored(n)),
        }
    }

    /// The buffer a training state stored, for a run whose config makes buffers of these
    /// arguments (`priority_exponent`: α of a prioritized buffer): its shape is checked against
    /// them before anything is allocated (a state may come from anywhere), then its arrays,
    /// count, write position, actions ([`ReplayBuffer::check`]) and priorities. An error names
    /// the first problem.
    pub fn restore(
        stored: &StoredReplay,
        capacity: usize,
        obs_len: usize,
        num_actions: usize,
        keep_masks: bool,
        keep_discounts: bool,
        priority_exponent: Option<f64>,
    ) -> Result<ReplayBuffer, String> {
        let shape = (
            stored.capacity,
            stored.obs_len,
            stored.num_actions,
            stored.keep_masks,
            stored.keep_discounts,
        );
        let expected = (capacity, obs_len, num_actions, keep_masks, keep_discounts);
        if shape != expected {
            return Err(format!(
                "replay buffer of (capacity, observation length, actions, masks, discounts) \
                 {shape:?}, expected {expected:?}"
            ));
        }
        if stored.priorities.is_some() != priority_exponent.is_some() {
            return Err(format!(
                "replay buffer {} priorities, expected {} (agent.prioritized_replay)",
                if stored.priorities.is_some() {
                    "holds"
                } else {
                    "holds no"
                },
                if priority_exponent.is_some() {
                    "some"
                } else {
                    "none"
                },
            ));
        }
        let n = stored.len;
        if n > capacity || stored.head >= capacity || (n < capacity && stored.head != n) {
            return Err(format!(
                "replay buffer count {n} and write position {} do not fit its capacity \
                 {capacity}",
                stored.head
            ));
        }
        let mut buf = ReplayBuffer::new(capacity, obs_len, num_actions, keep_masks);
        if keep_discounts {
            buf.keep_discounts();
        }
        let f32_value = |b: [u8; 4]| Ok(f32::from_le_bytes(b));
        from_le_bytes(
            &stored.obs,
            &mut buf.obs[..n * obs_len],
            "observations",
            f32_value,
        )?;
        let next = &mut buf.next_obs[..n * obs_len];
        from_le_bytes(&stored.next_obs, next, "next observations", f32_value)?;
        from_le_bytes(&stored.actions, &mut buf.actions[..n], "actions", |b| {
            Ok(u32::from_le_bytes(b))
        })?;
        from_le_bytes(&stored.rewards, &mut buf.rewards[..n], "rewards", f32_value)?;
        from_le_bytes(
            &stored.terminated,
            &mut buf.terminated[..n],
            "termination flags",
            flag,
        )?;
        let masks = if keep_masks { n * num_actions } else { 0 };
        let valid = &mut buf.next_valid[..masks];
        from_le_bytes(&stored.next_valid, valid, "valid-action flags", flag)?;
        if keep_discounts {
            let discounts = &mut buf.discounts[..n];
            from_le_bytes(&stored.discounts, discounts, "discounts", f32_value)?;
        } else if !stored.discounts.is_empty() {
            return Err("replay buffer holds discounts, expected none".into());
        }
        (buf.len, buf.head) = (n, stored.head);
        buf.check(capacity, obs_len, num_actions, keep_masks, keep_discounts)?;
        if let (Some(p), Some(alpha)) = (&stored.priorities, priority_exponent) {
            buf.priorities = Some(Priorities::restore(p, capacity, n, alpha)?);
        }
        Ok(buf)
    }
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
            priorities: None,
        }
    }

    /// Makes the buffer draw by priority with exponent α (`rlPrioritizedReplayMemory`): see
    /// [`ReplayBuffer::sample_prioritized`]. Call before the first push.
    pub fn prioritize(&mut self, exponent: f64) {
        debug_assert!(self.is_empty());
        self.priorities = Some(Priorities::new(self.capacity, exponent));
    }

    /// Whether the buffer draws by priority.
    pub fn is_prioritized(&self) -> bool {
        self.priorities.is_some()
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
        if let Some(p) = &mut self.priorities {
            p.insert(i);
        }
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Fills `batch` with `size` transitions drawn uniformly, with replacement, from those
    /// held. Reuses `batch`'s allocations.
    pub fn sample(&self, size: usize, rng: &mut seed::Rng, batch: &mut Batch) {
        assert!(!self.is_empty(), "sampling from an empty replay buffer");
        batch.indices.clear();
        batch.weights.clear();
        for _ in 0..size {
            batch.indices.push(rng.random_range(0..self.len));
        }
        self.fill(batch);
    }

    /// Fills `batch` with `size` transitions drawn by priority (stratified, with replacement)
    /// and their importance-sampling weights for exponent `beta` (see
    /// [`prioritized::PrioritizedConfig`]). Reuses `batch`'s allocations.
    ///
    /// # Panics
    /// If the buffer is empty or does not draw by priority.
    pub fn sample_prioritized(
        &self,
        size: usize,
        beta: f64,
        rng: &mut seed::Rng,
        batch: &mut Batch,
    ) {
        assert!(!self.is_empty(), "sampling from an empty replay buffer");
        let p = self
            .priorities
            .as_ref()
            .expect("sample_prioritized on a buffer without priorities");
        p.sample(
            self.len,
            size,
            beta,
            rng,
            &mut batch.indices,
            &mut batch.weights,
        );
        self.fill(batch);
    }

    /// The transitions of `batch`'s last draw had these TD errors (one per transition, in
    /// order): their new priorities. Nothing for a buffer that does not draw by priority.
    pub fn update_priorities(&mut self, batch: &Batch, td_errors: &[f32]) {
        if let Some(p) = &mut self.priorities {
            debug_assert_eq!(batch.indices.len(), td_errors.len());
            for (&i, &e) in batch.indices.iter().zip(td_errors) {
                p.update(i, e);
            }
        }
    }

    /// Copies the transitions at `batch.indices` into `batch`'s other parts.
    fn fill(&self, batch: &mut Batch) {
        let d = self.obs_len;
        let size = batch.indices.len();
        batch.size = size;
        batch.x.resize(2 * size * d, 0.0);
        batch.actions.clear();
        batch.rewards.clear();
        batch.terminated.clear();
        batch.next_valid.clear();
        batch.discounts.clear();
        let (obs_rows, next_rows) = batch.x.split_at_mut(size * d);
        for (k, &i) in batch.indices.iter().enumerate() {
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

    /// A buffer of `capacity` with masks and discounts after `pushes` distinct transitions.
    fn filled(capacity: usize, pushes: usize) -> ReplayBuffer {
        let mut buf = ReplayBuffer::new(capacity, 2, 3, true);
        buf.keep_discounts();
        for k in 0..pushes {
            let (o, n) = ([k as f32, 0.5], [k as f32 + 1.0, -0.5]);
            let mask = [k % 2 == 0, true, k % 3 == 0];
            buf.push(TransitionRef {
                obs: &o,
                action: k % 3,
                reward: -(k as f32),
                next_obs: &n,
                terminated: k % 4 == 0,
                next_valid: Some(&mask),
                discount: Some(0.5 + k as f32),
            });
        }
        buf
    }

    /// The stored form holds the filled part only (3 of 8 transitions: 3 · 2 observations of
    /// 4 bytes) and restores to the same buffer, partial or full and wrapped around.
    #[test]
    fn a_stored_buffer_holds_its_filled_part_and_restores_to_itself() {
        for pushes in [0, 3, 8, 11] {
            let buf = filled(8, pushes);
            let stored = buf.stored();
            assert_eq!(stored.obs.len(), 4 * 2 * pushes.min(8), "{pushes}");
            let back = ReplayBuffer::restore(&stored, 8, 2, 3, true, true, None).unwrap();
            assert_eq!(back, buf, "{pushes} pushes");
        }
    }

    /// A stored buffer of another shape is refused before anything is allocated (a capacity of
    /// 2⁶⁰ would not fit in memory); so are cut arrays, a flag byte that is not 0 or 1, and a
    /// write position that does not fit.
    #[test]
    fn a_stored_buffer_that_does_not_fit_is_refused_by_name() {
        let good = filled(8, 5).stored();
        let mut huge = good.clone();
        huge.capacity = 1 << 60;
        let e = ReplayBuffer::restore(&huge, 8, 2, 3, true, true, None).unwrap_err();
        assert!(e.contains("expected (8, 2, 3, true, true)"), "{e}");
        let e = ReplayBuffer::restore(&good, 8, 2, 3, true, false, None).unwrap_err();
        assert!(e.contains("discounts"), "{e}");
        let mut cut = good.clone();
        cut.rewards.pop();
        let e = ReplayBuffer::restore(&cut, 8, 2, 3, true, true, None).unwrap_err();
        assert!(
            e.contains("19 bytes of rewards, expected 20 (5 values)"),
            "{e}"
        );
        let mut flag = good.clone();
        flag.terminated[1] = 2;
        let e = ReplayBuffer::restore(&flag, 8, 2, 3, true, true, None).unwrap_err();
        assert!(e.contains("flag byte 2"), "{e}");
        let mut head = good;
        head.head = 2;
        let e = ReplayBuffer::restore(&head, 8, 2, 3, true, true, None).unwrap_err();
        assert!(e.contains("write position 2"), "{e}");
    }

    /// A prioritized buffer stores its priorities with its transitions and restores to itself
    /// (after updates, wrapped around); a state with priorities is refused by a config without
    /// them, and the other way round. The draw lands on the slot whose TD error dwarfs the rest.
    #[test]
    fn a_prioritized_buffer_restores_its_priorities() {
        let mut buf = ReplayBuffer::new(8, 2, 3, true);
        buf.keep_discounts();
        buf.prioritize(1.0);
        push_n(&mut buf, 0, 5);
        let mut batch = Batch::default();
        let mut rng = seed::stream(3, seed::Stream::Replay);
        buf.sample_prioritized(4, 0.5, &mut rng, &mut batch);
        assert_eq!(batch.weights.len(), 4);
        let mut errors = vec![1e-3; 4];
        errors[0] = 1e6;
        buf.update_priorities(&batch, &errors);
        let hot = batch.indices[0];
        push_n(&mut buf, 5, 11);
        let stored = buf.stored();
        let back = ReplayBuffer::restore(&stored, 8, 2, 3, true, true, Some(1.0)).unwrap();
        assert_eq!(back, buf);
        let e = ReplayBuffer::restore(&stored, 8, 2, 3, true, true, None).unwrap_err();
        assert!(e.contains("holds priorities, expected none"), "{e}");
        let plain = filled(8, 5).stored();
        let e = ReplayBuffer::restore(&plain, 8, 2, 3, true, true, Some(0.6)).unwrap_err();
        assert!(e.contains("holds no priorities, expected some"), "{e}");
        // The six new transitions (slots 5, 6, 7, 0, 1, 2) got the largest priority, 10⁶; of
        // slots 3 and 4, `hot` has it too and the other one at most 1: a share of 1 in 6·10⁶,
        // which 64 draws (of this seeded stream) miss.
        buf.sample_prioritized(64, 1.0, &mut rng, &mut batch);
        let low: Vec<usize> = [3, 4].into_iter().filter(|&i| i != hot).collect();
        assert!(
            batch.indices.iter().all(|i| !low.contains(i)),
            "{:?} drew a low-priority slot of {low:?}",
            batch.indices
        );
    }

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
