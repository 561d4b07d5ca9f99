//! env › belief: an agent that can doubt its sensor (issue 19 §4) — the exact posterior over
//! the true PickPlace state given everything the agent has seen and done, computed from the
//! noise model alone, and the belief MDP an agent trains on.
//!
//! # The filter
//! [`Belief`] keeps the posterior P(s | o₀, a₀, o₁, …, oₜ) as a list of true states with their
//! probabilities. At a reset the prior is the lesson's reset law given what a reading shows
//! exactly (the arm, its load and the targets; see [`Task::starts`]), weighted by the reading's
//! likelihood; after action a and reading o it is predicted through the model's outcomes
//! ([`noise::outcomes`]) and weighted by P(o | s') ([`observation_probability`]), which is the
//! probability [`noise::observe`] draws o with. It is Bayes' rule over a finite model: no
//! planner and no optimum enter it. Without sensor noise every reading is the true state and
//! the posterior is one state with probability 1.
//!
//! # What the agent sees
//! [`BeliefState`] is the reading plus each object's marginal over its positions, and the
//! agent's input is the *expected* encoding of the posterior: the encoding's one-hot position
//! slots replaced by those marginals, and the relational encoding's relations by their
//! probabilities (an object on its target, at the arm, another object on its target — disjoint
//! events, as two objects never share a location). A posterior of one state gives exactly the
//! state's own encoding, so with fully observed noise a belief agent is the plain agent, bit
//! for bit. Objects are ordered (sorted encodings) by their targets, which a reading shows
//! exactly.
//!
//! [`BeliefEnv`] wraps a [`PickPlace`] so that training, its replay memory and evaluation see
//! [`BeliefState`]s; [`BeliefPolicy`] lets an agent trained on beliefs act on the plain
//! environment's readings, keeping its own filter, wherever a policy of [`PickPlace`] is asked
//! for.

use super::noise::{self, Noise};
use super::pick_place::{
    Action, Encoding, MAX_OBJECTS, PickPlace, State, Task, canonical_order, transition,
};
use super::{Env, GoalEnv, Outcome, Step};

/// Most locations a belief agent's task may have (the marginals are stored inline).
pub const MAX_BELIEF_LOCATIONS: usize = 16;
/// Most true states a prior may hold: (M − 1)!/(M − 1 − N)! object placements. (5,12) has
/// 55,440; larger tasks are refused by config validation, naming this bound.
pub const MAX_BELIEF_SUPPORT: usize = 100_000;

/// The number of object placements a reset prior of `task` enumerates: ordered N-subsets of the
/// M − 1 locations other than the arm's.
pub fn prior_support(task: Task) -> u64 {
    let (n, m) = (task.objects() as u64, task.locations() as u64);
    (0..n).map(|i| m - 1 - i).product()
}

/// The probability that the sensor reports `reading` when the true state is `s` (see
/// [`noise`]): objects are read in index order; one on the row is reported where it is with
/// probability 1 − p, else on each free location other than its true one (no object in the
/// reading being built) with p / their number; the arm, its load, a carried object and the
/// targets are read exactly. It is the probability [`noise::observe`] draws `reading` with.
pub fn observation_probability(task: Task, noise: &Noise, s: &State, reading: &State) -> f64 {
    let n = task.objects();
    if s.arm_pos != reading.arm_pos
        || s.arm_state != reading.arm_state
        || s.target_pos[..n] != reading.target_pos[..n]
    {
        return 0.0;
    }
    let p = noise.sensor;
    let mut built = *s;
    let mut prob = 1.0;
    for i in 0..n {
        let (truth, read) = (s.objects_pos[i], reading.objects_pos[i]);
        if truth == 0 || read == 0 {
            if truth != read {
                return 0.0;
            }
            continue;
        }
        if read == truth {
            prob *= 1.0 - p;
        } else {
            let free = (1..=task.locations() as u8)
                .filter(|&l| built.object_at(l).is_none())
                .count();
            if p == 0.0 || built.object_at(read).is_some() {
                return 0.0;
            }
            prob *= p / free as f64;
            built.objects_pos[i] = read;
        }
    }
    prob
}

