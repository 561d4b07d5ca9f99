//! learner › dqn: MATLAB's `rlDQNAgent` update — (double) DQN targets with optional action
//! masking, half-MSE or Huber loss, L2 regularisation, gradient clipping, Adam, and target
//! smoothing. It consumes replay [`Batch`]es and knows nothing of environments or files.

use serde::{Deserialize, Serialize};

use super::critic::{Critic, CriticScratch, CriticSpec, CriticWorkspace};
use super::qnet::{Adam, Segment};
use crate::kernels::regularized_sq_norm;
use crate::replay::Batch;
use crate::seed;

/// The critic's loss.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Loss {
    /// MATLAB's `mse`: half mean squared error, ½·mean((Q − y)²).
    #[default]
    Mse,
    /// Huber with δ = 1 (quadratic inside ±1, linear outside), averaged over the batch.
    Huber,
}

/// How `gradient_threshold` clips (MATLAB's `GradientThresholdMethod`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ThresholdMethod {
    /// Scale each learnable tensor (each weight matrix, each bias) whose L2 norm exceeds the
    /// threshold down to norm = threshold.
    #[default]
    L2norm,
    /// Scale all gradients together when their joint L2 norm exceeds the threshold.
    GlobalL2norm,
}

/// Everything a DQN update needs to know (MATLAB's `rlDQNAgentOptions` and
/// `rlOptimizerOptions`, resolved from the config).
#[derive(Clone, Debug, PartialEq)]
pub struct DqnSettings {
    /// The critic: an MLP's layer widths (observation length, hidden widths…, number of
    /// actions) or the entity critic's.
    pub critic: CriticSpec,
    /// Use the online network to choose the next action and the target to value it.
    pub use_double_dqn: bool,
    /// γ.
    pub discount_factor: f32,
    /// τ of target ← τ·θ + (1 − τ)·target.
    pub target_smooth_factor: f32,
    /// Move the target every this many updates.
    pub target_update_frequency: u64,
    /// Loss of the critic.
    pub loss: Loss,
    /// Adam's step size.
    pub learn_rate: f32,
    /// Adam's β1.
    pub beta1: f32,
    /// Adam's β2.
    pub beta2: f32,
    /// Adam's ε.
    pub adam_epsilon: f32,
    /// λ of the L2 penalty ½·λ·‖W‖² on weights (not biases, as MATLAB's default
    /// `BiasL2Factor` 0).
    pub l2_regularization_factor: f32,
    /// Clip gradients whose norm exceeds this (∞: never).
    pub gradient_threshold: f32,
    /// How the threshold applies.
    pub gradient_threshold_method: ThresholdMethod,
    /// Exclude invalid actions from the target's max over next actions.
    pub mask_invalid_actions: bool,
}

/// Figures of one update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdateStats {
    /// The batch loss (before the step).
    pub loss: f32,
}

/// The DQN learner: online and target critics, Adam state and preallocated buffers.
#[derive(Clone, Debug)]
pub struct Dqn {
    /// The settings it was made with.
    pub settings: DqnSettings,
    /// The critic that acts and learns.
    pub online: Critic,
    /// The slowly moving critic the targets are computed with.
    pub target: Critic,
    /// The optimiser state.
    pub adam: Adam,
    /// Updates done.
    pub updates: u64,
    grads: Vec<f32>,
    ws_online: CriticWorkspace,
    ws_target: CriticWorkspace,
    d_out: Vec<f32>,
    targets: Vec<f32>,
    td_errors: Vec<f32>,
    scratch: CriticScratch,
    segments: Vec<Segment>,
    max_batch: usize,
}

impl Dqn {
    /// A learner with freshly initialised critics (the target starts as a copy) for batches of
    /// up to `max_batch` transitions.
    pub fn new(settings: DqnSettings, max_batch: usize, rng: &mut seed::Rng) -> Dqn {
        let online = Critic::new(&settings.critic, rng);
        Dqn::from_network(settings, online, max_batch)
    }

