//! stochastic › solver: the exact optimum under the fully observed noise kinds — finite-horizon
//! value iteration over the states reachable from a start (success first, then expected
//! steps, then return), V* under a discount, and the tables solved once per target tuple.

use rustc_hash::FxHashMap as HashMap;

use crate::env::noise::{self, Noise, NoiseError};
use crate::env::pick_place::{Action, MAX_OBJECTS, State, Task, is_done};
use crate::env::{Outcome, RewardKind};
use crate::error::EnvError;

/// Why no exact optimum was computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    #[error(transparent)]
    Noise(#[from] NoiseError),

    #[error("the start is not a state of the task: {0}")]
    Start(#[from] EnvError),

    /// A start whose targets no state reaches ([`Task::check_goal`]).
    #[error("{0}")]
    Goal(EnvError),

    #[error(
        "exact optimisation of the ({objects},{locations}) task under this noise would need up \
         to {needed} {what}, more than the limit of {limit}, and up to {gib:.2} GiB of memory per \
         table; raise the limit where memory allows (--max-transitions, SolverLimits), or use a \
         smaller task or the replan policy",
        gib = *memory as f64 / GIB
    )]
    TooLarge {
        objects: usize,
        locations: usize,
        what: &'static str,
        needed: u128,
        limit: u64,
        /// [`StochasticSolver::memory_bound`] of the refused solve, in bytes.
        memory: u128,
    },

    #[error("discount factor {got} is invalid: expected a number in [0, 1]")]
    Discount { got: f64 },

    #[error(
        "value iteration did not converge in {sweeps} sweeps (last change {change:e}); a \
         discount factor below 1 converges"
    )]
    NotConverged { sweeps: usize, change: f64 },
}

/// Exact optimisation of one task under one noise model and reward.
#[derive(Clone, Debug)]
pub struct StochasticSolver {
    /// The task.
    pub task: Task,
    /// Its noise (sensor noise is ignored: the solver reads true states).
    pub noise: Noise,
    /// The reward V* and the expected return are computed with.
    pub reward: RewardKind,
    /// The caps a solve is checked against before anything is allocated.
    pub limits: SolverLimits,
}

/// The caps of one solve (one target tuple's table), each compared with its bound
/// ([`StochasticSolver::state_bound`], [`StochasticSolver::transition_bound`], the state
/// bound × T) before anything is allocated: what fits the caps fits in memory
/// ([`StochasticSolver::memory_bound`]). `eval`, `plan`, `sim` take `--max-transitions`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SolverLimits {
    /// Most reachable states a solve may hold.
    pub max_states: u64,
    /// Most transitions a solve may store, [`BYTES_PER_TRANSITION`] each.
    pub max_transitions: u64,
    /// Most (state, step) policy entries a solve may store, 1 byte each.
    pub max_policy_entries: u64,
}

impl SolverLimits {
    /// The default caps: 1 M states, 40 M transitions (about 0.8 GB; (4,12) under push noise
    /// needs 26 M), 100 M policy entries — every task up to (3,8) under any noise, and (4,12)
    /// under push or grasp noise alone.
    pub const DEFAULT: SolverLimits = SolverLimits {
        max_states: 1_000_000,
        max_transitions: 40_000_000,
        max_policy_entries: 100_000_000,
    };

    /// These caps with at most `n` transitions.
    pub fn with_max_transitions(self, n: u64) -> SolverLimits {
        SolverLimits {
            max_transitions: n,
            ..self
        }
    }
}

impl Default for SolverLimits {
    fn default() -> Self {
        SolverLimits::DEFAULT
    }
}

/// The memory one stored transition takes: its next state's index (4 bytes), probability and
/// reward (8 each).
pub const BYTES_PER_TRANSITION: u64 = 20;

/// Bytes in a GiB.
const GIB: f64 = (1u64 << 30) as f64;

/// What the optimal policy achieves from one state with the whole step limit ahead.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct StateValue {
    /// The largest probability of solving the task within the step limit T.
    pub success_probability: f64,
    /// E[min(τ, T)]: the fewest expected steps among the policies that reach
    /// `success_probability`.
    pub expected_steps: f64,
    /// The expected undiscounted return of that policy (rewards summed until the task is solved
    /// or T steps have passed).
    pub expected_return: f64,
}

/// The exact optimum from one start (or from several with the same targets) for one step
/// limit, and its policy.
#[derive(Clone, Debug)]
pub struct Solution {
    /// The largest probability of solving the task within `horizon` steps from the (first)
    /// start.
    pub success_probability: f64,
    /// E[min(τ, T)] under the optimal policy from the (first) start: the fewest expected steps
    /// among the policies that reach `success_probability`.
    pub expected_steps: f64,
    /// The expected undiscounted return of the optimal policy from the (first) start.
    pub expected_return: f64,
    /// T, the step limit.
    pub horizon: u32,
    /// Reachable states (solved ones included).
    pub states: usize,
    /// Stored transitions (state, action, next state).
    pub transitions: usize,
    /// The noise has sensor noise, which the solver ignores: these are the numbers of the fully
    /// observed task, an upper bound on the success probability of any policy that acts on
    /// observations.
    pub upper_bound: bool,
    /// The targets of every state on the table.
    pub targets: [u8; MAX_OBJECTS],
    index: HashMap<State, u32>,
    done: Vec<bool>,
    /// `policy[(k − 1) · states + i]`: the action index in state i with k steps left.
    policy: Vec<u8>,
    /// The value of every state with `horizon` steps left.
    values: Vec<StateValue>,
    /// V* of every state under the discount asked for, if one was.
    discounted: Option<Vec<f64>>,
}

impl Solution {
    /// Whether `state` is on the table (reachable from a start it was solved from).
    pub fn contains(&self, state: &State) -> bool {
        self.index.contains_key(state)
    }

    /// The optimal action in `state` after `t` steps (0-based); `None` off the table: a state
    /// not reachable from the start, a solved one, or `t ≥ horizon`.
    pub fn action(&self, state: &State, t: u32) -> Option<Action> {
        if t >= self.horizon {
            return None;
        }
        let i = *self.index.get(state)? as usize;
        if self.done[i] {
            return None;
        }
        let k = (self.horizon - t) as usize;
        Some(Action::from_index(
            self.policy[(k - 1) * self.done.len() + i] as usize,
        ))
    }

