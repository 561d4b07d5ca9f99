//! replay › prioritized: MATLAB's `rlPrioritizedReplayMemory` (Schaul et al., "Prioritized
//! Experience Replay", 2016, proportional variant) as a part of the replay buffer — a sum tree
//! over the transitions' priorities, stratified sampling from it, importance-sampling weights
//! with an exponent annealed to 1, and the priorities' update from the learner's TD errors.

use rand::Rng as _;
use serde::{Deserialize, Serialize};

use crate::seed;

/// `rlPrioritizedReplayMemory`'s options. A transition i of priority pᵢ = |δᵢ| + ε (its last
/// TD error; a new one gets the largest priority seen so far) is drawn with probability
/// P(i) = pᵢ^α / Σⱼ pⱼ^α, and its loss is weighted by wᵢ = (N · P(i))^(−β) / maxₖ wₖ (the
/// maximum over the mini-batch), with β annealed linearly from its initial value to 1 over
/// `num_annealing_steps` mini-batches.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PrioritizedConfig {
    /// `PriorityExponent` α, 0 (uniform) to 1.
    pub priority_exponent: f64,
    /// `InitialImportanceSamplingExponent` β₀, 0 to 1.
    pub initial_importance_sampling_exponent: f64,
    /// `NumAnnealingSteps`: mini-batches over which β rises from β₀ to 1.
    pub num_annealing_steps: u64,
}

impl Default for PrioritizedConfig {
    /// MATLAB's defaults.
    fn default() -> Self {
        PrioritizedConfig {
            priority_exponent: 0.6,
            initial_importance_sampling_exponent: 0.4,
            num_annealing_steps: 1_000_000,
        }
    }
}

impl PrioritizedConfig {
    /// β for the mini-batch drawn after `batches` earlier ones: β₀ + (1 − β₀) · batches / K,
    /// at most 1.
    pub fn importance_sampling_exponent(&self, batches: u64) -> f64 {
        let b0 = self.initial_importance_sampling_exponent;
        let progress = (batches as f64 / self.num_annealing_steps.max(1) as f64).min(1.0);
        b0 + (1.0 - b0) * progress
    }
}

/// Added to every |δ| so that no transition's probability falls to 0 (ours: MATLAB does not say
/// what it adds).
pub const PRIORITY_EPSILON: f64 = 1e-6;

/// A sum tree over `capacity` leaves: each inner node holds the sum of its two children, so the
/// total is the root and a draw descends in O(log n). Every node is recomputed from its children
/// (never adjusted by a difference), so a tree is a function of its leaves alone, bit for bit,
/// whatever order they were set in.
#[derive(Clone, Debug, PartialEq)]
struct SumTree {
    /// Leaves: the smallest power of two ≥ capacity.
    leaves: usize,
    /// `2 · leaves` nodes, 1-based heap order (node 1 the root, leaf i at `leaves + i`).
    nodes: Vec<f64>,
}

impl SumTree {
    fn new(capacity: usize) -> SumTree {
        let leaves = capacity.next_power_of_two();
        SumTree {
            leaves,
            nodes: vec![0.0; 2 * leaves],
        }
    }

    fn total(&self) -> f64 {
        self.nodes[1]
    }

    fn leaf(&self, i: usize) -> f64 {
        self.nodes[self.leaves + i]
    }

    fn set(&mut self, i: usize, value: f64) {
        let mut node = self.leaves + i;
        self.nodes[node] = value;
        while node > 1 {
            node /= 2;
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1];
        }
    }

    /// The leaf whose share of the total covers `u` (0 ≤ u < total): left subtrees first. A
    /// descent never enters a subtree whose sum is 0, so rounding cannot pick an empty leaf.
    fn find(&self, mut u: f64) -> usize {
        let mut node = 1;
        while node < self.leaves {
            let (left, right) = (self.nodes[2 * node], self.nodes[2 * node + 1]);
            node = if u < left || right <= 0.0 {
                2 * node
            } else {
                u -= left;
                2 * node + 1
            };
        }
        node - self.leaves
    }
}

/// The priorities of a replay buffer's transitions (slot i of the ring is leaf i).
#[derive(Clone, Debug, PartialEq)]
pub struct Priorities {
    /// α.
    exponent: f64,
    /// pᵢ^α per slot (0 for empty ones).
    tree: SumTree,
    /// The largest pᵢ seen so far (1 before any update): what a new transition gets.
    max_priority: f64,
}

