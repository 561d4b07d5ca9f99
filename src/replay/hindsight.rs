//! replay › hindsight: Hindsight Experience Replay's relabelling (MATLAB's
//! `rlHindsightReplayMemory`). At the end of an episode each transition is stored as it
//! happened plus `k` copies whose desired goal — in both s and s' — is replaced by a goal the
//! same episode achieved; reward and done of a copy are recomputed with the environment's own
//! pure functions on the relabelled (s, a, s'), so the full shaped reward is kept.

use std::collections::VecDeque;

use rand::Rng as _;
use serde::{Deserialize, Serialize};

use super::{ReplayBuffer, TransitionRef};
use crate::env::GoalEnv;
use crate::env::policy::AgentView;
use crate::seed;

/// Where a relabelled goal comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Strategy {
    /// The goal achieved at the end of the episode.
    Final,
    /// The goal achieved after a step t' ≥ t of the same episode (t itself included).
    #[default]
    Future,
    /// The goal achieved after any step of the episode.
    Episode,
}

/// How hindsight goals are chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HindsightConfig {
    /// `final`, `future` or `episode`.
    pub strategy: Strategy,
    /// Relabelled copies per transition, k.
    pub num_goal_samples: usize,
    /// Also use goals achieved while an object was carried (position 0), MATLAB's literal
    /// behaviour. Off by default: such a goal names no location an object can be placed at,
    /// so its "success" is a state the real task can never ask for.
    pub keep_carried_goals: bool,
}

impl Default for HindsightConfig {
    fn default() -> Self {
        HindsightConfig {
            strategy: Strategy::Future,
            num_goal_samples: 4,
            keep_carried_goals: false,
        }
    }
}

/// A transition of states, as an episode records it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateTransition<S> {
    /// s.
    pub state: S,
    /// The action index.
    pub action: usize,
    /// s'.
    pub next: S,
    /// The reward of (s, a, s').
    pub reward: f64,
    /// s' solved the task.
    pub terminated: bool,
    /// The step index of s in its episode (0 for the first): what a time-aware agent's
    /// observation reads.
    pub t: u32,
}

/// Appends to `out` the relabelled copies of every transition of `episode`: for each
/// transition, `k` goals drawn by the strategy among the goals the episode achieved (after
/// its steps), skipping goals `env` does not accept (see [`GoalEnv::is_valid_goal`]) unless
/// `keep_carried_goals`. A transition with no acceptable goal to draw from gets no copies.
pub fn relabel<E: GoalEnv>(
    env: &E,
    episode: &[StateTransition<E::State>],
    config: &HindsightConfig,
    rng: &mut seed::Rng,
    out: &mut Vec<StateTransition<E::State>>,
) {
    let achieved: Vec<E::Goal> = episode.iter().map(|t| env.achieved_goal(&t.next)).collect();
    let usable: Vec<usize> = (0..episode.len())
        .filter(|&i| config.keep_carried_goals || env.is_valid_goal(&achieved[i]))
        .collect();
    let Some(&last) = episode.len().checked_sub(1).as_ref() else {
        return;
    };
    for (t, tr) in episode.iter().enumerate() {
        // Candidate steps whose achieved goal may be drawn, as a range of `usable`.
        let candidates: &[usize] = match config.strategy {
            Strategy::Final => match usable.last() {
                Some(&i) if i == last => &usable[usable.len() - 1..],
                _ => &[],
            },
            Strategy::Future => &usable[usable.partition_point(|&i| i < t)..],
            Strategy::Episode => &usable,
        };
        if candidates.is_empty() {
            continue;
        }
        for _ in 0..config.num_goal_samples {
            let goal = achieved[candidates[rng.random_range(0..candidates.len())]];
            let state = env.with_desired_goal(&tr.state, goal);
            let next = env.with_desired_goal(&tr.next, goal);
            out.push(StateTransition {
                state,
                action: tr.action,
                next,
                reward: env.reward(&state, tr.action, &next),
                terminated: env.is_done(&state, tr.action, &next),
                t: tr.t,
            });
        }
    }
}