    /// What the optimal policy achieves from `state` with the whole `horizon` ahead; `None`
    /// off the table.
    pub fn value(&self, state: &State) -> Option<StateValue> {
        self.index.get(state).map(|&i| self.values[i as usize])
    }

    /// V*(`state`) under the discount the table was solved with; `None` off the table or when
    /// no discount was given.
    pub fn optimal_value(&self, state: &State) -> Option<f64> {
        let v = self.discounted.as_ref()?;
        self.index.get(state).map(|&i| v[i as usize])
    }

    /// Entries of the policy table (states × horizon): the measure of its memory.
    pub fn policy_entries(&self) -> usize {
        self.policy.len()
    }
}

/// Tables of the optimal policy, one per target tuple: the table of a state's targets holds
/// its optimal action when the state was reachable from a start that table was solved from.
#[derive(Clone, Debug, Default)]
pub struct Tables {
    pub(super) by_targets: HashMap<[u8; MAX_OBJECTS], Solution>,
    entries: usize,
}

impl Tables {
    /// The table holding `state`, if any.
    pub fn get(&self, state: &State) -> Option<&Solution> {
        self.by_targets
            .get(&state.target_pos)
            .filter(|s| s.contains(state))
    }

    /// Adds `solution`, replacing the table of the same targets.
    pub fn insert(&mut self, solution: Solution) {
        self.entries += solution.policy_entries();
        if let Some(old) = self.by_targets.insert(solution.targets, solution) {
            self.entries -= old.policy_entries();
        }
    }

    /// Forgets every table.
    pub fn clear(&mut self) {
        self.by_targets.clear();
        self.entries = 0;
    }

    /// Number of tables.
    pub fn len(&self) -> usize {
        self.by_targets.len()
    }

    /// No table at all.
    pub fn is_empty(&self) -> bool {
        self.by_targets.is_empty()
    }

    /// Policy entries over every table.
    pub fn policy_entries(&self) -> usize {
        self.entries
    }
}

/// The numbers the comparison with an agent needs, from one start.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Optimum {
    /// See [`Solution::success_probability`].
    pub success_probability: f64,
    /// See [`Solution::expected_steps`].
    pub expected_steps: f64,
    /// See [`Solution::expected_return`].
    pub expected_return: f64,
    /// V*(s0) under the discount factor asked for.
    pub optimal_value: f64,
    /// Reachable states.
    pub states: usize,
    /// See [`Solution::upper_bound`].
    pub upper_bound: bool,
}

/// The reachable part of the MDP: states in discovery order (the starts first), and per state
/// and action the range of its outcomes.
pub(super) struct Graph {
    pub(super) states: Vec<State>,
    pub(super) index: HashMap<State, u32>,
    pub(super) done: Vec<bool>,
    /// `offsets[i · A + a] .. offsets[i · A + a + 1]`: the outcomes of action a in state i
    /// (empty for solved states, which end the episode).
    pub(super) offsets: Vec<u32>,
    pub(super) next: Vec<u32>,
    pub(super) prob: Vec<f64>,
    /// The reward of each outcome.
    pub(super) reward: Vec<f64>,
}

impl Graph {
    /// The outcomes (edge indices) of action `a` in state `i`, of `actions` per state.
    pub(super) fn edges(&self, i: usize, a: usize, actions: usize) -> std::ops::Range<usize> {
        self.offsets[i * actions + a] as usize..self.offsets[i * actions + a + 1] as usize
    }
}

/// Tolerance of the ties of the expected steps and returns, and of value iteration's
/// convergence.
pub(super) const TIE: f64 = 1e-12;

/// Success probabilities closer than this are a tie, which fewer expected steps break: the
/// issue's definition of the optimum (success first, strictly, up to rounding). It has a price
/// the README reports: success gains far too small to measure (of order 10⁻⁹, some 10¹²
/// episodes to see one) are bought with more expected steps ((2,6), slip 0.05, T = 30: 9.05
/// expected steps, against 8.48 with ties at 10⁻⁶), so under slip noise replanning can be the
/// faster policy while the optimum is the surer one.
pub const SUCCESS_TIE: f64 = 1e-12;

impl StochasticSolver {
    /// A solver for `task` under `noise` (checked against the task), with the default caps
    /// ([`SolverLimits::DEFAULT`]: every task up to (3,8) under any noise, and (4,12) under
    /// push or grasp noise alone).
    pub fn new(task: Task, noise: Noise, reward: RewardKind) -> Result<Self, SolveError> {
        noise.validate(task)?;
        Ok(StochasticSolver {
            task,
            noise,
            reward,
            limits: SolverLimits::DEFAULT,
        })
    }

    /// This solver with the caps `limits`.
    pub fn with_limits(self, limits: SolverLimits) -> Self {
        StochasticSolver { limits, ..self }
    }

    /// Refuses a start that is no state of the task, or whose goal no state reaches.
    pub(super) fn check_start(&self, start: &State) -> Result<(), SolveError> {
        self.task.check_state(start)?;
        self.task.check_goal(start).map_err(SolveError::Goal)
    }

    /// The bound on reachable states of one target tuple: M · (M!/(M−N)! + N · M!/(M−N+1)!).
    pub fn state_bound(&self) -> u128 {
        let (n, m) = (self.task.objects() as u128, self.task.locations() as u128);
        let perm = |k: u128| (0..k).fold(1u128, |acc, i| acc.saturating_mul(m - i));
        m.saturating_mul(perm(n).saturating_add(n.saturating_mul(perm(n - 1))))
    }