/// The posterior over a PickPlace environment's true state (see the module docs).
#[derive(Clone, Debug)]
pub struct Belief {
    task: Task,
    noise: Noise,
    /// The true states with positive probability, sorted, probabilities summing to 1.
    support: Vec<Outcome<State>>,
    scratch: Vec<Outcome<State>>,
    outcomes: Vec<Outcome<State>>,
}

impl Belief {
    /// A filter for `task` under `noise` (start it with [`Belief::reset`]).
    pub fn new(task: Task, noise: Noise) -> Belief {
        Belief {
            task,
            noise,
            support: Vec::new(),
            scratch: Vec::new(),
            outcomes: Vec::new(),
        }
    }

    /// The posterior: true states with their probabilities (sorted by state; they sum to 1).
    pub fn support(&self) -> &[Outcome<State>] {
        &self.support
    }

    /// Starts an episode from its first reading: the reset law's prior over the placements the
    /// reading allows, times the reading's likelihood.
    pub fn reset(&mut self, reading: &State) {
        self.scratch.clear();
        let mut s = State {
            arm_state: 0,
            objects_pos: [0; MAX_OBJECTS],
            ..*reading
        };
        place(self.task, &mut s, 0, 1.0, &mut self.scratch);
        let task = self.task;
        let noise = &self.noise;
        for o in &mut self.scratch {
            o.probability *= observation_probability(task, noise, &o.state, reading);
        }
        self.settle(reading);
    }

    /// The posterior after `action` was taken and `reading` seen.
    pub fn update(&mut self, action: usize, reading: &State) {
        let a = Action::from_index(action);
        self.scratch.clear();
        for prior in &self.support {
            if self.noise.has_dynamics() {
                noise::outcomes_into(self.task, &self.noise, &prior.state, a, &mut self.outcomes);
                for o in &self.outcomes {
                    self.scratch.push(Outcome {
                        state: o.state,
                        probability: prior.probability * o.probability,
                    });
                }
            } else {
                self.scratch.push(Outcome {
                    state: transition(&prior.state, a),
                    probability: prior.probability,
                });
            }
        }
        let (task, noise) = (self.task, &self.noise);
        for o in &mut self.scratch {
            o.probability *= observation_probability(task, noise, &o.state, reading);
        }
        self.settle(reading);
    }

    /// Drops the impossible states of `scratch`, merges equal ones (in state order, summing in
    /// that order) and normalises into `support`. A reading the model calls impossible (which
    /// the model's own environment never gives) restarts the belief on the reading itself.
    fn settle(&mut self, reading: &State) {
        self.scratch.retain(|o| o.probability > 0.0);
        self.scratch.sort_by_key(|o| o.state);
        self.support.clear();
        for o in &self.scratch {
            match self.support.last_mut() {
                Some(last) if last.state == o.state => last.probability += o.probability,
                _ => self.support.push(*o),
            }
        }
        let total: f64 = self.support.iter().map(|o| o.probability).sum();
        if total > 0.0 {
            for o in &mut self.support {
                o.probability /= total;
            }
        } else {
            self.support.push(Outcome {
                state: *reading,
                probability: 1.0,
            });
        }
    }

    /// What the agent sees: `reading` with every object's marginal over its positions.
    pub fn state(&self, reading: &State) -> BeliefState {
        let mut marginals = [[0.0f32; MAX_BELIEF_LOCATIONS + 1]; MAX_OBJECTS];
        let mut sums = [[0.0f64; MAX_BELIEF_LOCATIONS + 1]; MAX_OBJECTS];
        for o in &self.support {
            for (i, row) in sums[..self.task.objects()].iter_mut().enumerate() {
                row[o.state.objects_pos[i] as usize] += o.probability;
            }
        }
        for (row, sum) in marginals.iter_mut().zip(&sums) {
            for (m, s) in row.iter_mut().zip(sum) {
                *m = *s as f32;
            }
        }
        BeliefState {
            reading: *reading,
            marginals,
        }
    }
}