/// The agent's experience memory: MATLAB's `rlReplayMemory` (each transition stored as it
/// happens) or, with a [`HindsightConfig`], `rlHindsightReplayMemory` (the episode stored at
/// its end, with its relabelled copies). It encodes states into the replay buffer's rows.
///
/// With n-step returns ([`Memory::with_n_step`], MATLAB's `NumStepsToLookAhead`; plain memory
/// only) it stores (sₜ, aₜ, Σᵢ<ₖ γⁱ rₜ₊ᵢ, sₜ₊ₖ) with its discount γᵏ, k = n, or less where
/// the episode ends within n steps: a terminal transition ends every window it is in (none of
/// them bootstraps), and at a time-limit cut each pending window bootstraps from the last
/// state reached.
pub struct Memory<S> {
    /// The replay buffer learning samples from.
    pub replay: ReplayBuffer,
    hindsight: Option<HindsightConfig>,
    rng: seed::Rng,
    episode: Vec<StateTransition<S>>,
    relabelled: Vec<StateTransition<S>>,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    next_valid: Vec<bool>,
    /// How the agent sees states: its encodings (with a time feature), masks and step limit.
    view: AgentView,
    /// n of n-step returns (1: one-step transitions).
    n_step: usize,
    /// γ of n-step sums.
    discount: f64,
    /// The last < n transitions, not yet stored (n-step returns).
    window: VecDeque<StateTransition<S>>,
    /// k of potential-based shaping, Φ(s) = −k · [`GoalEnv::goal_distance`] (0: none).
    shaping: f64,
}

impl<S: Copy> Memory<S> {
    /// A memory over `replay` (which keeps valid-action masks when built with them);
    /// `hindsight` turns relabelling on, with goals drawn from `rng`.
    pub fn new(
        replay: ReplayBuffer,
        hindsight: Option<HindsightConfig>,
        rng: seed::Rng,
        obs_len: usize,
        num_actions: usize,
        keep_masks: bool,
    ) -> Self {
        Memory {
            replay,
            hindsight,
            rng,
            episode: Vec::new(),
            relabelled: Vec::new(),
            obs: vec![0.0; obs_len],
            next_obs: vec![0.0; obs_len],
            next_valid: vec![true; num_actions],
            view: AgentView {
                mask_invalid: keep_masks,
                ..AgentView::default()
            },
            n_step: 1,
            discount: 1.0,
            window: VecDeque::new(),
            shaping: 0.0,
        }
    }

    /// The memory seeing states through `view` (its masks, encodings and step limit; the
    /// observation length given to [`Memory::new`] must be the view's, and masks kept in the
    /// replay buffer exactly when the view masks).
    pub fn with_view(mut self, view: AgentView) -> Self {
        debug_assert_eq!(view.mask_invalid, self.view.mask_invalid);
        self.view = view;
        self
    }

    /// The memory with n-step returns under discount γ (n = 1: one-step transitions, as
    /// built). Call before the first transition.
    ///
    /// # Panics
    /// If n is 0, or n > 1 with hindsight (config validation refuses both).
    pub fn with_n_step(mut self, n: usize, discount: f64) -> Self {
        assert!(n >= 1, "n-step returns need n ≥ 1");
        assert!(
            n == 1 || self.hindsight.is_none(),
            "n-step returns are not combined with hindsight relabelling"
        );
        if n > 1 {
            self.replay.keep_discounts();
        }
        (self.n_step, self.discount) = (n, discount);
        self
    }

    /// The memory with potential-based reward shaping (Ng, Harada & Russell 1999): every
    /// stored reward gains γᵏ·Φ(s') − Φ(s), k the steps from s to s', with Φ(s) = −`k_shaping`
    /// · [`GoalEnv::goal_distance`] on the (relabelled) goal and Φ(s') = 0 where the episode
    /// ends for the targets (solved, or a time-aware agent's step limit). The optimal policy
    /// of the discounted return is unchanged (the shaping telescopes to −Φ(s₀) along any
    /// episode ending there, and shifts every Q(s, ·) alike where it bootstraps), so the
    /// agent optimises its reward with a dense signal to learn from. Call after
    /// [`Memory::with_n_step`] (its γ).
    pub fn with_shaping(mut self, k_shaping: f64) -> Self {
        self.shaping = k_shaping;
        self
    }