/// The priorities as a training state stores them: pᵢ^α of the filled slots and the largest
/// priority seen.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredPriorities {
    /// pᵢ^α of slots `0..len`, little-endian f64.
    #[serde(with = "serde_bytes")]
    pub weights: Vec<u8>,
    /// The largest priority seen.
    pub max_priority: f64,
}

impl Priorities {
    /// Priorities for `capacity` slots with exponent α.
    pub fn new(capacity: usize, exponent: f64) -> Priorities {
        Priorities {
            exponent,
            tree: SumTree::new(capacity),
            max_priority: 1.0,
        }
    }

    /// Slot `i` was just written: it gets the largest priority seen.
    pub fn insert(&mut self, i: usize) {
        self.tree.set(i, self.max_priority.powf(self.exponent));
    }

    /// Slot `i`'s transition had TD error `td_error` in the last update.
    pub fn update(&mut self, i: usize, td_error: f32) {
        let p = f64::from(td_error).abs() + PRIORITY_EPSILON;
        let p = if p.is_finite() { p } else { self.max_priority };
        self.max_priority = self.max_priority.max(p);
        self.tree.set(i, p.powf(self.exponent));
    }

    /// `size` slots among the `len` filled ones, drawn by stratified sampling (one uniform draw
    /// in each of `size` equal shares of the total), into `indices`; their importance-sampling
    /// weights for exponent `beta`, normalised by the batch's largest, into `weights`.
    pub fn sample(
        &self,
        len: usize,
        size: usize,
        beta: f64,
        rng: &mut seed::Rng,
        indices: &mut Vec<usize>,
        weights: &mut Vec<f32>,
    ) {
        let total = self.tree.total();
        let share = total / size as f64;
        indices.clear();
        weights.clear();
        let mut smallest = f64::INFINITY;
        for k in 0..size {
            let u = ((k as f64 + rng.random::<f64>()) * share).min(total);
            let i = self.tree.find(u).min(len - 1);
            smallest = smallest.min(self.tree.leaf(i));
            indices.push(i);
        }
        // wᵢ / maxₖ wₖ = (N · P(i))^−β / (N · minₖ P(k))^−β = (pᵢ^α / minₖ pₖ^α)^−β.
        weights.extend(
            indices
                .iter()
                .map(|&i| (self.tree.leaf(i) / smallest).powf(-beta) as f32),
        );
    }

    /// The stored form of slots `0..len`.
    pub fn stored(&self, len: usize) -> StoredPriorities {
        let mut weights = Vec::with_capacity(8 * len);
        for i in 0..len {
            weights.extend_from_slice(&self.tree.leaf(i).to_le_bytes());
        }
        StoredPriorities {
            weights,
            max_priority: self.max_priority,
        }
    }