/// The reset law's placements of objects `i..` into `s` (arm and targets fixed), each with its
/// probability given them: the ordered placement uniform, times each target's probability
/// given the placement (1 over the locations other than its object's and the earlier targets';
/// 0 where it is its own object's location).
fn place(task: Task, s: &mut State, i: usize, p: f64, out: &mut Vec<Outcome<State>>) {
    let (n, m) = (task.objects(), task.locations() as u8);
    if i == n {
        let mut q = p;
        for k in 0..n {
            let (pos, target) = (s.objects_pos[k], s.target_pos[k]);
            if pos == target {
                return;
            }
            let earlier = &s.target_pos[..k];
            let count = (1..=m)
                .filter(|&l| l != pos && !earlier.contains(&l))
                .count();
            q /= count as f64;
        }
        out.push(Outcome {
            state: *s,
            probability: q,
        });
        return;
    }
    let free = (1..=m)
        .filter(|&l| l != s.arm_pos && !s.objects_pos[..i].contains(&l))
        .count();
    for loc in 1..=m {
        if loc == s.arm_pos || s.objects_pos[..i].contains(&loc) {
            continue;
        }
        s.objects_pos[i] = loc;
        place(task, s, i + 1, p / free as f64, out);
    }
    s.objects_pos[i] = 0;
}

/// What a belief agent observes: the sensor's reading (the arm, its load and the targets are
/// exact in it) and each object's marginal over positions 0..=M (0: carried).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeliefState {
    /// The last reading.
    pub reading: State,
    /// `marginals[i][L]`: the probability that object i is at position L.
    pub marginals: [[f32; MAX_BELIEF_LOCATIONS + 1]; MAX_OBJECTS],
}

impl BeliefState {
    /// The belief that is certain of `s`.
    pub fn certain(task: Task, s: &State) -> BeliefState {
        let mut marginals = [[0.0f32; MAX_BELIEF_LOCATIONS + 1]; MAX_OBJECTS];
        for (i, row) in marginals[..task.objects()].iter_mut().enumerate() {
            row[s.objects_pos[i] as usize] = 1.0;
        }
        BeliefState {
            reading: *s,
            marginals,
        }
    }

    /// The most probable position of every object (the first on ties): the state the goal view
    /// reads.
    pub fn likeliest(&self, task: Task) -> State {
        let mut s = self.reading;
        for i in 0..task.objects() {
            let row = &self.marginals[i][..=task.locations()];
            let mut best = 0;
            for (l, &p) in row.iter().enumerate() {
                if p > row[best] {
                    best = l;
                }
            }
            s.objects_pos[i] = best as u8;
        }
        s
    }
}

/// Writes the expected `encoding` of the belief `b` into `out` (of `encoding.len(task)`): see
/// the module docs. `raw` has no expected form (config validation refuses it).
pub fn encode_expected(encoding: Encoding, task: Task, b: &BeliefState, out: &mut [f32]) {
    let (n, m) = (task.objects(), task.locations());
    let r = &b.reading;
    let order = match encoding {
        Encoding::OneHot => {
            let mut o = [0u8; MAX_OBJECTS];
            for (i, slot) in o[..n].iter_mut().enumerate() {
                *slot = i as u8;
            }
            o
        }
        Encoding::OneHotSorted | Encoding::Relational => canonical_order(n, r),
        Encoding::Raw | Encoding::Entity => {
            // The reading itself: validation keeps belief agents off `raw` and `entity`.
            return encoding.encode(task, r, out);
        }
    };
    out.fill(0.0);
    out[r.arm_pos as usize - 1] = 1.0;
    let carried_slot = match r.arm_state {
        0 => 0,
        held => (0..n)
            .position(|k| order[k] as usize + 1 == held as usize)
            .map_or(0, |k| k + 1),
    };
    out[m + carried_slot] = 1.0;
    let mut base = m + n + 1;
    for &i in &order[..n] {
        out[base..base + m + 1].copy_from_slice(&b.marginals[i as usize][..=m]);
        base += m + 1;
    }
    for &i in &order[..n] {
        let target = r.target_pos[i as usize];
        if target > 0 {
            out[base + target as usize - 1] = 1.0;
        }
        base += m;
    }
    if encoding != Encoding::Relational {
        return;
    }
    for (k, rel) in out[base..].chunks_exact_mut(4).enumerate() {
        let i = order[k] as usize;
        let target = r.target_pos[i] as usize;
        rel[0] = b.marginals[i][target];
        rel[1] = b.marginals[i][r.arm_pos as usize];
        rel[2] = if target == r.arm_pos as usize {
            1.0
        } else {
            0.0
        };
        let mut other = 0.0f32;
        for j in (0..n).filter(|&j| j != i) {
            other += b.marginals[j][target];
        }
        rel[3] = other;
    }
}