    /// A learner around a given online network (e.g. loaded from a checkpoint).
    pub fn from_network(settings: DqnSettings, online: impl Into<Critic>, max_batch: usize) -> Dqn {
        let online = online.into();
        let n = online.params().len();
        let adam = Adam::new(
            n,
            settings.learn_rate,
            settings.beta1,
            settings.beta2,
            settings.adam_epsilon,
        );
        let outputs = online.outputs();
        Dqn {
            ws_online: CriticWorkspace::new(&online, 2 * max_batch),
            ws_target: CriticWorkspace::new(&online, max_batch),
            target: online.clone(),
            grads: vec![0.0; n],
            d_out: vec![0.0; max_batch * outputs],
            targets: vec![0.0; max_batch],
            td_errors: vec![0.0; max_batch],
            scratch: CriticScratch::default(),
            segments: Vec::new(),
            settings,
            online,
            adam,
            updates: 0,
            max_batch,
        }
    }

    /// Number of actions (outputs of the critic).
    pub fn num_actions(&self) -> usize {
        self.online.outputs()
    }

    /// Q(obs, ·) of the online critic into `out`.
    ///
    /// # Panics
    /// If `obs` is not as long as the critic's input or `out` not one value per action.
    pub fn q_values(&mut self, obs: &[f32], out: &mut [f32]) {
        self.online.forward_one(obs, &mut self.scratch, out);
    }

    /// One gradient step on `batch`.
    ///
    /// # Panics
    /// If the batch is empty or larger than the learner's max batch, its parts disagree with
    /// its size or the critic (observation rows, actions, rewards, flags, masks), or an
    /// action is out of range.
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        self.check_batch(batch);
        let b = batch.size;
        let a = self.num_actions();
        let s = &self.settings;
        let masked = s.mask_invalid_actions && !batch.next_valid.is_empty();

        // Online Q on s (and on s' for double DQN) in one pass; target Q on s'.
        let online_rows = if s.use_double_dqn { 2 * b } else { b };
        self.online.forward(
            &batch.x[..online_rows * self.online.inputs()],
            online_rows,
            &mut self.ws_online,
        );
        self.target
            .forward(batch.next_obs(), b, &mut self.ws_target);
        let q_all = self.ws_online.output(online_rows);
        let q_next_target = self.ws_target.output(b);

        for k in 0..b {
            let valid = |j: usize| !masked || batch.next_valid[k * a + j];
            let chooser = if s.use_double_dqn {
                &q_all[(b + k) * a..(b + k + 1) * a]
            } else {
                &q_next_target[k * a..(k + 1) * a]
            };
            let best = argmax_where(chooser, valid)
                .unwrap_or_else(|| argmax_where(chooser, |_| true).unwrap());
            // An n-step transition carries its own γᵏ; a one-step one uses γ.
            let discount = batch.discounts.get(k).copied().unwrap_or(s.discount_factor);
            let bootstrap = if batch.terminated[k] {
                0.0
            } else {
                discount * q_next_target[k * a + best]
            };
            self.targets[k] = batch.rewards[k] + bootstrap;
        }

        // ∂loss/∂Q is non-zero only at the action taken.
        let d_out = &mut self.d_out[..b * a];
        d_out.fill(0.0);
        let mut loss = 0.0f32;
        let inv_b = 1.0 / b as f32;
        for k in 0..b {
            let act = batch.actions[k];
            assert!(
                act < a,
                "Dqn::update: action index {act} of transition {k} is out of range: expected 0..{a}"
            );
            let e = q_all[k * a + act] - self.targets[k];
            self.td_errors[k] = e;
            let (l, g) = match s.loss {
                Loss::Mse => (0.5 * e * e, e),
                Loss::Huber if e.abs() <= 1.0 => (0.5 * e * e, e),
                Loss::Huber => (e.abs() - 0.5, e.signum()),
            };
            // An importance-sampling weight (prioritized replay) scales the transition's loss.
            let scale = match batch.weights.get(k) {
                Some(&w) => w * inv_b,
                None => inv_b,
            };
            loss += l * scale;
            d_out[k * a + act] = g * scale;
        }
        let obs = &batch.x[..b * self.online.inputs()];
        self.online
            .backward(obs, b, &mut self.ws_online, d_out, &mut self.grads);
        clip_segments(&self.online, &self.grads, s, &mut self.segments);