    /// The generator hindsight goals are drawn from (a training checkpoint saves it).
    pub fn generator(&self) -> &seed::Rng {
        &self.rng
    }

    /// Replaces the generator hindsight goals are drawn from (a resumed run restores it).
    pub fn set_generator(&mut self, rng: seed::Rng) {
        self.rng = rng;
    }

    /// Whether no transition of an episode is waiting for the episode's end: true between
    /// episodes, where a checkpoint is taken (so the replay buffer and the generator are the
    /// whole memory).
    pub fn between_episodes(&self) -> bool {
        self.episode.is_empty() && self.window.is_empty()
    }

    /// Records one transition of the current episode.
    pub fn record<E: GoalEnv<State = S>>(&mut self, env: &E, t: StateTransition<S>) {
        match (self.hindsight, self.n_step) {
            (Some(_), _) => self.episode.push(t),
            (None, 1) => self.store(env, &t, None),
            (None, n) => {
                self.window.push_back(t);
                if t.terminated {
                    while !self.window.is_empty() {
                        self.store_window(env);
                    }
                } else if self.window.len() == n {
                    self.store_window(env);
                }
            }
        }
    }

    /// Stores the n-step transition from the window's first step to its last, and drops the
    /// first step. The sum runs in f64 in step order, r₀ + γ r₁ + γ² r₂ + …
    fn store_window<E: GoalEnv<State = S>>(&mut self, env: &E) {
        let (first, last) = (self.window[0], self.window[self.window.len() - 1]);
        let (mut reward, mut scale) = (0.0f64, 1.0f64);
        for t in &self.window {
            reward += scale * t.reward;
            scale *= self.discount;
        }
        let t = StateTransition {
            state: first.state,
            action: first.action,
            next: last.next,
            reward,
            terminated: last.terminated,
            t: first.t,
        };
        // The window's last state is `k` steps after its first.
        let steps = self.window.len() as u32;
        self.store_span(env, &t, steps, Some(scale as f32));
        self.window.pop_front();
    }

    /// Ends the episode: with hindsight, stores its transitions and their relabelled copies;
    /// with n-step returns, stores the windows still pending (they bootstrap from the last
    /// state: the episode was cut by the step limit).
    pub fn end_episode<E: GoalEnv<State = S>>(&mut self, env: &E) {
        while !self.window.is_empty() {
            self.store_window(env);
        }
        let Some(config) = self.hindsight else { return };
        let mut relabelled = std::mem::take(&mut self.relabelled);
        relabelled.clear();
        relabel(env, &self.episode, &config, &mut self.rng, &mut relabelled);
        let episode = std::mem::take(&mut self.episode);
        for t in episode.iter().chain(&relabelled) {
            self.store(env, t, None);
        }
        self.episode = episode;
        self.episode.clear();
        self.relabelled = relabelled;
    }

    fn store<E: GoalEnv<State = S>>(
        &mut self,
        env: &E,
        t: &StateTransition<S>,
        discount: Option<f32>,
    ) {
        self.store_span(env, t, 1, discount)
    }