/// The belief MDP of a [`PickPlace`]: every observation is a [`BeliefState`] from the exact
/// filter, the reward and termination are the wrapped environment's (on the true state).
#[derive(Clone, Debug)]
pub struct BeliefEnv {
    /// The wrapped environment, whose readings the filter reads.
    pub env: PickPlace,
    belief: Belief,
    current: BeliefState,
}

impl BeliefEnv {
    /// The belief MDP of `env`, already reset on `env`'s current reading.
    pub fn new(env: PickPlace) -> BeliefEnv {
        let mut belief = Belief::new(env.task, env.noise().clone());
        let reading = env.state();
        belief.reset(&reading);
        let current = belief.state(&reading);
        BeliefEnv {
            env,
            belief,
            current,
        }
    }

    /// The filter (its posterior over true states).
    pub fn belief(&self) -> &Belief {
        &self.belief
    }
}

impl Env for BeliefEnv {
    type State = BeliefState;

    fn num_actions(&self) -> usize {
        self.env.num_actions()
    }
    fn obs_len(&self) -> usize {
        self.env.obs_len()
    }
    fn reset(&mut self, seed: Option<u64>) -> BeliefState {
        let reading = self.env.reset(seed);
        self.belief.reset(&reading);
        self.current = self.belief.state(&reading);
        self.current
    }
    fn step(&mut self, action: usize) -> Step<BeliefState> {
        let step = self.env.step(action);
        self.belief.update(action, &step.state);
        self.current = self.belief.state(&step.state);
        Step {
            state: self.current,
            reward: step.reward,
            terminated: step.terminated,
            truncated: step.truncated,
        }
    }
    fn state(&self) -> BeliefState {
        self.current
    }
    fn true_state(&self) -> BeliefState {
        BeliefState::certain(self.env.task, &self.env.true_state())
    }
    fn valid_actions(&self, state: &BeliefState, mask: &mut [bool]) {
        self.env.valid_actions(&state.reading, mask)
    }
    fn wait_action(&self, state: &BeliefState) -> Option<usize> {
        self.env.wait_action(&state.reading)
    }
    fn encode(&self, state: &BeliefState, out: &mut [f32]) {
        encode_expected(self.env.encoding, self.env.task, state, out)
    }
    fn generator(&mut self) -> Option<&mut crate::seed::Rng> {
        self.env.generator()
    }
}

/// The goal view of the likeliest state (potential shaping reads its distance). Hindsight
/// relabelling is not offered for belief agents (config validation refuses it): a relabelled
/// belief would need the posterior under another goal.
impl GoalEnv for BeliefEnv {
    type Goal = [u8; MAX_OBJECTS];

    fn achieved_goal(&self, state: &BeliefState) -> Self::Goal {
        state.likeliest(self.env.task).objects_pos
    }
    fn desired_goal(&self, state: &BeliefState) -> Self::Goal {
        state.reading.target_pos
    }
    fn with_desired_goal(&self, state: &BeliefState, goal: Self::Goal) -> BeliefState {
        let mut b = *state;
        b.reading.target_pos = goal;
        b
    }
    fn reward(&self, state: &BeliefState, action: usize, next: &BeliefState) -> f64 {
        let task = self.env.task;
        self.env
            .reward(&state.likeliest(task), action, &next.likeliest(task))
    }
    fn is_done(&self, state: &BeliefState, action: usize, next: &BeliefState) -> bool {
        let task = self.env.task;
        self.env
            .is_done(&state.likeliest(task), action, &next.likeliest(task))
    }
    fn goal_distance(&self, state: &BeliefState) -> u32 {
        state.likeliest(self.env.task).misplaced() as u32
    }
}