    /// Priorities for `capacity` slots with exponent α from a stored form of `len` filled
    /// slots; an error names the first value that no run could have written (a weight that is
    /// not finite and positive, a maximum below 1 or not finite, a length that does not fit).
    pub fn restore(
        stored: &StoredPriorities,
        capacity: usize,
        len: usize,
        exponent: f64,
    ) -> Result<Priorities, String> {
        if stored.weights.len() != 8 * len {
            return Err(format!(
                "replay buffer holds {} bytes of priorities, expected {} ({len} values)",
                stored.weights.len(),
                8 * len
            ));
        }
        if !(stored.max_priority.is_finite() && stored.max_priority >= 1.0) {
            return Err(format!(
                "replay buffer's largest priority is {}, expected a finite value of at least 1",
                stored.max_priority
            ));
        }
        let mut out = Priorities::new(capacity, exponent);
        out.max_priority = stored.max_priority;
        for (i, chunk) in stored.weights.chunks_exact(8).enumerate() {
            let w = f64::from_le_bytes(chunk.try_into().expect("8 bytes"));
            if !(w.is_finite() && w > 0.0) {
                return Err(format!(
                    "replay buffer's priority weight {i} is {w}, expected a finite positive value"
                ));
            }
            out.tree.set(i, w);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// β rises linearly from β₀ to 1 over K batches and stays there: β₀ = 0.4, K = 10 gives
    /// 0.4, 0.7 at 5 and 1 from 10 on.
    #[test]
    fn the_exponent_is_annealed_to_one() {
        let c = PrioritizedConfig {
            num_annealing_steps: 10,
            ..PrioritizedConfig::default()
        };
        assert_eq!(c.importance_sampling_exponent(0), 0.4);
        assert!((c.importance_sampling_exponent(5) - 0.7).abs() < 1e-12);
        assert_eq!(c.importance_sampling_exponent(10), 1.0);
        assert_eq!(c.importance_sampling_exponent(1000), 1.0);
    }

    /// With α = 1 the draw frequencies follow the priorities: slots of priority 1, 2, 3, 4 (TD
    /// errors minus ε) are drawn about 10 %, 20 %, 30 %, 40 % of 40,000 draws (within 1.5
    /// points, several standard errors); the weights are (4 · P(i))^−1 over the batch's
    /// largest, slot 0's: 1, ½, ⅓, ¼.
    #[test]
    fn draws_follow_the_priorities_and_weights_undo_them() {
        let mut p = Priorities::new(4, 1.0);
        for i in 0..4 {
            p.insert(i);
            p.update(i, (i + 1) as f32 - PRIORITY_EPSILON as f32);
        }
        let mut rng = seed::stream(7, seed::Stream::Replay);
        let (mut idx, mut w) = (Vec::new(), Vec::new());
        let mut counts = [0usize; 4];
        for _ in 0..1000 {
            p.sample(4, 40, 1.0, &mut rng, &mut idx, &mut w);
            for (&i, &wi) in idx.iter().zip(&w) {
                counts[i] += 1;
                let expected = 1.0 / (i + 1) as f32;
                assert!((wi - expected).abs() < 1e-5, "slot {i}: weight {wi}");
            }
        }
        for (i, &c) in counts.iter().enumerate() {
            let share = c as f64 / 40_000.0;
            assert!(
                (share - (i + 1) as f64 / 10.0).abs() < 0.015,
                "slot {i}: {share}"
            );
        }
    }

    /// A new transition gets the largest priority seen so far, 1 before any update.
    #[test]
    fn a_new_transition_gets_the_largest_priority() {
        let mut p = Priorities::new(3, 1.0);
        p.insert(0);
        assert_eq!(p.tree.leaf(0), 1.0);
        p.update(0, 5.0);
        p.insert(1);
        assert_eq!(p.tree.leaf(1), 5.0 + PRIORITY_EPSILON);
        p.update(0, 0.0);
        assert_eq!(p.tree.leaf(0), PRIORITY_EPSILON);
    }

    #[test]
    fn a_stored_form_that_no_run_writes_is_refused() {
        let mut p = Priorities::new(4, 0.6);
        p.insert(0);
        p.insert(1);
        let good = p.stored(2);
        assert_eq!(Priorities::restore(&good, 4, 2, 0.6).unwrap(), p);
        let err = Priorities::restore(&good, 4, 3, 0.6).unwrap_err();
        assert!(err.contains("16 bytes of priorities, expected 24"), "{err}");
        let mut bad = good.clone();
        bad.weights[..8].copy_from_slice(&f64::NAN.to_le_bytes());
        let err = Priorities::restore(&bad, 4, 2, 0.6).unwrap_err();
        assert!(err.contains("weight 0 is NaN"), "{err}");
        let bad = StoredPriorities {
            max_priority: 0.5,
            ..good
        };
        let err = Priorities::restore(&bad, 4, 2, 0.6).unwrap_err();
        assert!(err.contains("largest priority is 0.5"), "{err}");
    }

    proptest! {
        /// A tree is a function of its leaves: set in any order (and some leaves set twice), its
        /// nodes are those of a tree whose leaves were set once in slot order; a draw never
        /// lands outside the filled slots, whatever u in [0, total].
        #[test]
        fn the_tree_depends_on_its_leaves_alone(
            values in proptest::collection::vec(1e-6f64..100.0, 1..40),
            order_seed in any::<u64>(),
            u in 0.0f64..=1.0,
        ) {
            let n = values.len();
            let mut straight = SumTree::new(n);
            for (i, &v) in values.iter().enumerate() {
                straight.set(i, v);
            }
            let mut shuffled = SumTree::new(n);
            let mut rng = seed::stream(order_seed, seed::Stream::Replay);
            for _ in 0..n {
                shuffled.set(rng.random_range(0..n), 1.0);
            }
            let mut order: Vec<usize> = (0..n).collect();
            for i in (1..n).rev() {
                order.swap(i, rng.random_range(0..=i));
            }
            for &i in &order {
                shuffled.set(i, values[i]);
            }
            prop_assert_eq!(&shuffled, &straight);
            let leaf = straight.find(u * straight.total());
            prop_assert!(leaf < n, "leaf {} of {}", leaf, n);
        }
    }
}