    /// The bound on stored transitions: the state bound times, per state, the most outcomes
    /// of every action (a pick ×2 with grasp noise, a move ×3 with move noise and ×2 with slip,
    /// everything × (1 + 2N) with push).
    pub fn transition_bound(&self) -> u128 {
        let (n, m) = (self.task.objects() as u128, self.task.locations() as u128);
        let positive = |scalar: f64, array: &Option<Vec<f64>>| match array {
            Some(v) => v.iter().any(|&p| p > 0.0),
            None => scalar > 0.0,
        };
        let grasp = if positive(self.noise.grasp, &self.noise.grasp_at) {
            2
        } else {
            1
        };
        let slip = if positive(self.noise.slip, &self.noise.slip_at) {
            2
        } else {
            1
        };
        let moves = if self.noise.move_ > 0.0 { 3 } else { 1 };
        let push = if self.noise.push > 0.0 { 1 + 2 * n } else { 1 };
        // Pick, place, the move to the arm's own location, and the M − 1 others.
        let per_state = push * (grasp + 1 + 1 + (m - 1) * moves * slip);
        self.state_bound().saturating_mul(per_state)
    }

    /// The most memory one solve (one target tuple's table) for step limit `horizon` takes, in
    /// bytes: [`BYTES_PER_TRANSITION`] per transition of the bound, and per state of the bound
    /// its copy, its hash-map entry (with the map's spare buckets: up to 16/7 of an entry and
    /// its control byte), its flag, the outcome offsets of its actions (4 bytes each), the
    /// three values of the backward induction (24 bytes each), its policy entries (1 byte per
    /// step) and V* (8 bytes).
    pub fn memory_bound(&self, horizon: u32) -> u128 {
        let state = std::mem::size_of::<State>() as u128;
        let entry = std::mem::size_of::<(State, u32)>() as u128 + 1;
        let actions = self.task.num_actions() as u128;
        let per_state = state + entry * 16 / 7 + 1 + 4 * actions + 3 * 24 + horizon as u128 + 8;
        self.transition_bound()
            .saturating_mul(BYTES_PER_TRANSITION as u128)
            .saturating_add(self.state_bound().saturating_mul(per_state))
    }

    /// Refuses a solve (of one target tuple) whose bounds exceed the limits, before anything
    /// is allocated.
    pub fn check_size(&self, horizon: u32) -> Result<(), SolveError> {
        let too_large = |what, needed: u128, limit: u64| {
            if needed > limit as u128 {
                Err(SolveError::TooLarge {
                    objects: self.task.objects(),
                    locations: self.task.locations(),
                    what,
                    needed,
                    limit,
                    memory: self.memory_bound(horizon),
                })
            } else {
                Ok(())
            }
        };
        let states = self.state_bound();
        too_large("reachable states", states, self.limits.max_states)?;
        too_large(
            "transitions",
            self.transition_bound(),
            self.limits.max_transitions,
        )?;
        too_large(
            "policy entries (states x step limit)",
            states.saturating_mul(horizon as u128),
            self.limits.max_policy_entries,
        )
    }

    /// The optimal policy from `start` for step limit `horizon`, with its success probability,
    /// expected steps and expected return (see the module docs).
    pub fn solve(&self, start: &State, horizon: u32) -> Result<Solution, SolveError> {
        self.solve_group(std::slice::from_ref(start), horizon, None)
    }

    /// V*(start) under discount `gamma` ∈ [0, 1]: Gauss–Seidel value iteration to a change
    /// below 1e-12 over the reachable states, every action allowed.
    pub fn optimal_value(&self, start: &State, gamma: f64) -> Result<f64, SolveError> {
        self.check_start(start)?;
        check_discount(gamma)?;
        self.check_size(0)?;
        let graph = self.graph(std::slice::from_ref(start));
        Ok(discounted(&graph, self.task.num_actions(), gamma)?[0])
    }

    /// [`StochasticSolver::solve`] and [`StochasticSolver::optimal_value`] from one
    /// enumeration of the reachable states.
    pub fn optimum(&self, start: &State, horizon: u32, gamma: f64) -> Result<Optimum, SolveError> {
        let solution = self.solve_group(std::slice::from_ref(start), horizon, Some(gamma))?;
        Ok(Optimum {
            success_probability: solution.success_probability,
            expected_steps: solution.expected_steps,
            expected_return: solution.expected_return,
            optimal_value: solution
                .optimal_value(start)
                .expect("the start is on its table"),
            states: solution.states,
            upper_bound: solution.upper_bound,
        })
    }

    /// One table per target tuple of `starts`, each rooted at every start with those targets,
    /// with V* under `gamma` when given: afterwards every start is on its table (the exact
    /// figures of every start from one solve per target tuple).
    pub fn tables(
        &self,
        starts: &[State],
        horizon: u32,
        gamma: Option<f64>,
    ) -> Result<Tables, SolveError> {
        let mut groups: Vec<([u8; MAX_OBJECTS], Vec<State>)> = Vec::new();
        let mut group_of: HashMap<[u8; MAX_OBJECTS], usize> = HashMap::default();
        for s in starts {
            let k = *group_of.entry(s.target_pos).or_insert_with(|| {
                groups.push((s.target_pos, Vec::new()));
                groups.len() - 1
            });
            groups[k].1.push(*s);
        }
        let mut tables = Tables::default();
        for (_, roots) in groups {
            tables.insert(self.solve_group(&roots, horizon, gamma)?);
        }
        Ok(tables)
    }

    /// The table of `roots` (non-empty, all with the same targets).
    fn solve_group(
        &self,
        roots: &[State],
        horizon: u32,
        gamma: Option<f64>,
    ) -> Result<Solution, SolveError> {
        for r in roots {
            self.check_start(r)?;
        }
        if let Some(g) = gamma {
            check_discount(g)?;
        }
        self.check_size(horizon)?;
        assert!(
            roots.iter().all(|r| r.target_pos == roots[0].target_pos),
            "one table per target tuple"
        );
        let graph = self.graph(roots);
        let discounted = gamma
            .map(|g| discounted(&graph, self.task.num_actions(), g))
            .transpose()?;
        Ok(self.finite_horizon(graph, horizon, discounted, None))
    }