/// A belief agent acting on a plain [`PickPlace`]'s readings: it keeps its own filter (reset at
/// every episode's start, updated with its last action and each new reading) and hands the
/// belief to `inner`, a policy of the belief MDP.
pub struct BeliefPolicy<P> {
    env: BeliefEnv,
    inner: P,
    last_action: Option<usize>,
}

impl<P: super::policy::Policy<BeliefEnv>> BeliefPolicy<P> {
    /// `inner` acting through a filter for `env`'s task and noise.
    pub fn new(env: &PickPlace, inner: P) -> BeliefPolicy<P> {
        BeliefPolicy {
            env: BeliefEnv::new(env.clone()),
            inner,
            last_action: None,
        }
    }

    /// The belief policy's current posterior.
    pub fn belief(&self) -> &Belief {
        &self.env.belief
    }
}

impl<P: super::policy::Policy<BeliefEnv>> super::policy::Policy<PickPlace> for BeliefPolicy<P> {
    fn reset(&mut self, _env: &PickPlace, obs: &State) {
        self.env.belief.reset(obs);
        self.env.current = self.env.belief.state(obs);
        self.last_action = None;
        let current = self.env.current;
        self.inner.reset(&self.env, &current);
    }

    fn act(&mut self, _env: &PickPlace, obs: &State, t: u32) -> usize {
        match self.last_action {
            Some(a) if t > 0 => {
                self.env.belief.update(a, obs);
                self.env.current = self.env.belief.state(obs);
            }
            // The first action after `reset` on this reading: the belief is already its prior.
            None if t == 0 && self.env.current.reading == *obs => {}
            // Asked without a reset, or out of turn: start over from this reading.
            _ => {
                self.env.belief.reset(obs);
                self.env.current = self.env.belief.state(obs);
            }
        }
        let current = self.env.current;
        let a = self.inner.act(&self.env, &current, t);
        self.last_action = Some(a);
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::RewardKind;
    use crate::env::noise::tests::{random_state, st};
    use crate::seed;
    use proptest::prelude::*;

    fn two() -> Task {
        Task::new(2, 6).unwrap()
    }

    fn sensor(p: f64) -> Noise {
        Noise {
            sensor: p,
            ..Noise::default()
        }
    }

    /// The likelihood is the probability `observations` enumerates each reading with, and 0
    /// for every other valid reading.
    #[test]
    fn likelihood_matches_the_enumerated_observations() {
        let mut rng = seed::episode(7);
        for task in [two(), Task::new(3, 5).unwrap(), Task::new(1, 3).unwrap()] {
            for p in [0.0, 0.2, 0.5] {
                let noise = sensor(p);
                for _ in 0..200 {
                    let s = random_state(task, &mut rng);
                    let listed = noise::observations(task, &noise, &s);
                    for o in &listed {
                        let q = observation_probability(task, &noise, &s, &o.state);
                        assert!((q - o.probability).abs() < 1e-12, "{s:?} {o:?} {q}");
                    }
                    let other = random_state(task, &mut rng);
                    let listed_p = listed
                        .iter()
                        .find(|o| o.state == other)
                        .map_or(0.0, |o| o.probability);
                    let q = observation_probability(task, &noise, &s, &other);
                    assert!((q - listed_p).abs() < 1e-12);
                }
            }
        }
    }

    /// The reset prior over (2,6) placements is the reset law conditioned on the reading's
    /// arm and targets: compared with `Task::starts` filtered and renormalised by hand.
    #[test]
    fn reset_prior_is_the_conditioned_reset_law() {
        let task = two();
        let starts = task.starts(10_000).unwrap();
        let reading = st(task, &[3, 0, 1, 5, 2, 6]);
        let mut b = Belief::new(task, Noise::default());
        b.reset(&reading);
        assert_eq!(b.support().len(), 1);
        assert_eq!(b.support()[0].state, reading);
        // Sensor noise so large that the reading says little: the posterior ∝ prior ×
        // likelihood, checked against the enumerated reset law.
        let noise = sensor(0.9);
        let mut b = Belief::new(task, noise.clone());
        b.reset(&reading);
        let mut expected: Vec<(State, f64)> = starts
            .iter()
            .filter(|(s, _)| s.arm_pos == 3 && s.target_pos[..2] == [2, 6])
            .map(|(s, p)| (*s, p * observation_probability(task, &noise, s, &reading)))
            .filter(|(_, p)| *p > 0.0)
            .collect();
        let total: f64 = expected.iter().map(|(_, p)| p).sum();
        expected.iter_mut().for_each(|(_, p)| *p /= total);
        expected.sort_by_key(|a| a.0);
        assert_eq!(b.support().len(), expected.len());
        for (o, (s, p)) in b.support().iter().zip(&expected) {
            assert_eq!(o.state, *s);
            assert!((o.probability - p).abs() < 1e-12);
        }
    }

    /// Reading after reading of objects that stay put, the belief settles on the truth: with
    /// p = 0.2 on (2,6) a handful of readings put > 0.99 on it.
    #[test]
    fn the_belief_concentrates_on_the_truth() {
        let task = two();
        let env =
            PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Relational, sensor(0.2))
                .unwrap();
        let mut env = BeliefEnv::new(env);
        for seed in 0..20 {
            env.reset(Some(seed));
            let truth = env.env.true_state();
            // Moving the arm to its own location changes nothing: only readings arrive.
            let wait = env.wait_action(&env.state()).unwrap();
            for _ in 0..8 {
                env.step(wait);
            }
            let top = env
                .belief()
                .support()
                .iter()
                .find(|o| o.state == truth)
                .unwrap();
            assert!(top.probability > 0.99, "seed {seed}: {top:?}");
        }
    }