        self.updates += 1;
        let move_target = self
            .updates
            .is_multiple_of(s.target_update_frequency.max(1));
        let tau = s.target_smooth_factor;
        let target = move_target.then_some((self.target.params_mut(), tau));
        self.adam.step(
            self.online.params_mut(),
            &self.grads,
            &self.segments,
            target,
        );
        UpdateStats { loss }
    }

    /// The TD errors Q(s, a) − y of the last update's transitions, in batch order (what
    /// prioritized replay's priorities are made of).
    pub fn td_errors(&self, batch: &Batch) -> &[f32] {
        &self.td_errors[..batch.size]
    }

    /// Panics unless `batch` is a well-formed batch for this learner (see [`Dqn::update`]).
    fn check_batch(&self, batch: &Batch) {
        let (b, d, a) = (batch.size, self.online.inputs(), self.num_actions());
        assert!(
            (1..=self.max_batch).contains(&b),
            "Dqn::update: batch of {b} transitions, expected 1 to the max batch {}",
            self.max_batch
        );
        assert!(
            batch.x.len() == 2 * b * d,
            "Dqn::update: batch.x has {} values, expected 2 × {b} transitions × {d} inputs = {}",
            batch.x.len(),
            2 * b * d
        );
        assert!(
            batch.actions.len() == b && batch.rewards.len() == b && batch.terminated.len() == b,
            "Dqn::update: a batch of {b} transitions has {} actions, {} rewards and {} \
             termination flags, expected {b} of each",
            batch.actions.len(),
            batch.rewards.len(),
            batch.terminated.len()
        );
        assert!(
            batch.next_valid.is_empty() || batch.next_valid.len() == b * a,
            "Dqn::update: batch.next_valid has {} flags, expected none or {b} transitions × {a} \
             actions = {}",
            batch.next_valid.len(),
            b * a
        );
        assert!(
            batch.discounts.is_empty() || batch.discounts.len() == b,
            "Dqn::update: batch.discounts has {} values, expected none or {b}",
            batch.discounts.len()
        );
        assert!(
            batch.weights.is_empty() || batch.weights.len() == b,
            "Dqn::update: batch.weights has {} values, expected none or {b}",
            batch.weights.len()
        );
    }
}

/// The parameter segments of `net` (each weight matrix, each bias) with their L2 factor
/// (weights only) and clipping scale, written into `segments`. Norms are taken of the
/// regularised gradient, so clipping sees what Adam will use.
fn clip_segments(net: &Critic, grads: &[f32], s: &DqnSettings, segments: &mut Vec<Segment>) {
    segments.clear();
    for layer in net.layers() {
        let l2 = s.l2_regularization_factor;
        segments.push(Segment {
            range: layer.weight.clone(),
            l2,
            scale: 1.0,
        });
        segments.push(Segment {
            range: layer.bias.clone(),
            l2: 0.0,
            scale: 1.0,
        });
    }
    let threshold = s.gradient_threshold;
    if !threshold.is_finite() {
        return;
    }
    let sq_norm = |seg: &Segment| {
        let r = seg.range.clone();
        regularized_sq_norm(&grads[r.clone()], &net.params()[r], seg.l2)
    };
    match s.gradient_threshold_method {
        ThresholdMethod::L2norm => {
            for seg in segments.iter_mut() {
                let n = sq_norm(seg).sqrt();
                if n > threshold {
                    seg.scale = threshold / n;
                }
            }
        }
        ThresholdMethod::GlobalL2norm => {
            let n = segments.iter().map(sq_norm).sum::<f32>().sqrt();
            if n > threshold {
                segments
                    .iter_mut()
                    .for_each(|seg| seg.scale = threshold / n);
            }
        }
    }
}

