//! learner › bench: the fixture the learner's benchmarks share — `benches/learner.rs` (divan)
//! and `pickplace bench` — so both time the same update on the same data. Support for those
//! two callers, not part of the library's interface (hidden from its docs).

use rand::Rng as _;

use super::dqn::{Dqn, DqnSettings, UpdateStats};
use crate::replay::{Batch, ReplayBuffer, TransitionRef};
use crate::seed;

/// Observation length: the lesson's (2,6) task, raw encoding.
pub const OBS: usize = 6;
/// Actions of the (2,6) task.
pub const ACTIONS: usize = 8;
/// Transitions per timed update.
pub const BATCH: usize = 32;
/// The observation the greedy-action figures time (a (2,6) state, raw).
pub const GREEDY_OBS: [f32; OBS] = [3.0, 0.0, 2.0, 5.0, 4.0, 1.0];

/// Transitions in [`filled_buffer`].
const BUFFER: usize = 10_000;
/// Batches an [`UpdateFixture`] cycles through.
const BATCHES: usize = 64;
/// Updates an [`UpdateFixture`] runs before it is timed, so Adam's moments (and the dead units
/// whose tiny weights `Adam`'s square floor is for) are in their steady state.
const WARM_UP: usize = 2_000;

/// A full buffer of 10,000 random transitions (replay stream of seed 9): every observation
/// entry uniform in 0..=6, uniform actions, reward −2.01, 5 % terminated, no masks.
pub fn filled_buffer() -> ReplayBuffer {
    let mut rng = seed::stream(9, seed::Stream::Replay);
    let mut buf = ReplayBuffer::new(BUFFER, OBS, ACTIONS, false);
    for _ in 0..BUFFER {
        let obs: [f32; OBS] = std::array::from_fn(|_| rng.random_range(0..7) as f32);
        let next: [f32; OBS] = std::array::from_fn(|_| rng.random_range(0..7) as f32);
        buf.push(TransitionRef {
            obs: &obs,
            action: rng.random_range(0..ACTIONS),
            reward: -2.01,
            next_obs: &next,
            terminated: rng.random_bool(0.05),
            next_valid: None,
            discount: None,
        });
    }
    buf
}

/// A learner with `settings` (initialised from seed 0) after 2,000 warm-up updates, cycling
/// through 64 batches of 32 pre-sampled from [`filled_buffer`] (replay stream of seed 1), so
/// a timed update is the update alone, without the sampling.
pub struct UpdateFixture {
    /// The learner.
    pub dqn: Dqn,
    batches: Vec<Batch>,
    next: usize,
}

impl UpdateFixture {
    /// The warmed-up fixture for `settings` (whose sizes must be `OBS`-…-`ACTIONS`).
    pub fn new(settings: DqnSettings) -> UpdateFixture {
        let dqn = Dqn::new(settings, BATCH, &mut seed::stream(0, seed::Stream::Init));
        let buf = filled_buffer();
        let mut rng = seed::stream(1, seed::Stream::Replay);
        let batches = (0..BATCHES)
            .map(|_| {
                let mut b = Batch::default();
                buf.sample(BATCH, &mut rng, &mut b);
                b
            })
            .collect();
        let mut fixture = UpdateFixture {
            dqn,
            batches,
            next: 0,
        };
        for _ in 0..WARM_UP {
            fixture.update();
        }
        fixture
    }

    /// Floating-point operations of one update (a multiply and an add counted apart), by the
    /// matrix products alone: the online forward pass over s and s' together (2B rows, for
    /// double DQN), the target's over s' (B rows), and the backward pass over B rows — the
    /// weight gradients of every layer and the input gradients of every layer but the first.
    /// For 6-256-256-8 at B = 32: 2 · (69,120 · 32 · 4 + 67,584 · 32) = 22,020,096.
    pub fn flops(&self) -> u64 {
        let crate::learner::critic::Critic::Mlp(net) = &self.dqn.online else {
            unreachable!("the update fixture's critic is an MLP")
        };
        let macs = net.macs() as u64;
        let first = (net.sizes()[0] * net.sizes()[1]) as u64;
        let b = BATCH as u64;
        2 * (macs * (2 * b + b + b) + (macs - first) * b)
    }

    /// One update on the next batch.
    pub fn update(&mut self) -> UpdateStats {
        let batch = &self.batches[self.next];
        self.next = (self.next + 1) % self.batches.len();
        self.dqn.update(batch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::dqn::{Loss, ThresholdMethod};

    /// FLOPs by hand for 6-256-256-8 at batch 32: 69,120 MACs a row (6·256 + 256·256 +
    /// 256·8), 67,584 without the first layer; 2 · (69,120 · 128 + 67,584 · 32) = 22,020,096.
    #[test]
    fn the_update_flops_by_hand() {
        let mut config = crate::config::TrainConfig::default();
        config.agent.hidden = vec![256, 256];
        let fixture = UpdateFixture::new(config.dqn_settings(OBS, ACTIONS));
        assert_eq!(fixture.flops(), 22_020_096);
    }

    /// The fixture is what the benchmarks say they time: a full buffer, batches of 32 that
    /// differ, 2,000 updates done, and the same learner from the same seeds every time.
    #[test]
    fn the_fixture_is_full_warmed_up_and_reproducible() {
        let buf = filled_buffer();
        assert_eq!((buf.len(), buf.capacity()), (BUFFER, BUFFER));
        let settings = DqnSettings {
            critic: crate::learner::critic::CriticSpec::Mlp(vec![OBS, 16, ACTIONS]),
            use_double_dqn: true,
            discount_factor: 0.99,
            target_smooth_factor: 1e-3,
            target_update_frequency: 1,
            loss: Loss::Mse,
            learn_rate: 5e-4,
            beta1: 0.9,
            beta2: 0.999,
            adam_epsilon: 1e-8,
            l2_regularization_factor: 1e-4,
            gradient_threshold: f32::INFINITY,
            gradient_threshold_method: ThresholdMethod::L2norm,
            mask_invalid_actions: false,
        };
        let (mut a, mut b) = (
            UpdateFixture::new(settings.clone()),
            UpdateFixture::new(settings),
        );
        assert_eq!(a.dqn.updates, WARM_UP as u64);
        assert_eq!(a.batches.len(), BATCHES);
        assert!(a.batches.iter().all(|b| b.size == BATCH));
        assert_ne!(a.batches[0].x, a.batches[1].x);
        assert_eq!(a.update(), b.update());
        assert_eq!(a.dqn.online.params(), b.dqn.online.params());
    }
}