    proptest! {
        /// A certain belief encodes exactly as the state does, for every encoding a belief
        /// agent may use: with fully observed noise a belief agent is the plain agent.
        #[test]
        fn a_certain_belief_encodes_as_the_state(seed in any::<u64>(), n in 1usize..=4, extra in 1usize..=5) {
            let task = Task::new(n, n + extra).unwrap();
            let s = random_state(task, &mut seed::episode(seed));
            for encoding in [Encoding::OneHot, Encoding::OneHotSorted, Encoding::Relational] {
                let mut plain = vec![0.0; encoding.len(task)];
                encoding.encode(task, &s, &mut plain);
                let mut expected = vec![f32::NAN; encoding.len(task)];
                encode_expected(encoding, task, &BeliefState::certain(task, &s), &mut expected);
                prop_assert_eq!(plain.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                    expected.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
            }
        }

        /// The posterior is a distribution over states the readings allow, and the true state is
        /// always in it (the filter never rules out what happened), under sensor noise with and
        /// without noisy dynamics.
        #[test]
        fn the_truth_stays_in_the_posterior(seed in any::<u64>(), actions in proptest::collection::vec(0usize..8, 1..25), push in prop_oneof![Just(0.0), Just(0.3)]) {
            let task = two();
            let noise = Noise { sensor: 0.3, push, grasp: 0.1, ..Noise::default() };
            let env = PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Relational, noise).unwrap();
            let mut env = BeliefEnv::new(env);
            env.reset(Some(seed));
            for &a in &actions {
                let step = env.step(a);
                let support = env.belief().support();
                let total: f64 = support.iter().map(|o| o.probability).sum();
                prop_assert!((total - 1.0).abs() < 1e-9);
                let truth = env.env.true_state();
                prop_assert!(support.iter().any(|o| o.state == truth));
                let marg: f32 = step.state.marginals[0].iter().sum();
                prop_assert!((marg - 1.0).abs() < 1e-5);
                if step.terminated { break; }
            }
        }
    }
}