/// Index of the largest value among those `keep` accepts; the first on ties (MATLAB's `max`).
#[inline]
pub fn argmax_where(values: &[f32], keep: impl Fn(usize) -> bool) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (i, &v) in values.iter().enumerate() {
        if keep(i) && best.is_none_or(|(_, b)| v > b) {
            best = Some((i, v));
        }
    }
    best.map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::qnet::Mlp;
    use crate::replay::{ReplayBuffer, TransitionRef};

    fn settings(sizes: Vec<usize>) -> DqnSettings {
        DqnSettings {
            critic: CriticSpec::Mlp(sizes),
            use_double_dqn: true,
            discount_factor: 0.99,
            target_smooth_factor: 1e-3,
            target_update_frequency: 1,
            loss: Loss::Mse,
            learn_rate: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            adam_epsilon: 1e-8,
            l2_regularization_factor: 1e-4,
            gradient_threshold: f32::INFINITY,
            gradient_threshold_method: ThresholdMethod::L2norm,
            mask_invalid_actions: false,
        }
    }

    #[test]
    fn argmax_takes_the_first_of_ties_and_respects_the_mask() {
        assert_eq!(argmax_where(&[1.0, 3.0, 3.0, 2.0], |_| true), Some(1));
        assert_eq!(
            argmax_where(&[1.0, 3.0, 3.0, 2.0], |i| i != 1 && i != 2),
            Some(3)
        );
        assert_eq!(argmax_where(&[1.0], |_| false), None);
    }

    /// With a zero network (Q ≡ 0) the targets are the rewards, so for one transition with
    /// reward r the half-MSE loss is ½·r² — here ½·2² = 2 — whatever γ and termination are.
    #[test]
    fn loss_of_a_zero_network_is_half_the_squared_reward() {
        let net = Mlp::zeros(&[2, 4, 3]);
        let mut dqn = Dqn::from_network(settings(vec![2, 4, 3]), net, 1);
        let batch = Batch {
            size: 1,
            x: vec![1.0, 1.0, 0.5, 0.5],
            actions: vec![2],
            rewards: vec![2.0],
            terminated: vec![false],
            next_valid: vec![],
            discounts: vec![],
            indices: vec![],
            weights: vec![],
        };
        assert_eq!(dqn.update(&batch).loss, 2.0);
    }

    /// Terminated transitions do not bootstrap; truncated ones (stored as not terminated) do.
    /// A one-state, one-action chain with reward 1: the bootstrapped fixed point is
    /// Q = 1 / (1 − γ) = 2 for γ = 0.5, the terminated one Q = 1.
    #[test]
    fn termination_stops_bootstrapping_and_truncation_does_not() {
        for (terminated, fixed_point) in [(true, 1.0), (false, 2.0)] {
            let mut s = settings(vec![1, 8, 1]);
            s.discount_factor = 0.5;
            s.learn_rate = 1e-2;
            s.l2_regularization_factor = 0.0;
            s.target_smooth_factor = 0.05;
            let mut dqn = Dqn::new(s, 4, &mut seed::stream(1, seed::Stream::Init));
            let mut buf = ReplayBuffer::new(4, 1, 1, false);
            buf.push(TransitionRef {
                obs: &[1.0],
                action: 0,
                reward: 1.0,
                next_obs: &[1.0],
                terminated,
                next_valid: None,
                discount: None,
            });
            let mut batch = Batch::default();
            let mut rng = seed::stream(1, seed::Stream::Replay);
            for _ in 0..4000 {
                buf.sample(4, &mut rng, &mut batch);
                dqn.update(&batch);
            }
            let mut q = [0.0];
            dqn.q_values(&[1.0], &mut q);
            assert!(
                (q[0] - fixed_point).abs() < 0.05,
                "terminated={terminated}: Q = {}",
                q[0]
            );
        }
    }

    /// Masking: when the only valid next action has a low value, the target uses it, not the
    /// larger value of an invalid action.
    #[test]
    fn masked_targets_ignore_invalid_next_actions() {
        let mut s = settings(vec![1, 2]);
        s.mask_invalid_actions = true;
        s.use_double_dqn = false;
        s.l2_regularization_factor = 0.0;
        // A linear critic Q(x) = W x + b with W = [1, 5]ᵀ, b = 0: Q(1) = (1, 5).
        let mut net = Mlp::zeros(&[1, 2]);
        net.params[..2].copy_from_slice(&[1.0, 5.0]);
        let batch = |valid: Vec<bool>| Batch {
            size: 1,
            x: vec![0.0, 1.0],
            actions: vec![0],
            rewards: vec![0.0],
            terminated: vec![false],
            next_valid: valid,
            discounts: vec![],
            indices: vec![],
            weights: vec![],
        };
        // Q(s=0, a=0) = 0; target = 0.99 · Q(s'=1, best valid).
        let mut dqn = Dqn::from_network(s.clone(), net.clone(), 1);
        let loss_masked = dqn.update(&batch(vec![true, false])).loss;
        assert!((loss_masked - 0.5 * 0.99f32.powi(2)).abs() < 1e-6);
        let mut dqn = Dqn::from_network(s, net, 1);
        let loss_all = dqn.update(&batch(vec![true, true])).loss;
        assert!((loss_all - 0.5 * (0.99f32 * 5.0).powi(2)).abs() < 1e-4);
    }

    /// An n-step transition's own discount replaces γ in its target: with Q(1) = (1, 5) and no
    /// masking the target is d · 5, so the loss is ½ · (d · 5)² for d = 0.25 (a 2-step window
    /// under γ = ½), and ½ · (0.99 · 5)² without per-transition discounts.
    #[test]
    fn a_transitions_own_discount_is_used_in_its_target() {
        let batch = |discounts: Vec<f32>| Batch {
            size: 1,
            x: vec![0.0, 1.0],
            actions: vec![0],
            rewards: vec![0.0],
            terminated: vec![false],
            next_valid: vec![],
            discounts,
            indices: vec![],
            weights: vec![],
        };
        let own = masking_learner(false, 1).update(&batch(vec![0.25])).loss;
        assert!((own - 0.5 * (0.25f32 * 5.0).powi(2)).abs() < 1e-6, "{own}");
        let plain = masking_learner(false, 1).update(&batch(vec![])).loss;
        assert!(
            (plain - 0.5 * (0.99f32 * 5.0).powi(2)).abs() < 1e-4,
            "{plain}"
        );
    }

    /// The linear critic of the masking tests: Q(x) = W x + b with W = [1, 5]ᵀ, b = 0, so
    /// Q(0) = (0, 0) and Q(1) = (1, 5); no L2, no double DQN.
    fn masking_learner(mask_invalid_actions: bool, max_batch: usize) -> Dqn {
        let mut s = settings(vec![1, 2]);
        s.mask_invalid_actions = mask_invalid_actions;
        s.use_double_dqn = false;
        s.l2_regularization_factor = 0.0;
        let mut net = Mlp::zeros(&[1, 2]);
        net.params[..2].copy_from_slice(&[1.0, 5.0]);
        Dqn::from_network(s, net, max_batch)
    }

    /// With masking off, masks a batch carries are ignored: the target takes the max over all
    /// next actions, Q(1, 1) = 5, even though the mask calls action 1 invalid. Loss by hand:
    /// ½ · (0 − 0.99 · 5)².
    #[test]
    fn masks_are_ignored_when_masking_is_off() {
        let mut dqn = masking_learner(false, 1);
        let batch = Batch {
            size: 1,
            x: vec![0.0, 1.0],
            actions: vec![0],
            rewards: vec![0.0],
            terminated: vec![false],
            next_valid: vec![true, false],
            discounts: vec![],
            indices: vec![],
            weights: vec![],
        };
        let loss = dqn.update(&batch).loss;
        assert!(
            (loss - 0.5 * (0.99f32 * 5.0).powi(2)).abs() < 1e-4,
            "{loss}"
        );
    }

    /// Each row of a batch is masked by its own mask. Two transitions from s = 0 (Q = 0) to
    /// s' = 1 (Q = (1, 5)), reward 0: row 0 may only take action 0 next (target 0.99 · 1), row 1
    /// both (target 0.99 · 5). Loss by hand: mean of ½ · 0.99² and ½ · (0.99 · 5)² =
    /// ¼ · 0.99² · 26. (Under row 0's mask, row 1 would give ½ · 0.99² too, and so the loss.)
    #[test]
    fn each_row_is_masked_by_its_own_mask() {
        let mut dqn = masking_learner(true, 2);
        let batch = Batch {
            size: 2,
            x: vec![0.0, 0.0, 1.0, 1.0],
            actions: vec![0, 0],
            rewards: vec![0.0, 0.0],
            terminated: vec![false, false],
            next_valid: vec![true, false, true, true],
            discounts: vec![],
            indices: vec![],
            weights: vec![],
        };
        let loss = dqn.update(&batch).loss;
        assert!(
            (loss - 0.25 * 0.99f32.powi(2) * 26.0).abs() < 1e-4,
            "{loss}"
        );
    }

    /// Importance-sampling weights scale each transition's loss (prioritized replay): on a zero
    /// network with terminated transitions the targets are the rewards 2 and 4, the half-MSE
    /// losses 2 and 8, and weights 1 and ¼ give (2 · 1 + 8 · ¼) / 2 = 2 where no weights give
    /// 5. The TD errors are Q − y = −2 and −4 either way.
    #[test]
    fn weights_scale_each_transitions_loss() {
        let batch = |weights: Vec<f32>| Batch {
            size: 2,
            x: vec![1.0, 1.0, 0.0, 1.0, 0.5, 0.5, 1.0, 0.0],
            actions: vec![2, 0],
            rewards: vec![2.0, 4.0],
            terminated: vec![true, true],
            weights,
            ..Batch::default()
        };
        let learner = || Dqn::from_network(settings(vec![2, 4, 3]), Mlp::zeros(&[2, 4, 3]), 2);
        let mut dqn = learner();
        let weighted = batch(vec![1.0, 0.25]);
        assert_eq!(dqn.update(&weighted).loss, 2.0);
        assert_eq!(dqn.td_errors(&weighted), &[-2.0, -4.0]);
        assert_eq!(learner().update(&batch(vec![])).loss, 5.0);
    }

    /// Huber with δ = 1 on a zero network (Q ≡ 0, so each target is its reward and e = −r):
    /// rewards 3 and 0.5 give losses 3 − ½ = 2.5 (linear) and ½ · 0.5² = 0.125 (quadratic),
    /// mean 1.3125; ∂loss/∂Q(s, a) is sign(e) = −1 and e = −0.5, over the batch of 2, and with
    /// every hidden unit at 0 it all lands on the output bias of the action taken: −0.75.
    #[test]
    fn huber_is_quadratic_inside_one_and_linear_outside() {
        let mut s = settings(vec![2, 4, 3]);
        s.loss = Loss::Huber;
        let mut dqn = Dqn::from_network(s, Mlp::zeros(&[2, 4, 3]), 2);
        let batch = Batch {
            size: 2,
            x: vec![1.0, 1.0, 0.0, 1.0, 0.5, 0.5, 1.0, 0.0],
            actions: vec![2, 2],
            rewards: vec![3.0, 0.5],
            terminated: vec![false, true],
            next_valid: vec![],
            discounts: vec![],
            indices: vec![],
            weights: vec![],
        };
        assert_eq!(dqn.update(&batch).loss, 1.3125);
        let out_bias = dqn.online.layers()[1].bias.clone();
        assert_eq!(dqn.grads[out_bias], [0.0, 0.0, -0.75]);
        assert!(dqn.grads[..24].iter().all(|&g| g == 0.0));
    }

    /// Double DQN picks the next action with the online critic and values it with the target;
    /// plain DQN takes the target's max. Linear critics on x: online Q(x) = (x, −x), target
    /// Q(x) = (10x, 20x + 3). Two transitions from s = 0 (online Q = 0) with reward 0 to
    /// s' = 1 and s' = −1. Double: online picks action 0 at 1 and 1 at −1, valued 10 and −17;
    /// plain: max (10, 23) = 23 and max (−10, −17) = −10. With γ = 0.99 the half-MSE losses,
    /// by hand, are ¼ · 0.99² · (10² + 17²) = 95.314725 and ¼ · 0.99² · (23² + 10²) =
    /// 154.120725.
    #[test]
    fn double_dqn_chooses_with_the_online_critic_and_values_with_the_target() {
        for (double, expected) in [(true, 95.314725f64), (false, 154.120725)] {
            let mut s = settings(vec![1, 2]);
            s.use_double_dqn = double;
            let mut online = Mlp::zeros(&[1, 2]);
            online.params.copy_from_slice(&[1.0, -1.0, 0.0, 0.0]);
            let mut dqn = Dqn::from_network(s, online, 2);
            dqn.target
                .params_mut()
                .copy_from_slice(&[10.0, 20.0, 0.0, 3.0]);
            let batch = Batch {
                size: 2,
                x: vec![0.0, 0.0, 1.0, -1.0],
                actions: vec![0, 0],
                rewards: vec![0.0, 0.0],
                terminated: vec![false, false],
                next_valid: vec![],
                discounts: vec![],
                indices: vec![],
                weights: vec![],
            };
            let loss = dqn.update(&batch).loss;
            assert!(
                (loss as f64 - expected).abs() < 1e-3,
                "double {double}: loss {loss}"
            );
        }
    }

    fn one_transition() -> (Dqn, Batch) {
        let dqn = Dqn::from_network(settings(vec![2, 4, 3]), Mlp::zeros(&[2, 4, 3]), 2);
        let batch = Batch {
            size: 1,
            x: vec![1.0, 1.0, 0.5, 0.5],
            actions: vec![2],
            rewards: vec![2.0],
            terminated: vec![false],
            next_valid: vec![],
            discounts: vec![],
            indices: vec![],
            weights: vec![],
        };
        (dqn, batch)
    }

    #[test]
    #[should_panic(
        expected = "Dqn::update: batch.x has 3 values, expected 2 × 1 transitions × 2 inputs = 4"
    )]
    fn update_refuses_short_observations() {
        let (mut dqn, mut batch) = one_transition();
        batch.x.pop();
        dqn.update(&batch);
    }

    #[test]
    #[should_panic(expected = "Dqn::update: batch of 3 transitions, expected 1 to the max batch 2")]
    fn update_refuses_a_batch_above_the_max() {
        let (mut dqn, mut batch) = one_transition();
        batch.size = 3;
        dqn.update(&batch);
    }

    #[test]
    #[should_panic(
        expected = "Dqn::update: a batch of 1 transitions has 1 actions, 0 rewards and 1 termination flags"
    )]
    fn update_refuses_missing_rewards() {
        let (mut dqn, mut batch) = one_transition();
        batch.rewards.clear();
        dqn.update(&batch);
    }

    #[test]
    #[should_panic(expected = "Dqn::update: batch.next_valid has 2 flags, expected none or 1")]
    fn update_refuses_masks_of_the_wrong_size() {
        let (mut dqn, mut batch) = one_transition();
        batch.next_valid = vec![true, true];
        dqn.update(&batch);
    }

    #[test]
    #[should_panic(
        expected = "Dqn::update: action index 3 of transition 0 is out of range: expected 0..3"
    )]
    fn update_refuses_an_action_out_of_range() {
        let (mut dqn, mut batch) = one_transition();
        batch.actions[0] = 3;
        dqn.update(&batch);
    }

    #[test]
    #[should_panic(expected = "Mlp::forward_one: x has 1 values, expected 1 row(s) × 2 = 2")]
    fn q_values_refuses_a_short_observation() {
        let (mut dqn, _) = one_transition();
        dqn.q_values(&[0.0], &mut [0.0; 3]);
    }

    #[test]
    fn l2norm_clips_each_tensor_and_global_clips_all() {
        let net = Critic::from(Mlp::zeros(&[1, 2])); // W: 2 values, b: 2 values
        let mut s = settings(vec![1, 2]);
        s.gradient_threshold = 1.0;
        let mut segs = Vec::new();
        // ‖gW‖ = 5 → scale 1/5; ‖gb‖ = 0.5 stays. Zero weights: L2 adds nothing.
        clip_segments(&net, &[3.0, 4.0, 0.3, 0.4], &s, &mut segs);
        let scales: Vec<f32> = segs.iter().map(|g| g.scale).collect();
        assert_eq!(scales, [0.2, 1.0]);
        assert_eq!((segs[0].l2, segs[1].l2), (1e-4, 0.0), "L2 on weights only");
        s.gradient_threshold_method = ThresholdMethod::GlobalL2norm;
        // Joint norm √(9 + 16 + 0 + 0) = 5 → every scale 1/5.
        clip_segments(&net, &[3.0, 4.0, 0.0, 0.0], &s, &mut segs);
        assert!(segs.iter().all(|g| (g.scale - 0.2).abs() < 1e-7));
        s.gradient_threshold = f32::INFINITY;
        clip_segments(&net, &[3.0, 4.0, 0.0, 0.0], &s, &mut segs);
        assert!(segs.iter().all(|g| g.scale == 1.0));
    }

    /// The loss of a batch of several transitions, each with its own observation and action,
    /// is the mean of ½·(Q(s_k)[a_k] − y_k)² with Q read off that transition's own row at its
    /// own action (expected values computed here, one row at a time with `forward_one`; all
    /// transitions terminate, so y_k = r_k). A loss read at another row or action differs: the
    /// critic is random, so its Q values are all distinct (checked).
    #[test]
    fn each_transition_is_valued_at_its_own_row_and_action() {
        let sizes = vec![2, 5, 3];
        let net = Mlp::new(&sizes, &mut seed::stream(11, seed::Stream::Init));
        let mut dqn = Dqn::from_network(settings(sizes), net.clone(), 4);
        let obs = [[0.3, -1.0], [1.5, 0.25], [-0.75, 2.0], [0.5, 0.5]];
        let (actions, rewards) = (vec![2, 0, 1, 2], vec![0.5, -1.0, 2.0, 0.25]);
        let mut x: Vec<f32> = obs.iter().flatten().copied().collect();
        x.extend(obs.iter().rev().flatten().copied());
        let batch = Batch {
            size: 4,
            x,
            actions: actions.clone(),
            rewards: rewards.clone(),
            terminated: vec![true; 4],
            next_valid: vec![],
            discounts: vec![],
            indices: vec![],
            weights: vec![],
        };
        let (mut scratch, mut q) = ([Vec::new(), Vec::new()], [0.0f32; 3]);
        let mut all_q = Vec::new();
        let mut expected = 0.0f64;
        for k in 0..4 {
            net.forward_one(&obs[k], &mut scratch, &mut q);
            all_q.extend(q);
            let e = q[actions[k]] as f64 - rewards[k] as f64;
            expected += 0.5 * e * e / 4.0;
        }
        all_q.sort_by(f32::total_cmp);
        assert!(all_q.windows(2).all(|w| w[0] != w[1]), "{all_q:?}");
        let loss = dqn.update(&batch).loss as f64;
        assert!(
            (loss - expected).abs() < 1e-5 * expected.max(1.0),
            "{loss} vs {expected}"
        );
    }

    /// Updates are counted, and with `target_update_frequency = 3` and τ = 1 the target moves
    /// only at every third update, then to the online critic exactly (a hard copy).
    #[test]
    fn the_target_moves_every_kth_update() {
        let mut s = settings(vec![2, 4, 3]);
        s.target_update_frequency = 3;
        s.target_smooth_factor = 1.0;
        let net = Mlp::new(&[2, 4, 3], &mut seed::stream(2, seed::Stream::Init));
        let mut dqn = Dqn::from_network(s, net.clone(), 2);
        let (_, batch) = one_transition();
        for k in 1..=6u64 {
            let before = dqn.target.params().to_vec();
            dqn.update(&batch);
            assert_eq!(dqn.updates, k);
            if k % 3 == 0 {
                assert_eq!(dqn.target.params(), dqn.online.params(), "update {k}");
                assert_ne!(dqn.target.params(), before, "update {k}");
            } else {
                assert_eq!(dqn.target.params(), before, "update {k}");
                assert_ne!(dqn.online.params(), before, "update {k}");
            }
        }
    }
}