    /// Breadth-first enumeration of the states reachable from `roots` (sizes checked by the
    /// caller).
    pub(super) fn graph(&self, roots: &[State]) -> Graph {
        let actions = self.task.num_actions();
        let mut g = Graph {
            states: Vec::new(),
            index: HashMap::default(),
            done: Vec::new(),
            offsets: vec![0],
            next: Vec::new(),
            prob: Vec::new(),
            reward: Vec::new(),
        };
        for r in roots {
            if !g.index.contains_key(r) {
                g.index.insert(*r, g.states.len() as u32);
                g.states.push(*r);
            }
        }
        let mut scratch: Vec<Outcome<State>> = Vec::new();
        let mut i = 0;
        while i < g.states.len() {
            let s = g.states[i];
            let done = is_done(&s);
            g.done.push(done);
            for a in 0..actions {
                if !done {
                    let action = Action::from_index(a);
                    noise::outcomes_into(self.task, &self.noise, &s, action, &mut scratch);
                    for o in &scratch {
                        let j = *g.index.entry(o.state).or_insert_with(|| {
                            g.states.push(o.state);
                            g.states.len() as u32 - 1
                        });
                        g.next.push(j);
                        g.prob.push(o.probability);
                        g.reward.push(self.reward.reward(&s, action, &o.state));
                    }
                }
                g.offsets.push(g.next.len() as u32);
            }
            i += 1;
        }
        g
    }

    /// The lexicographic optimum (success, then fewer expected steps, then return) of `g`
    /// within `horizon` steps, over the actions `allowed` lets a state take (flags per state
    /// and action, `states × actions`; `None`: every action; a state allowed none takes any).
    pub(super) fn finite_horizon(
        &self,
        g: Graph,
        horizon: u32,
        discounted: Option<Vec<f64>>,
        allowed: Option<&[bool]>,
    ) -> Solution {
        let (policy, values) = self.lexicographic(&g, horizon, allowed);
        let first = values[0];
        Solution {
            success_probability: first.success_probability,
            expected_steps: first.expected_steps,
            expected_return: first.expected_return,
            horizon,
            states: g.states.len(),
            transitions: g.next.len(),
            upper_bound: self.noise.has_sensor(),
            targets: g.states[0].target_pos,
            index: g.index,
            done: g.done,
            policy,
            values,
            discounted,
        }
    }

    /// [`StochasticSolver::finite_horizon`]'s backward induction: the policy
    /// (`policy[(k − 1) · states + i]`, k steps left) and every state's value with the whole
    /// horizon ahead.
    pub(super) fn lexicographic(
        &self,
        g: &Graph,
        horizon: u32,
        allowed: Option<&[bool]>,
    ) -> (Vec<u8>, Vec<StateValue>) {
        let n = g.states.len();
        let actions = self.task.num_actions();
        // The values with k − 1 steps left; solved states count as success with no further
        // steps or rewards.
        let init = |i: usize| StateValue {
            success_probability: if g.done[i] { 1.0 } else { 0.0 },
            expected_steps: 0.0,
            expected_return: 0.0,
        };
        let mut prev: Vec<StateValue> = (0..n).map(init).collect();
        let mut cur = prev.clone();
        let mut policy = vec![0u8; horizon as usize * n];
        let zero = StateValue {
            success_probability: 0.0,
            expected_steps: 0.0,
            expected_return: 0.0,
        };
        let mut q = vec![zero; actions];
        for k in 1..=horizon as usize {
            for i in 0..n {
                if g.done[i] {
                    continue;
                }
                for (a, qa) in q.iter_mut().enumerate() {
                    let range = g.offsets[i * actions + a] as usize
                        ..g.offsets[i * actions + a + 1] as usize;
                    let (mut p, mut steps, mut ret) = (0.0, 0.0, 0.0);
                    for e in range {
                        let v = &prev[g.next[e] as usize];
                        p += g.prob[e] * v.success_probability;
                        steps += g.prob[e] * v.expected_steps;
                        ret += g.prob[e] * (g.reward[e] + v.expected_return);
                    }
                    *qa = StateValue {
                        success_probability: p,
                        expected_steps: 1.0 + steps,
                        expected_return: ret,
                    };
                }
                let row = allowed
                    .map(|f| &f[i * actions..(i + 1) * actions])
                    .filter(|row| row.iter().any(|&x| x));
                let allows = |a: usize| row.is_none_or(|row| row[a]);
                let best_p = q
                    .iter()
                    .enumerate()
                    .filter(|&(a, _)| allows(a))
                    .map(|(_, x)| x.success_probability)
                    .fold(f64::NEG_INFINITY, f64::max);
                // Among the actions reaching the best success probability: the fewest
                // expected steps, then the largest expected return, then the lowest index.
                let mut best = usize::MAX;
                for (a, v) in q.iter().enumerate() {
                    if !allows(a) || v.success_probability < best_p - SUCCESS_TIE {
                        continue;
                    }
                    let better = best == usize::MAX || {
                        let b = &q[best];
                        v.expected_steps < b.expected_steps - TIE
                            || (v.expected_steps <= b.expected_steps + TIE
                                && v.expected_return > b.expected_return + TIE)
                    };
                    if better {
                        best = a;
                    }
                }
                policy[(k - 1) * n + i] = best as u8;
                cur[i] = q[best];
            }
            std::mem::swap(&mut prev, &mut cur);
        }
        (policy, prev)
    }
}

pub(super) fn check_discount(gamma: f64) -> Result<(), SolveError> {
    if (0.0..=1.0).contains(&gamma) {
        Ok(())
    } else {
        Err(SolveError::Discount { got: gamma })
    }
}