    /// Stores `t`, whose next state is `steps` steps after its state, through the agent's view:
    /// encodings at their step indices, the mask of s', and the end of the episode for the
    /// targets (s' solved the task, or reached a time-aware agent's step limit).
    fn store_span<E: GoalEnv<State = S>>(
        &mut self,
        env: &E,
        t: &StateTransition<S>,
        steps: u32,
        discount: Option<f32>,
    ) {
        let next_t = t.t + steps;
        self.view.encode(env, &t.state, t.t, &mut self.obs);
        self.view.encode(env, &t.next, next_t, &mut self.next_obs);
        let masked = self.view.mask(env, &t.next, &mut self.next_valid).is_some();
        let terminated = t.terminated || self.view.ends_at(next_t);
        let mut reward = t.reward;
        if self.shaping != 0.0 {
            let phi = |s: &S| -self.shaping * f64::from(env.goal_distance(s));
            let gamma = discount.map_or(self.discount, f64::from);
            let next = if terminated {
                0.0
            } else {
                gamma * phi(&t.next)
            };
            reward += next - phi(&t.state);
        }
        self.replay.push(TransitionRef {
            obs: &self.obs,
            action: t.action,
            reward: reward as f32,
            next_obs: &self.next_obs,
            terminated,
            next_valid: masked.then_some(&self.next_valid[..]),
            discount,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::pick_place::{Action, MAX_OBJECTS, shaped_reward, transition};
    use crate::env::{Encoding, Env, PickPlace, RewardKind, State, Task};

    /// A hand-built (1,3) episode from arm 1, object at 2, target 3: move to 2, pick, move to 1,
    /// place. Achieved goals after each step: [2], [0] (carried), [0], [1].
    fn episode() -> (PickPlace, Vec<StateTransition<State>>) {
        let task = Task::new(1, 3).unwrap();
        let env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let mut s = task.state_from_slice(&[1, 0, 2, 3]).unwrap();
        let mut ep = Vec::new();
        for (t, a) in [
            Action::MoveTo(2),
            Action::Pick,
            Action::MoveTo(1),
            Action::Place,
        ]
        .into_iter()
        .enumerate()
        {
            let next = transition(&s, a);
            ep.push(StateTransition {
                state: s,
                action: a.index(),
                next,
                reward: shaped_reward(&s, a, &next),
                terminated: false,
                t: t as u32,
            });
            s = next;
        }
        (env, ep)
    }

    fn goal(p: u8) -> [u8; MAX_OBJECTS] {
        let mut g = [0; MAX_OBJECTS];
        g[0] = p;
        g
    }

    fn run(strategy: Strategy, k: usize, keep: bool) -> Vec<StateTransition<State>> {
        let (env, ep) = episode();
        let config = HindsightConfig {
            strategy,
            num_goal_samples: k,
            keep_carried_goals: keep,
        };
        let mut out = Vec::new();
        relabel(
            &env,
            &ep,
            &config,
            &mut seed::stream(0, seed::Stream::Replay),
            &mut out,
        );
        out
    }

    #[test]
    fn final_uses_the_last_achieved_goal_k_times() {
        let out = run(Strategy::Final, 2, false);
        assert_eq!(out.len(), 8);
        assert!(
            out.iter()
                .all(|t| t.state.target_pos == goal(1) && t.next.target_pos == goal(1))
        );
        // Only the last step (place at 1) solves the relabelled task: reward exactly 2.
        let done: Vec<bool> = out.iter().map(|t| t.terminated).collect();
        assert_eq!(done, [false, false, false, false, false, false, true, true]);
        assert_eq!(out[7].reward, 2.0);
        // Step 1 relabelled with goal 1: move to 2 where the object (target 1 ≠ 2) lies:
        // 0 + 0.5, then −2 (object at 2, target 1) = −1.5.
        assert_eq!(out[0].reward, -1.5);
        // Step 3, move to 1 holding the object whose (new) target is 1: 0 + 1.5 − 2 = −0.5.
        assert_eq!(out[4].reward, -0.5);
    }

    /// `final` has nothing to draw when the episode ends carrying the object and carried goals
    /// are skipped: the last achieved goal is [0], and an earlier usable goal ([2], after the
    /// first step) is not the final one. Keeping carried goals, it relabels with [0].
    #[test]
    fn final_makes_no_copies_of_an_episode_that_ends_carrying_unless_carried_goals_are_kept() {
        let (env, mut ep) = episode();
        ep.truncate(2); // move to 2, pick: the arm ends holding the object
        assert_eq!(env.achieved_goal(&ep[1].next), goal(0));
        let relabel_with = |keep: bool| {
            let config = HindsightConfig {
                strategy: Strategy::Final,
                num_goal_samples: 3,
                keep_carried_goals: keep,
            };
            let mut out = Vec::new();
            relabel(
                &env,
                &ep,
                &config,
                &mut seed::stream(0, seed::Stream::Replay),
                &mut out,
            );
            out
        };
        assert!(relabel_with(false).is_empty());
        let kept = relabel_with(true);
        assert_eq!(kept.len(), 2 * 3);
        assert!(kept.iter().all(|t| t.state.target_pos == goal(0)));
    }

    #[test]
    fn future_draws_from_this_step_on_and_skips_carried_goals() {
        let out = run(Strategy::Future, 3, false);
        // Usable goals: step 0 ([2]) and step 3 ([1]). Step 0 may draw either; steps 1–3 only
        // step 3's.
        assert_eq!(out.len(), 12);
        assert!(
            out[..3]
                .iter()
                .all(|t| [goal(2), goal(1)].contains(&t.state.target_pos))
        );
        assert!(out[3..].iter().all(|t| t.state.target_pos == goal(1)));
        // Step 0 relabelled with its own achieved goal [2] is done at once.
        for t in &out[..3] {
            assert_eq!(t.terminated, t.state.target_pos == goal(2));
        }
        // Step 0 draws its own goal as well as the later one (t' ≥ t includes t itself).
        let many = run(Strategy::Future, 20, false);
        let step0: std::collections::BTreeSet<u8> =
            many[..20].iter().map(|t| t.state.target_pos[0]).collect();
        assert_eq!(step0.into_iter().collect::<Vec<_>>(), [1, 2]);
    }

    /// Without hindsight each transition is stored as it is recorded; with it, nothing until
    /// the episode ends, then the episode and its copies (here `final`, k = 2: 4 + 8), each
    /// stored with its reward, termination and s' mask.
    #[test]
    fn memory_stores_at_once_or_at_the_end_of_the_episode_with_its_copies() {
        let (env, ep) = episode();
        let (d, a) = (env.obs_len(), env.num_actions());
        let memory = |hindsight| {
            let replay = ReplayBuffer::new(32, d, a, true);
            Memory::new(
                replay,
                hindsight,
                seed::stream(0, seed::Stream::Replay),
                d,
                a,
                true,
            )
        };
        let mut plain = memory(None);
        for (i, t) in ep.iter().enumerate() {
            plain.record(&env, *t);
            assert_eq!(plain.replay.len(), i + 1);
        }
        plain.end_episode(&env);
        assert_eq!(plain.replay.len(), 4);

        let config = HindsightConfig {
            strategy: Strategy::Final,
            num_goal_samples: 2,
            keep_carried_goals: false,
        };
        let mut her = memory(Some(config));
        for t in &ep {
            her.record(&env, *t);
        }
        assert!(her.replay.is_empty());
        her.end_episode(&env);
        let mut copies = Vec::new();
        relabel(
            &env,
            &ep,
            &config,
            &mut seed::stream(0, seed::Stream::Replay),
            &mut copies,
        );
        let stored: Vec<&StateTransition<State>> = ep.iter().chain(&copies).collect();
        assert_eq!(her.replay.len(), 12);
        let (mut obs, mut mask) = (vec![0.0; d], vec![false; a]);
        for (i, t) in stored.iter().enumerate() {
            assert_eq!(her.replay.rewards[i], t.reward as f32);
            assert_eq!(her.replay.terminated[i], t.terminated);
            env.encode(&t.state, &mut obs);
            assert_eq!(&her.replay.obs[i * d..(i + 1) * d], &obs[..]);
            env.valid_actions(&t.next, &mut mask);
            assert_eq!(&her.replay.next_valid[i * a..(i + 1) * a], &mask[..]);
        }
        // The next episode starts empty.
        her.end_episode(&env);
        assert_eq!(her.replay.len(), 12);
    }

    /// n = 3, γ = ½ over the hand-built 4-step episode (rewards r₀…r₃), derived by hand:
    /// cut by the step limit, the windows are (s₀, r₀ + ½r₁ + ¼r₂, s₃, ⅛) and (s₁, r₁ + ½r₂ +
    /// ¼r₃, s₄, ⅛) as they fill, then at the cut (s₂, r₂ + ½r₃, s₄, ¼) and (s₃, r₃, s₄, ½); ended
    /// by termination at step 4, the last three are stored at once, none bootstrapping.
    #[test]
    fn n_step_windows_sum_discounted_rewards_and_end_with_the_episode() {
        let (env, ep) = episode();
        let (d, a) = (env.obs_len(), env.num_actions());
        let r: Vec<f64> = ep.iter().map(|t| t.reward).collect();
        let states: Vec<State> = ep.iter().map(|t| t.state).chain([ep[3].next]).collect();
        for terminal in [false, true] {
            let mut ep = ep.clone();
            ep[3].terminated = terminal;
            let replay = ReplayBuffer::new(16, d, a, true);
            let mut m = Memory::new(
                replay,
                None,
                seed::stream(0, seed::Stream::Replay),
                d,
                a,
                true,
            )
            .with_n_step(3, 0.5);
            let mut lens = Vec::new();
            for t in &ep {
                m.record(&env, *t);
                lens.push(m.replay.len());
            }
            m.end_episode(&env);
            assert_eq!(lens, if terminal { [0, 0, 1, 4] } else { [0, 0, 1, 2] });
            assert_eq!(m.replay.len(), 4);
            let expected = [
                (0, r[0] + 0.5 * r[1] + 0.25 * r[2], 3, 0.125),
                (1, r[1] + 0.5 * r[2] + 0.25 * r[3], 4, 0.125),
                (2, r[2] + 0.5 * r[3], 4, 0.25),
                (3, r[3], 4, 0.5),
            ];
            let (mut obs, mut next) = (vec![0.0; d], vec![0.0; d]);
            for (i, &(from, reward, to, discount)) in expected.iter().enumerate() {
                assert_eq!(m.replay.rewards[i], reward as f32, "{i}");
                assert_eq!(m.replay.discounts[i], discount, "{i}");
                assert_eq!(m.replay.terminated[i], terminal && to == 4, "{i}");
                env.encode(&states[from], &mut obs);
                env.encode(&states[to], &mut next);
                assert_eq!(&m.replay.obs[i * d..(i + 1) * d], &obs[..]);
                assert_eq!(&m.replay.next_obs[i * d..(i + 1) * d], &next[..]);
            }
        }
    }

    /// Potential shaping k = 2, γ = ½ over the hand-built episode with its target moved to 1,
    /// so that the last step (place at 1) solves it. Φ = −2 · misplaced: −2 in s₀…s₃, and s₄
    /// is terminal (Φ = 0). Derived by hand: one step stores r + ½·(−2) + 2 = r + 1 for steps
    /// 0–2 and r + 2 for the last; three steps store the window's discounted sum plus
    /// ⅛·(−2) + 2 = +1.75 where it bootstraps from s₃, and +2 where it ends at s₄.
    #[test]
    fn potential_shaping_adds_the_discounted_potential_difference() {
        let (env, mut ep) = episode();
        for t in &mut ep {
            t.state.target_pos[0] = 1;
            t.next.target_pos[0] = 1;
            t.reward = shaped_reward(&t.state, Action::from_index(t.action), &t.next);
            t.terminated = env.is_done(&t.state, t.action, &t.next);
        }
        assert_eq!(
            ep.iter().map(|t| t.terminated).collect::<Vec<_>>(),
            [false, false, false, true]
        );
        let r: Vec<f64> = ep.iter().map(|t| t.reward).collect();
        let (d, a) = (env.obs_len(), env.num_actions());
        let memory = |n| {
            let replay = ReplayBuffer::new(16, d, a, true);
            let m = Memory::new(
                replay,
                None,
                seed::stream(0, seed::Stream::Replay),
                d,
                a,
                true,
            );
            m.with_n_step(n, 0.5).with_shaping(2.0)
        };
        let store = |mut m: Memory<State>| {
            for t in &ep {
                m.record(&env, *t);
            }
            m.end_episode(&env);
            m.replay.rewards[..m.replay.len()].to_vec()
        };
        let expected = |v: [f64; 4]| v.map(|x| x as f32).to_vec();
        assert_eq!(
            store(memory(1)),
            expected([r[0] + 1.0, r[1] + 1.0, r[2] + 1.0, r[3] + 2.0])
        );
        assert_eq!(
            store(memory(3)),
            expected([
                r[0] + 0.5 * r[1] + 0.25 * r[2] + 1.75,
                r[1] + 0.5 * r[2] + 0.25 * r[3] + 2.0,
                r[2] + 0.5 * r[3] + 2.0,
                r[3] + 2.0,
            ])
        );
    }

    /// A hindsight memory is between episodes until a transition is recorded and again once the
    /// episode ends; a plain one stores at once, so it always is. The goal generator a resumed run
    /// sets is the one relabelling draws from: two memories given the same generator store the
    /// same copies, and the generator read back is the one set.
    #[test]
    fn memory_reports_episode_boundaries_and_takes_a_restored_generator() {
        let (env, ep) = episode();
        let (d, a) = (env.obs_len(), env.num_actions());
        let config = HindsightConfig {
            strategy: Strategy::Episode,
            num_goal_samples: 3,
            keep_carried_goals: true,
        };
        let memory = |hindsight| {
            Memory::new(
                ReplayBuffer::new(64, d, a, false),
                hindsight,
                seed::stream(0, seed::Stream::Hindsight),
                d,
                a,
                false,
            )
        };
        let mut plain = memory(None);
        plain.record(&env, ep[0]);
        assert!(plain.between_episodes());
        let mut her = memory(Some(config));
        assert!(her.between_episodes());
        her.record(&env, ep[0]);
        assert!(!her.between_episodes());
        her.end_episode(&env);
        assert!(her.between_episodes());

        let restored = seed::stream(9, seed::Stream::Hindsight);
        let fill = |rng: Option<&seed::Rng>| {
            let mut m = memory(Some(config));
            if let Some(rng) = rng {
                m.set_generator(rng.clone());
                assert!(m.generator() == rng);
            }
            for t in &ep {
                m.record(&env, *t);
            }
            m.end_episode(&env);
            m.replay
        };
        assert_eq!(fill(Some(&restored)), fill(Some(&restored)));
        assert_ne!(fill(Some(&restored)), fill(None));
    }

    #[test]
    fn keeping_carried_goals_is_matlabs_literal_relabelling() {
        let out = run(Strategy::Episode, 40, true);
        let goals: std::collections::BTreeSet<u8> =
            out.iter().map(|t| t.state.target_pos[0]).collect();
        assert_eq!(goals.into_iter().collect::<Vec<_>>(), [0, 1, 2]);
        // With target 0, the pick (object now at 0) "solves" the task: reward 2.
        let pick = out
            .iter()
            .find(|t| t.action == 0 && t.state.target_pos == goal(0))
            .unwrap();
        assert!(pick.terminated);
        assert_eq!(pick.reward, 2.0);
        let skipped = run(Strategy::Episode, 40, false);
        assert!(skipped.iter().all(|t| t.state.target_pos[0] != 0));
    }

    /// A relabelled transition's reward is the environment's reward function on it, for every
    /// strategy, over random episodes.
    #[test]
    fn relabelled_rewards_are_the_reward_function() {
        let task = Task::new(2, 6).unwrap();
        for reward in [RewardKind::Shaped, RewardKind::Sparse] {
            let mut env = PickPlace::new(task, reward, Encoding::Raw);
            let mut rng = seed::stream(3, seed::Stream::Explore);
            for strategy in [Strategy::Final, Strategy::Future, Strategy::Episode] {
                let mut s = env.reset(Some(4));
                let mut ep = Vec::new();
                for t in 0..40 {
                    let a = rng.random_range(0..task.num_actions());
                    let step = env.step(a);
                    ep.push(StateTransition {
                        state: s,
                        action: a,
                        next: step.state,
                        reward: step.reward,
                        terminated: step.terminated,
                        t,
                    });
                    s = step.state;
                }
                let mut out = Vec::new();
                let config = HindsightConfig {
                    strategy,
                    ..Default::default()
                };
                relabel(&env, &ep, &config, &mut rng, &mut out);
                // (A random episode may end carrying an object: then `final` has no goal.)
                assert!(strategy == Strategy::Final || !out.is_empty());
                for t in &out {
                    assert_eq!(t.reward, env.reward(&t.state, t.action, &t.next));
                    assert_eq!(t.terminated, env.is_done(&t.state, t.action, &t.next));
                    assert_eq!(t.state.target_pos, t.next.target_pos);
                }
            }
        }
    }
}