/// Gauss–Seidel value iteration of the discounted return, in reverse discovery order (states
/// far from the start, nearer the goal, first): V* of every state of `g`.
fn discounted(g: &Graph, actions: usize, gamma: f64) -> Result<Vec<f64>, SolveError> {
    const MAX_SWEEPS: usize = 100_000;
    let n = g.states.len();
    let mut v = vec![0.0f64; n];
    let mut change = f64::INFINITY;
    for _ in 0..MAX_SWEEPS {
        change = 0.0;
        for i in (0..n).rev() {
            if g.done[i] {
                continue;
            }
            let mut best = f64::NEG_INFINITY;
            for a in 0..actions {
                let range =
                    g.offsets[i * actions + a] as usize..g.offsets[i * actions + a + 1] as usize;
                let mut value = 0.0;
                for e in range {
                    let j = g.next[e] as usize;
                    let future = if g.done[j] { 0.0 } else { gamma * v[j] };
                    value += g.prob[e] * (g.reward[e] + future);
                }
                best = best.max(value);
            }
            change = change.max((best - v[i]).abs());
            v[i] = best;
        }
        if change < TIE {
            return Ok(v);
        }
    }
    Err(SolveError::NotConverged {
        sweeps: MAX_SWEEPS,
        change,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::noise::tests::{mixed, st};
    use crate::env::policy::Policy as _;
    use crate::env::{Encoding, Env, PickPlace};
    use crate::plan::{Objective, Planner};
    use crate::stochastic::testing::{act, close, solver};
    use crate::stochastic::{OptimalPolicy, Replan};

    /// At zero noise value iteration is A*: success 1 within 45 steps from every (2,6) start,
    /// expected steps the plan's (8, or 12 for the swap starts) and 8.16 over the reset law
    /// (the reference of `plan`'s tests).
    #[test]
    fn zero_noise_reproduces_the_planner() {
        let s = solver(2, 6, "none");
        let planner = Planner::new(s.task, RewardKind::Shaped);
        let mut weighted = 0.0;
        // A table holds the values of every state it reaches: starts with the same targets
        // share one (30 solves for the 2,520 starts).
        let mut tables: HashMap<[u8; 8], Solution> = HashMap::default();
        for (k, (start, p)) in s.task.starts(10_000).unwrap().into_iter().enumerate() {
            let table = tables
                .entry(start.target_pos)
                .or_insert_with(|| s.solve(&start, 45).unwrap());
            let v = table.value(&start).unwrap();
            let (success, steps) = (v.success_probability, v.expected_steps);
            if k % 97 == 0 {
                let own = s.solve(&start, 45).unwrap();
                assert_eq!(
                    (own.success_probability, own.expected_steps),
                    (success, steps)
                );
            }
            assert_eq!(success, 1.0);
            let plan = planner.plan(&start, Objective::Steps).unwrap();
            assert_eq!(steps, plan.steps() as f64, "{start:?}");
            weighted += p * steps;
        }
        assert_eq!(tables.len(), 30);
        assert!((weighted - 8.16).abs() < 1e-9, "{weighted}");
        // Fewer steps than the plan needs: no success at all.
        let start = s.task.starts(10_000).unwrap()[0].0;
        let short = s.solve(&start, 7).unwrap();
        assert_eq!(
            (short.success_probability, short.expected_steps),
            (0.0, 7.0)
        );
        // Following the table from a start replays a shortest plan.
        let solution = s.solve(&start, 45).unwrap();
        let mut state = start;
        for t in 0..8 {
            let a = solution.action(&state, t).unwrap();
            state = crate::env::pick_place::transition(&state, a);
        }
        assert!(is_done(&state));
        assert_eq!(
            solution.action(&state, 8),
            None,
            "solved states are off the table"
        );
    }

    /// At zero noise V* is `Planner::optimal_value`.
    #[test]
    fn zero_noise_value_is_the_planners() {
        for (n, m, take) in [(1, 3, 12), (2, 6, 40)] {
            let s = solver(n, m, "none");
            let planner = Planner::new(s.task, RewardKind::Shaped);
            for (start, _) in s.task.starts(10_000).unwrap().into_iter().take(take) {
                for gamma in [0.8, 0.99] {
                    let v = s.optimal_value(&start, gamma).unwrap();
                    let reference = planner.optimal_value(&start, gamma).unwrap();
                    assert!(
                        (v - reference).abs() < 1e-9,
                        "{start:?} {gamma}: {v} vs {reference}"
                    );
                }
            }
        }
    }

    /// Zero noise reaches every state of the targets but the solved ones with the arm away
    /// from every target (the last place leaves it on one): (2,6) has 6 · (30 + 2 · 6) = 252
    /// states by the bound, and 6 − 2 = 4 solved states are unreachable: 248.
    #[test]
    fn the_reachable_states_are_counted_and_bounded() {
        let s = solver(2, 6, "none");
        assert_eq!(s.state_bound(), 252);
        assert_eq!(solver(3, 8, "none").state_bound(), 8 * (336 + 3 * 56));
        let start = s.task.starts(10_000).unwrap()[0].0;
        let solution = s.solve(&start, 45).unwrap();
        assert_eq!(solution.states, 248);
        for (n, m) in [(2, 6), (3, 8)] {
            let noisy = StochasticSolver {
                noise: mixed(),
                ..solver(n, m, "none")
            };
            let start = PickPlace::new(noisy.task, RewardKind::Shaped, Encoding::Raw).true_state();
            let solution = noisy.solve(&start, 45).unwrap();
            assert!(solution.states as u128 <= noisy.state_bound());
            assert!(solution.transitions as u128 <= noisy.transition_bound());
            assert!(solution.upper_bound, "mixed() has sensor noise");
            assert!(solution.success_probability > 0.99 && solution.success_probability < 1.0);
        }
    }

    /// The transition bound by hand, (1,3) (12 states by the state bound): per state a pick,
    /// a place, the move to the arm's own location and 2 other moves, 5 without noise; grasp
    /// doubles the pick (6), slip doubles the 2 moves (7), move noise triples them (9), both
    /// 2·3·2 = 12 (15 a state), and push multiplies everything by 1 + 2N = 3. Never below the
    /// true count, which it reaches exactly nowhere but is within a few of on (1,3).
    #[test]
    fn the_transition_bound_by_hand_and_never_below_the_count() {
        for (noise, per_state) in [
            ("none", 5),
            ("grasp=0.1", 6),
            ("slip=0.1", 7),
            ("move=0.1", 9),
            ("slip=0.1,move=0.1", 15),
            ("push=0.1", 15),
            ("grasp=0.1,slip=0.1,move=0.1,push=0.1", 3 * 16),
        ] {
            let s = solver(1, 3, noise);
            assert_eq!(s.state_bound(), 12, "{noise}");
            assert_eq!(s.transition_bound(), 12 * per_state, "{noise}");
            let start = st(s.task, &[1, 0, 2, 3]);
            let solution = s.solve(&start, 20).unwrap();
            assert!(
                solution.transitions as u128 <= s.transition_bound(),
                "{noise}"
            );
        }
        // Per-location arrays count as their scalar when any entry is positive.
        assert_eq!(solver(1, 3, "slip_at=0:0.5:0").transition_bound(), 12 * 7);
        assert_eq!(solver(1, 3, "slip_at=0:0:0").transition_bound(), 12 * 5);
        assert_eq!(solver(1, 3, "grasp_at=0:0:0.2").transition_bound(), 12 * 6);
    }

    /// The size check admits a task whose bounds equal the limits and refuses one above them,
    /// naming what; it refuses before anything is solved.
    #[test]
    fn the_size_check_admits_exactly_up_to_the_limits() {
        let base = solver(1, 3, "push=0.1");
        let (states, transitions) = (base.state_bound() as u64, base.transition_bound() as u64);
        let with = |max_states, max_transitions, max_policy_entries| {
            base.clone().with_limits(SolverLimits {
                max_states,
                max_transitions,
                max_policy_entries,
            })
        };
        assert!(
            with(states, transitions, states * 20)
                .check_size(20)
                .is_ok()
        );
        let refused = |s: StochasticSolver, what: &str| match s.check_size(20) {
            Err(SolveError::TooLarge { what: w, .. }) => assert_eq!(w, what),
            other => panic!("{what}: {other:?}"),
        };
        refused(
            with(states - 1, transitions, states * 20),
            "reachable states",
        );
        refused(with(states, transitions - 1, states * 20), "transitions");
        refused(
            with(states, transitions, states * 20 - 1),
            "policy entries (states x step limit)",
        );
        let start = st(base.task, &[1, 0, 2, 3]);
        assert!(
            with(states - 1, transitions, states * 20)
                .solve(&start, 20)
                .is_err()
        );
    }

    /// Tables count their policy entries: a table replacing one of the same targets counts
    /// once; a new one adds its own; clearing empties them.
    #[test]
    fn tables_count_entries_and_replace_a_table_of_the_same_targets() {
        let s = solver(1, 3, "grasp=0.1");
        let mut tables = Tables::default();
        assert!(tables.is_empty());
        let a = s.solve(&st(s.task, &[1, 0, 2, 3]), 10).unwrap();
        let per = a.policy_entries();
        assert!(per > 0);
        tables.insert(a.clone());
        assert!(!tables.is_empty());
        assert_eq!((tables.len(), tables.policy_entries()), (1, per));
        tables.insert(a);
        assert_eq!((tables.len(), tables.policy_entries()), (1, per));
        let b = s.solve(&st(s.task, &[1, 0, 2, 1]), 10).unwrap();
        let more = b.policy_entries();
        tables.insert(b);
        assert_eq!((tables.len(), tables.policy_entries()), (2, per + more));
        tables.clear();
        assert!(tables.is_empty());
        assert_eq!(tables.policy_entries(), 0);
    }

    /// One object on (1,3), arm at 1, object at 2, target 3, grasp failure p. The plan is
    /// move, pick until it holds, move, place: τ = 3 + G with G ~ Geometric(1 − p) on
    /// {1, 2, …}. Success within T needs G ≤ T − 3: probability 1 − p^(T−3); and
    /// E[min(τ, T)] = 3 + E[min(G, T − 3)] = 3 + Σ_{j<T−3} p^j = 3 + (1 − p^(T−3))/(1 − p).
    /// Rewards (shaped): move −1.5, every pick −1 (a failed one too), move −0.5, place +2, so
    /// V_pick = (−1 + γ(1−p)·V_carry)/(1 − γp) with V_carry = −0.5 + 2γ, V* = −1.5 + γ·V_pick.
    #[test]
    fn grasp_failure_by_hand() {
        let s = solver(1, 3, "grasp=0.1");
        let start = st(s.task, &[1, 0, 2, 3]);
        for p in [0.1, 0.5] {
            let s = StochasticSolver {
                noise: Noise {
                    grasp: p,
                    ..Noise::default()
                },
                ..s.clone()
            };
            for horizon in [6u32, 45] {
                let k = horizon as i32 - 3;
                let solution = s.solve(&start, horizon).unwrap();
                close(solution.success_probability, 1.0 - p.powi(k), "success");
                close(
                    solution.expected_steps,
                    3.0 + (1.0 - p.powi(k)) / (1.0 - p),
                    "steps",
                );
            }
            let gamma = 0.9;
            let carry = -0.5 + 2.0 * gamma;
            let pick = (-1.0 + gamma * (1.0 - p) * carry) / (1.0 - gamma * p);
            close(
                s.optimal_value(&start, gamma).unwrap(),
                -1.5 + gamma * pick,
                "V*",
            );
        }
    }

    /// (1,3), arm at 1, object at 3, target 1, move noise p. A move to 3 ends on 3 with
    /// probability 1 − p/2 (its right side is off the row) and otherwise on 2; from 2 the move
    /// to 3 again succeeds with 1 − p/2 (its left side is the arm's own location). The same
    /// holds for the way back to 1: two geometric trials of success q = 1 − p/2 plus pick and
    /// place, E = 2 + 2/q. T = 200 leaves a tail below 1e-12.
    #[test]
    fn move_noise_by_hand() {
        for p in [0.2, 0.6] {
            let s = solver(1, 3, &format!("move={p}"));
            let start = st(s.task, &[1, 0, 3, 1]);
            let solution = s.solve(&start, 200).unwrap();
            close(solution.success_probability, 1.0, "success");
            close(
                solution.expected_steps,
                2.0 + 2.0 / (1.0 - p / 2.0),
                "steps",
            );
        }
    }

    /// (1,3), the arm at 1 carrying the object, target 3, slip q when leaving any location.
    /// From C (carrying at 1): the move to 3 keeps the object with 1 − q (then place: done),
    /// else drops it on 1 and the arm must come back (move, pick: C again). E_C = 1 + (1−q)·1 +
    /// q·(2 + E_C), so E_C = (2 + q)/(1 − q). With `slip_at` only location 1 slips, the same.
    #[test]
    fn slip_by_hand() {
        for q in [0.3, 0.5] {
            for text in [format!("slip={q}"), format!("slip_at={q}:0:0")] {
                let s = solver(1, 3, &text);
                let start = st(s.task, &[1, 1, 0, 3]);
                let solution = s.solve(&start, 200).unwrap();
                close(solution.success_probability, 1.0, "success");
                close(solution.expected_steps, (2.0 + q) / (1.0 - q), &text);
            }
        }
        // Slipping only when leaving location 2 costs nothing here: the direct move never
        // leaves 2 while carrying.
        let s = solver(1, 3, "slip_at=0:0.9:0");
        let solution = s.solve(&st(s.task, &[1, 1, 0, 3]), 45).unwrap();
        assert_eq!(
            (solution.success_probability, solution.expected_steps),
            (1.0, 2.0)
        );
    }

    /// (1,2), arm at 2, object at 1, target 2, push p: the object at 1 has one free neighbour,
    /// its target, so any step not already holding it solves the task with probability p.
    /// The sure path is move to 1, pick, move to 2, place (4 steps). p = 0.1: moving at once
    /// is best, E = 1 + (1 − p)·3 = 3.7, success 1. p = 0.5: with the object under the arm,
    /// waiting (a push solves it half the time) beats picking while at least 3 steps stay in
    /// reserve: S1(k) = min(3, 1 + S1(k−1)/2) with S1(3) = 3, so S1(k) = 2 + 2^−(k−3), and from
    /// the start S0(T) = 1 + S1(T − 1)/2 = 2 + 2^−(T−3), success 1.
    #[test]
    fn push_by_hand() {
        let s = solver(1, 2, "push=0.1");
        let start = st(s.task, &[2, 0, 1, 2]);
        let solution = s.solve(&start, 45).unwrap();
        close(solution.success_probability, 1.0, "success");
        close(solution.expected_steps, 3.7, "steps");
        assert_eq!(solution.action(&start, 0), Some(Action::MoveTo(1)));
        let under = st(s.task, &[1, 0, 1, 2]);
        assert_eq!(solution.action(&under, 1), Some(Action::Pick));

        let s = solver(1, 2, "push=0.5");
        for horizon in [4u32, 8, 45] {
            let solution = s.solve(&start, horizon).unwrap();
            close(solution.success_probability, 1.0, "success");
            let by_hand = 2.0 + 2f64.powi(-(horizon as i32 - 3));
            close(solution.expected_steps, by_hand, &format!("T = {horizon}"));
        }
        let solution = s.solve(&start, 8).unwrap();
        // With the object under the arm and 5 steps left it waits; with 3 left it picks.
        assert_ne!(solution.action(&under, 3), Some(Action::Pick));
        assert_eq!(solution.action(&under, 5), Some(Action::Pick));
    }

    /// A swap on (2,4) needs a temporary location, 3 or 4, for 12 steps either way. Make the
    /// pick at the one A* uses fail 90 % of the time: the optimum uses the other and stays at
    /// 12 steps for sure, while the planner's path costs 1/0.1 − 1 = 9 expected extra picks.
    #[test]
    fn per_location_noise_moves_the_optimum_off_the_planners_path() {
        let task = Task::new(2, 4).unwrap();
        let start = st(task, &[4, 0, 1, 2, 2, 1]);
        let plan = Planner::new(task, RewardKind::Shaped)
            .plan(&start, Objective::Steps)
            .unwrap();
        assert_eq!(plan.steps(), 12);
        // The temporary location: where the first place puts its object.
        let first_place = plan
            .actions
            .iter()
            .position(|&a| a == Action::Place)
            .unwrap();
        let temporary = plan.states[first_place].arm_pos;
        assert!(temporary == 3 || temporary == 4);
        let mut grasp_at = vec![0.0; 4];
        grasp_at[temporary as usize - 1] = 0.9;
        let noise = Noise {
            grasp_at: Some(grasp_at),
            ..Noise::default()
        };
        let s = StochasticSolver::new(task, noise.clone(), RewardKind::Shaped).unwrap();
        let solution = s.solve(&start, 45).unwrap();
        close(solution.success_probability, 1.0, "success");
        close(solution.expected_steps, 12.0, "steps");
        // The optimal run (every pick succeeds on it) places first elsewhere.
        let mut state = start;
        for t in 0.. {
            let a = solution.action(&state, t).unwrap();
            if a == Action::Place {
                assert_ne!(state.arm_pos, temporary);
                break;
            }
            state = crate::env::pick_place::transition(&state, a);
        }
        // Replanning walks into the risky location: about 21 steps on average.
        let mut env =
            PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise).unwrap();
        let mut replan = Replan::new(task, RewardKind::Shaped);
        let mut steps = 0u32;
        let episodes = 400;
        env.reset(Some(1));
        for _ in 0..episodes {
            env.set_state(start).unwrap();
            replan.reset(&env, &start);
            let mut obs = start;
            for t in 0..200 {
                let a = act(&mut replan, &env, &obs, t);
                let step = env.step(a.index());
                obs = step.state;
                steps += 1;
                if step.terminated {
                    break;
                }
            }
        }
        let mean = steps as f64 / episodes as f64;
        // E = 12 + 9 = 21, standard deviation of the extra picks √(0.9)/0.1 ≈ 9.5: the mean
        // of 400 is within 21 ± 2.4 (5 standard errors).
        assert!((mean - 21.0).abs() < 2.4, "{mean}");
        assert!(replan.stats.replans > 0);
    }

    /// The default caps admit (4,12) under push noise with T = 60 (15 · N): by hand
    /// 205,920 states × 9 · (1 + 1 + 1 + 11) = 25,945,920 transitions, under the 40 M cap and
    /// its memory bound under 0.6 GB (measured: 0.39 GB resident); the old cap of 10 M, or one
    /// a transition short of the bound, refuses it, naming the limit.
    #[test]
    fn the_default_caps_admit_four_objects_under_push_noise() {
        let s = solver(4, 12, "push=0.3");
        assert_eq!(s.transition_bound(), 25_945_920);
        assert!(s.check_size(60).is_ok());
        assert!(s.memory_bound(60) < 600_000_000, "{}", s.memory_bound(60));
        for limit in [10_000_000, 25_945_919] {
            let capped = s
                .clone()
                .with_limits(SolverLimits::DEFAULT.with_max_transitions(limit));
            let err = capped.check_size(60).unwrap_err().to_string();
            assert!(err.contains(&format!("limit of {limit}")), "{err}");
        }
        let exact = s
            .clone()
            .with_limits(SolverLimits::DEFAULT.with_max_transitions(25_945_920));
        assert!(exact.check_size(60).is_ok());
    }

    #[test]
    fn too_large_tasks_are_refused_before_allocating() {
        let s = solver(4, 12, "grasp=0.1,slip=0.05,move=0.1,push=0.02");
        let start = PickPlace::new(s.task, RewardKind::Shaped, Encoding::Raw).true_state();
        let err = s.solve(&start, 45).unwrap_err().to_string();
        // By hand: 12 · (11,880 + 4 · 1,320) = 205,920 states, each with at most
        // 9 · (2 + 1 + 1 + 11 · 3 · 2) = 630 outcomes over its actions: 129,729,600
        // transitions, 20 bytes each, and 18 + 57 + 1 + 56 + 72 + 45 + 8 = 257 bytes a state
        // at T = 45: 2,647,513,440 bytes, 2.47 GiB.
        assert!(
            err.contains("(4,12) task")
                && err.contains("up to 129729600 transitions")
                && err.contains("limit of 40000000")
                && err.contains("2.47 GiB of memory per table")
                && err.contains("--max-transitions"),
            "{err}"
        );
        let huge = solver(8, 250, "none");
        let start = PickPlace::new(huge.task, RewardKind::Shaped, Encoding::Raw).true_state();
        let err = huge.solve(&start, 45).unwrap_err().to_string();
        assert!(
            err.contains("reachable states") && err.contains("limit of 1000000"),
            "{err}"
        );
        assert!(OptimalPolicy::new(huge, 45).is_err());
        let tight = solver(1, 3, "none").with_limits(SolverLimits {
            max_policy_entries: 100,
            ..SolverLimits::DEFAULT
        });
        let err = tight
            .solve(&st(tight.task, &[1, 0, 2, 3]), 45)
            .unwrap_err()
            .to_string();
        assert!(err.contains("up to 540 policy entries"), "{err}");
        let bad = solver(1, 3, "none").optimal_value(&st(tight.task, &[1, 0, 2, 3]), 1.5);
        assert_eq!(bad.unwrap_err(), SolveError::Discount { got: 1.5 });
        let short = Noise {
            slip_at: Some(vec![0.1]),
            ..Noise::default()
        };
        assert!(matches!(
            StochasticSolver::new(Task::new(1, 3).unwrap(), short, RewardKind::Shaped),
            Err(SolveError::Noise(_))
        ));
    }

    /// `optimum` is `solve` plus `optimal_value` from one enumeration.
    #[test]
    fn optimum_combines_both_objectives() {
        let s = solver(2, 6, "grasp=0.1,slip=0.05,move=0.1,push=0.02");
        let start = s.task.starts(10_000).unwrap()[3].0;
        let o = s.optimum(&start, 45, 0.95).unwrap();
        let solution = s.solve(&start, 45).unwrap();
        assert_eq!(o.success_probability, solution.success_probability);
        assert_eq!(o.expected_steps, solution.expected_steps);
        assert_eq!(o.optimal_value, s.optimal_value(&start, 0.95).unwrap());
        assert!(!o.upper_bound);
        assert!(o.expected_steps > 8.0 && o.success_probability < 1.0);
    }

    /// The expected return of the optimal policy by hand, on the grasp-failure case above
    /// (arm 1, object 2, target 3): a success after G picks returns −1.5 − G − 0.5 + 2 = −G,
    /// so with T = 200 (a cut of probability p^197, below 1e-12 here) E[return] = −1/(1 − p).
    #[test]
    fn expected_return_by_hand() {
        for p in [0.1, 0.5] {
            let s = solver(1, 3, &format!("grasp={p}"));
            let solution = s.solve(&st(s.task, &[1, 0, 2, 3]), 200).unwrap();
            close(solution.expected_return, -1.0 / (1.0 - p), "return");
        }
        // Zero noise: the shortest plan's return, −12 for a (2,6) start that is no swap.
        let s = solver(2, 6, "none");
        let start = s.task.starts(10_000).unwrap()[0].0;
        let plan = Planner::new(s.task, RewardKind::Shaped)
            .plan(&start, Objective::Steps)
            .unwrap();
        let solution = s.solve(&start, 45).unwrap();
        assert_eq!(plan.steps(), 8);
        close(solution.expected_return, plan.total_return(), "return");
    }

    /// One table per target tuple serves every start with those targets: the (2,6) starts
    /// under mixed noise give 30 tables, and each start's value and V* are those of its own
    /// solve (checked on every 50th start).
    #[test]
    fn tables_hold_every_start_of_their_targets() {
        let s = solver(2, 6, "grasp=0.1,slip=0.05,move=0.1,push=0.02");
        let starts: Vec<State> = s
            .task
            .starts(10_000)
            .unwrap()
            .into_iter()
            .map(|x| x.0)
            .collect();
        let tables = s.tables(&starts, 30, Some(0.8)).unwrap();
        assert_eq!(tables.len(), 30);
        for (k, start) in starts.iter().enumerate() {
            let table = tables.get(start).unwrap();
            if k % 50 == 0 {
                let own = s.optimum(start, 30, 0.8).unwrap();
                let v = table.value(start).unwrap();
                close(v.success_probability, own.success_probability, "success");
                close(v.expected_steps, own.expected_steps, "steps");
                close(v.expected_return, own.expected_return, "return");
                let v_star = table.optimal_value(start).unwrap();
                assert!((v_star - own.optimal_value).abs() < 1e-9, "{v_star}");
            }
        }
        assert_eq!(tables.policy_entries(), 30 * 30 * 252);
    }
}
