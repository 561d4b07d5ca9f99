//! stochastic: the exact optimum of the noisy PickPlace (issue 11), beside `plan` between env
//! and train/eval — it depends on `env` (the noise model's enumerable outcomes) and on `plan`'s
//! noise-free A* for the policies that replan — and the three planning policies that act under
//! noise.
//!
//! # The optimum
//! For the fully observed noise kinds (grasp, slip, move, push) PickPlace is a finite MDP.
//! [`StochasticSolver::solve`] runs finite-horizon value iteration over the states reachable
//! from a start, for the step limit T: the optimal policy maximises the probability of success
//! within T steps, ties (within [`SUCCESS_TIE`] = 10⁻¹²) broken by fewer expected steps
//! E[min(τ, T)] (τ the step that solves the task), then by the larger expected return (which
//! decides what a policy does once success is out of reach), then by the lower action index. It
//! reports that success probability, those expected steps and the expected (undiscounted)
//! return of the same policy, and keeps the policy as a table over (state, step).
//! [`StochasticSolver::optimal_value`] is the optimal discounted value V*(s0) = max E[Σ γᵗ rₜ]
//! of the same MDP, the episode ending when the task is solved — a different objective, the one
//! the agent's Q0 estimates. Both read the true state: under sensor noise they are the fully
//! observed optimum, an upper bound on what any policy acting on observations can reach
//! ([`Solution::upper_bound`]).
//!
//! The targets never change, so a table solved from one start holds the optimal action of every
//! state it reaches, whatever the start: [`StochasticSolver::tables`] solves once per target
//! tuple, rooted at every given start with those targets ([`Tables`]), which is how `eval
//! --all-starts` gets exact figures for every start and how [`OptimalPolicy`] caches.
//!
//! The reachable states of one target tuple are at most M · (M!/(M−N)! + N · M!/(M−N+1)!)
//! (every arm location times every placement with at most one object carried), 4,032 for
//! (3,8). Exact optimisation is meant for tasks up to that size: the solver checks this bound,
//! and a bound on the transitions it would store, against its limits before it allocates
//! anything, and refuses with an error naming the sizes.
//!
//! # Policies
//! All three are [`Policy`]s acting on observations (`act(env, obs, t)`, `t` the 0-based step
//! index; [`Policy::reset`] starts an episode): [`OpenLoop`] plans once from the observed start
//! with the noise-free A* and executes the plan blindly; [`Replan`] (FF-Replan) replans with A*
//! from the observation whenever it departs from the plan's prediction; [`OptimalPolicy`]
//! follows the value-iteration table of the observed start's targets (solved at the episode's
//! reset, or reused from its cache), and falls back to replanning on states off its table (an
//! observation the true dynamics cannot reach, or a step past T). [`PlanningPolicy`] is any of
//! the three, chosen by [`PolicyKind`], for the commands that take `--policy`.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use crate::env::noise::{self, Noise, NoiseError};
use crate::env::pick_place::{Action, MAX_OBJECTS, State, Task, is_done};
use crate::env::policy::Policy;
use crate::env::{Outcome, PickPlace, RewardKind};
use crate::error::EnvError;
use crate::plan::{Objective, Plan, Planner};

/// Why no exact optimum was computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    #[error(transparent)]
    Noise(#[from] NoiseError),

    #[error("the start is not a state of the task: {0}")]
    Start(#[from] EnvError),

    #[error(
        "exact optimisation of the ({objects},{locations}) task under this noise would need up \
         to {needed} {what}, more than the limit of {limit}; it is meant for tasks up to (3,8) \
         (4,032 states): use a smaller task or the replan policy"
    )]
    TooLarge {
        objects: usize,
        locations: usize,
        what: &'static str,
        needed: u128,
        limit: u64,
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
    /// Most reachable states (by the bound) a solve may hold.
    pub max_states: u64,
    /// Most transitions (by the bound) a solve may store, 28 bytes each.
    pub max_transitions: u64,
    /// Most (state, step) policy entries (by the state bound × T) a solve may store, 1 byte
    /// each.
    pub max_policy_entries: u64,
}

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
    by_targets: HashMap<[u8; MAX_OBJECTS], Solution>,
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
struct Graph {
    states: Vec<State>,
    index: HashMap<State, u32>,
    done: Vec<bool>,
    /// `offsets[i · A + a] .. offsets[i · A + a + 1]`: the outcomes of action a in state i
    /// (empty for solved states, which end the episode).
    offsets: Vec<u32>,
    next: Vec<u32>,
    prob: Vec<f64>,
    /// The reward of each outcome.
    reward: Vec<f64>,
}

/// Tolerance of the ties of the expected steps and returns, and of value iteration's
/// convergence.
const TIE: f64 = 1e-12;

/// Success probabilities closer than this are a tie, which fewer expected steps break: the
/// issue's definition of the optimum (success first, strictly, up to rounding). It has a price
/// the README reports: success gains far too small to measure (of order 10⁻⁹, some 10¹²
/// episodes to see one) are bought with more expected steps ((2,6), slip 0.05, T = 30: 9.05
/// expected steps, against 8.48 with ties at 10⁻⁶), so under slip noise replanning can be the
/// faster policy while the optimum is the surer one.
pub const SUCCESS_TIE: f64 = 1e-12;

impl StochasticSolver {
    /// A solver for `task` under `noise` (checked against the task), with limits that admit
    /// every task up to (3,8) under any noise.
    pub fn new(task: Task, noise: Noise, reward: RewardKind) -> Result<Self, SolveError> {
        noise.validate(task)?;
        Ok(StochasticSolver {
            task,
            noise,
            reward,
            max_states: 1_000_000,
            max_transitions: 10_000_000,
            max_policy_entries: 100_000_000,
        })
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
                })
            } else {
                Ok(())
            }
        };
        let states = self.state_bound();
        too_large("reachable states", states, self.max_states)?;
        too_large("transitions", self.transition_bound(), self.max_transitions)?;
        too_large(
            "policy entries (states x step limit)",
            states.saturating_mul(horizon as u128),
            self.max_policy_entries,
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
        self.task.check_state(start)?;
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
        let mut group_of: HashMap<[u8; MAX_OBJECTS], usize> = HashMap::new();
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
            self.task.check_state(r)?;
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
        Ok(self.finite_horizon(graph, horizon, discounted))
    }

    /// Breadth-first enumeration of the states reachable from `roots` (sizes checked by the
    /// caller).
    fn graph(&self, roots: &[State]) -> Graph {
        let actions = self.task.num_actions();
        let mut g = Graph {
            states: Vec::new(),
            index: HashMap::new(),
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

    fn finite_horizon(&self, g: Graph, horizon: u32, discounted: Option<Vec<f64>>) -> Solution {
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
                let best_p = q
                    .iter()
                    .map(|x| x.success_probability)
                    .fold(f64::NEG_INFINITY, f64::max);
                // Among the actions reaching the best success probability: the fewest
                // expected steps, then the largest expected return, then the lowest index.
                let mut best = usize::MAX;
                for (a, v) in q.iter().enumerate() {
                    if v.success_probability < best_p - SUCCESS_TIE {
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
        let first = prev[0];
        Solution {
            success_probability: first.success_probability,
            expected_steps: first.expected_steps,
            expected_return: first.expected_return,
            horizon,
            states: n,
            transitions: g.next.len(),
            upper_bound: self.noise.has_sensor(),
            targets: g.states[0].target_pos,
            index: g.index,
            done: g.done,
            policy,
            values: prev,
            discounted,
        }
    }
}

fn check_discount(gamma: f64) -> Result<(), SolveError> {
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

/// [`StochasticSolver::solve`] with the default limits.
pub fn solve(
    task: Task,
    noise: &Noise,
    reward: RewardKind,
    start: &State,
    horizon: u32,
) -> Result<Solution, SolveError> {
    StochasticSolver::new(task, noise.clone(), reward)?.solve(start, horizon)
}

/// [`StochasticSolver::optimal_value`] with the default limits.
pub fn optimal_value(
    task: Task,
    noise: &Noise,
    reward: RewardKind,
    start: &State,
    gamma: f64,
) -> Result<f64, SolveError> {
    StochasticSolver::new(task, noise.clone(), reward)?.optimal_value(start, gamma)
}

/// The planning effort of a replanning policy, over every episode it ran.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlanningStats {
    /// A* searches, each episode's first included.
    pub searches: u64,
    /// Searches made because the observation departed from the plan's prediction.
    pub replans: u64,
    /// Time spent in those replans.
    pub replan_time: Duration,
    /// Time spent in every search.
    pub search_time: Duration,
    /// Searches that exceeded the planner's state bound (the policy then stays put: a move to
    /// the arm's own location).
    pub failures: u64,
}

impl PlanningStats {
    /// One timed A* search from `obs` (a replan when `replan`).
    fn search(&mut self, planner: &Planner, obs: &State, replan: bool) -> Option<Plan> {
        let clock = Instant::now();
        let plan = planner.plan(obs, Objective::Steps).ok();
        let elapsed = clock.elapsed();
        self.searches += 1;
        self.search_time += elapsed;
        self.failures += plan.is_none() as u64;
        if replan {
            self.replans += 1;
            self.replan_time += elapsed;
        }
        plan
    }
}

/// Plans once from the observed start with the noise-free A* (fewest steps), at the episode's
/// first `act`, and executes the plan blindly, whatever is observed; once the plan is used up
/// it repeats a move to the arm's (observed, hence true) location, which changes nothing.
#[derive(Clone, Debug)]
pub struct OpenLoop {
    planner: Planner,
    plan: Option<Plan>,
    /// The step the plan was made at (`None`: not planned this episode).
    planned_at: Option<u32>,
    /// Its searches (one per episode) and their time.
    pub stats: PlanningStats,
}

impl OpenLoop {
    /// Open-loop plans for `task` (scored with `reward`).
    pub fn new(task: Task, reward: RewardKind) -> Self {
        OpenLoop {
            planner: Planner::new(task, reward),
            plan: None,
            planned_at: None,
            stats: PlanningStats::default(),
        }
    }
}

impl Policy<PickPlace> for OpenLoop {
    /// Forgets the plan: the next `act` plans from its observation.
    fn reset(&mut self, _env: &PickPlace, _obs: &State) {
        self.plan = None;
        self.planned_at = None;
    }

    fn act(&mut self, _env: &PickPlace, obs: &State, t: u32) -> usize {
        let start = match self.planned_at {
            Some(start) => start,
            None => {
                self.plan = self.stats.search(&self.planner, obs, false);
                *self.planned_at.insert(t)
            }
        };
        let k = t.checked_sub(start).map(|k| k as usize);
        match (&self.plan, k) {
            (Some(p), Some(k)) if k < p.steps() => p.actions[k].index(),
            _ => Action::MoveTo(obs.arm_pos).index(),
        }
    }
}

/// FF-Replan: follows a noise-free A* plan (fewest steps) from the observation and replans
/// from the observation whenever it is not the state the plan predicted.
#[derive(Clone, Debug)]
pub struct Replan {
    planner: Planner,
    plan: Option<Plan>,
    position: usize,
    /// Searches and their time, over every episode.
    pub stats: PlanningStats,
}

impl Replan {
    /// Replanning with A* for `task` (scored with `reward`).
    pub fn new(task: Task, reward: RewardKind) -> Self {
        Replan {
            planner: Planner::new(task, reward),
            plan: None,
            position: 0,
            stats: PlanningStats::default(),
        }
    }

    /// Forgets the plan: the next action plans afresh (not counted as a replan).
    fn start_episode(&mut self) {
        self.plan = None;
        self.position = 0;
    }

    /// The next action of the plan, replanning first if `obs` departs from it.
    fn next_action(&mut self, obs: &State) -> Action {
        let on_plan = self
            .plan
            .as_ref()
            .is_some_and(|p| self.position < p.steps() && p.states[self.position] == *obs);
        if !on_plan {
            let replan = self.plan.is_some();
            self.plan = self.stats.search(&self.planner, obs, replan);
            self.position = 0;
        }
        match &self.plan {
            Some(p) if self.position < p.steps() => {
                self.position += 1;
                p.actions[self.position - 1]
            }
            _ => Action::MoveTo(obs.arm_pos),
        }
    }
}

impl Policy<PickPlace> for Replan {
    /// Forgets the plan: the first `act` plans afresh, which is no replan.
    fn reset(&mut self, _env: &PickPlace, _obs: &State) {
        self.start_episode();
    }

    fn act(&mut self, _env: &PickPlace, obs: &State, _t: u32) -> usize {
        self.next_action(obs).index()
    }
}

/// What the optimal policy did, over every episode it ran.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OptimalStats {
    /// Value iterations run at an episode's reset (its observed start was on no cached table).
    pub solves: u64,
    /// Episodes whose observed start was on a cached table.
    pub reused: u64,
    /// Time spent solving, at resets and in [`OptimalPolicy::precompute`].
    pub solve_time: Duration,
    /// Solves refused by the solver's limits (the episode then replans throughout).
    pub failed_solves: u64,
    /// Steps whose observation was off the table, where it replanned instead.
    pub off_table_steps: u64,
    /// Times the cache outgrew [`OptimalPolicy::max_cached_entries`] and was emptied.
    pub evictions: u64,
}

/// The value-iteration policy. At an episode's reset it looks up the table of the observed
/// start's targets in its cache, and solves from that start when the start is on none (a table
/// holds the optimal action of every state it reaches, whatever the start it was solved from,
/// so one table serves every start with those targets it reaches); each step it looks up the
/// optimal action of the observation. Off the table — an observation the true dynamics cannot
/// reach from the start (sensor noise), a step past the limit, or a refused solve — it falls
/// back to [`Replan`]. Under sensor noise it acts on observations as if they were true.
#[derive(Clone, Debug)]
pub struct OptimalPolicy {
    solver: StochasticSolver,
    horizon: u32,
    cache: Tables,
    /// The episode's table is the cache's table of these targets (`None`: no table).
    current: Option<[u8; MAX_OBJECTS]>,
    fallback: Replan,
    /// Most policy entries the cache keeps (1 byte each, plus about 60 bytes per state of
    /// every table); beyond, it is emptied before the next table goes in.
    pub max_cached_entries: usize,
    /// Solves, reuses and fallbacks.
    pub stats: OptimalStats,
    /// The last solve's error, if it was refused.
    pub last_error: Option<SolveError>,
}

impl OptimalPolicy {
    /// The optimal policy of `solver`'s task for step limit `horizon`; refuses a task the
    /// solver's limits exclude.
    pub fn new(solver: StochasticSolver, horizon: u32) -> Result<Self, SolveError> {
        solver.check_size(horizon)?;
        let fallback = Replan::new(solver.task, solver.reward);
        Ok(OptimalPolicy {
            solver,
            horizon,
            cache: Tables::default(),
            current: None,
            fallback,
            max_cached_entries: 64_000_000,
            stats: OptimalStats::default(),
            last_error: None,
        })
    }

    /// The solver.
    pub fn solver(&self) -> &StochasticSolver {
        &self.solver
    }

    /// The step limit its tables are solved for.
    pub fn horizon(&self) -> u32 {
        self.horizon
    }

    /// The episode's table, if any.
    pub fn solution(&self) -> Option<&Solution> {
        self.current.and_then(|k| self.cache.by_targets.get(&k))
    }

    /// The cached tables.
    pub fn tables(&self) -> &Tables {
        &self.cache
    }

    /// The fallback's planning effort.
    pub fn fallback_stats(&self) -> PlanningStats {
        self.fallback.stats
    }

    /// Solves the tables of `starts` now (one per target tuple, see
    /// [`StochasticSolver::tables`]), so that episodes from them only look actions up; returns
    /// the time it took.
    pub fn precompute(&mut self, starts: &[State]) -> Result<Duration, SolveError> {
        let clock = Instant::now();
        let tables = self.solver.tables(starts, self.horizon, None)?;
        for (_, solution) in tables.by_targets {
            self.add(solution);
        }
        let elapsed = clock.elapsed();
        self.stats.solve_time += elapsed;
        Ok(elapsed)
    }

    /// Takes tables solved elsewhere (e.g. an evaluation's reference, with this step limit)
    /// into the cache; tables of another step limit are dropped.
    pub fn adopt(&mut self, tables: Tables) {
        for (_, solution) in tables.by_targets {
            if solution.horizon == self.horizon {
                self.add(solution);
            }
        }
    }

    fn add(&mut self, solution: Solution) {
        if self.cache.policy_entries() + solution.policy_entries() > self.max_cached_entries
            && !self.cache.is_empty()
        {
            self.cache.clear();
            self.stats.evictions += 1;
        }
        self.cache.insert(solution);
    }
}

impl Policy<PickPlace> for OptimalPolicy {
    /// Finds or solves the table of the observed start; the fallback forgets its plan.
    fn reset(&mut self, _env: &PickPlace, obs: &State) {
        self.fallback.start_episode();
        self.last_error = None;
        if self.cache.get(obs).is_some() {
            self.stats.reused += 1;
            self.current = Some(obs.target_pos);
            return;
        }
        let clock = Instant::now();
        let solved = self.solver.solve(obs, self.horizon);
        self.stats.solve_time += clock.elapsed();
        self.stats.solves += 1;
        match solved {
            Ok(solution) => {
                self.add(solution);
                self.current = Some(obs.target_pos);
            }
            Err(e) => {
                self.current = None;
                self.stats.failed_solves += 1;
                self.last_error = Some(e);
            }
        }
    }

    fn act(&mut self, _env: &PickPlace, obs: &State, t: u32) -> usize {
        match self.solution().and_then(|s| s.action(obs, t)) {
            Some(a) => a.index(),
            None => {
                self.stats.off_table_steps += 1;
                self.fallback.next_action(obs).index()
            }
        }
    }
}

/// The planning policies a command can name (`--policy`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    /// [`OpenLoop`]: plan once with the noise-free A*, execute blindly.
    OpenLoop,
    /// [`Replan`]: FF-Replan, A* from the observation whenever it departs from the plan.
    Replan,
    /// [`OptimalPolicy`]: the value-iteration table of the noisy task.
    Optimal,
}

impl std::str::FromStr for PolicyKind {
    type Err = String;
    fn from_str(s: &str) -> Result<PolicyKind, String> {
        PolicyKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                format!("unknown policy {s:?}: expected \"open-loop\", \"replan\" or \"optimal\"")
            })
    }
}

impl PolicyKind {
    /// Every kind, in the order `--policy` lists them.
    pub const ALL: [PolicyKind; 3] = [
        PolicyKind::OpenLoop,
        PolicyKind::Replan,
        PolicyKind::Optimal,
    ];

    /// The name `--policy` takes.
    pub fn name(self) -> &'static str {
        match self {
            PolicyKind::OpenLoop => "open-loop",
            PolicyKind::Replan => "replan",
            PolicyKind::Optimal => "optimal",
        }
    }
}

/// One of the planning policies, so that `sim`, `eval` and the experiments run whichever is
/// named the same way.
#[derive(Clone, Debug)]
pub enum PlanningPolicy {
    /// See [`OpenLoop`].
    OpenLoop(OpenLoop),
    /// See [`Replan`].
    Replan(Replan),
    /// See [`OptimalPolicy`].
    Optimal(Box<OptimalPolicy>),
}

impl PlanningPolicy {
    /// The policy `kind` for `solver`'s task, noise and reward, with step limit `horizon` (the
    /// optimal policy's; the others ignore it). Only the optimal policy can be refused (a task
    /// too large for its tables).
    pub fn new(
        kind: PolicyKind,
        solver: StochasticSolver,
        horizon: u32,
    ) -> Result<Self, SolveError> {
        Ok(match kind {
            PolicyKind::OpenLoop => {
                PlanningPolicy::OpenLoop(OpenLoop::new(solver.task, solver.reward))
            }
            PolicyKind::Replan => PlanningPolicy::Replan(Replan::new(solver.task, solver.reward)),
            PolicyKind::Optimal => {
                PlanningPolicy::Optimal(Box::new(OptimalPolicy::new(solver, horizon)?))
            }
        })
    }

    /// Which policy it is.
    pub fn kind(&self) -> PolicyKind {
        match self {
            PlanningPolicy::OpenLoop(_) => PolicyKind::OpenLoop,
            PlanningPolicy::Replan(_) => PolicyKind::Replan,
            PlanningPolicy::Optimal(_) => PolicyKind::Optimal,
        }
    }

    /// Its A* searches so far: the open loop's one per episode, the replanner's, the optimal
    /// policy's fallback's.
    pub fn planning(&self) -> PlanningStats {
        match self {
            PlanningPolicy::OpenLoop(p) => p.stats,
            PlanningPolicy::Replan(p) => p.stats,
            PlanningPolicy::Optimal(p) => p.fallback_stats(),
        }
    }

    /// The optimal policy, if it is that one.
    pub fn optimal(&self) -> Option<&OptimalPolicy> {
        match self {
            PlanningPolicy::Optimal(p) => Some(p),
            _ => None,
        }
    }
}

impl Policy<PickPlace> for PlanningPolicy {
    fn reset(&mut self, env: &PickPlace, obs: &State) {
        match self {
            PlanningPolicy::OpenLoop(p) => p.reset(env, obs),
            PlanningPolicy::Replan(p) => p.reset(env, obs),
            PlanningPolicy::Optimal(p) => p.reset(env, obs),
        }
    }

    fn act(&mut self, env: &PickPlace, obs: &State, t: u32) -> usize {
        match self {
            PlanningPolicy::OpenLoop(p) => p.act(env, obs, t),
            PlanningPolicy::Replan(p) => p.act(env, obs, t),
            PlanningPolicy::Optimal(p) => p.act(env, obs, t),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::noise::tests::{mixed, st};
    use crate::env::{Encoding, Env, PickPlace};

    fn solver(n: usize, m: usize, noise: &str) -> StochasticSolver {
        let task = Task::new(n, m).unwrap();
        StochasticSolver::new(task, noise.parse().unwrap(), RewardKind::Shaped).unwrap()
    }

    fn close(a: f64, b: f64, what: &str) {
        assert!((a - b).abs() < 1e-12, "{what}: {a} vs {b}");
    }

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
        let mut tables: HashMap<[u8; 8], Solution> = HashMap::new();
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

    #[test]
    fn too_large_tasks_are_refused_before_allocating() {
        let s = solver(4, 12, "grasp=0.1,slip=0.05,move=0.1,push=0.02");
        let start = PickPlace::new(s.task, RewardKind::Shaped, Encoding::Raw).true_state();
        let err = s.solve(&start, 45).unwrap_err().to_string();
        assert!(
            err.contains("(4,12) task")
                && err.contains("transitions")
                && err.contains("limit of 10000000"),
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
        let tight = StochasticSolver {
            max_policy_entries: 100,
            ..solver(1, 3, "none")
        };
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

    /// One action of `policy` through the `Policy` trait.
    fn act(policy: &mut impl Policy<PickPlace>, env: &PickPlace, obs: &State, t: u32) -> Action {
        Action::from_index(policy.act(env, obs, t))
    }

    /// Runs `episodes` episodes of `policy` from seeded resets; (successes, total steps).
    fn run(
        env: &mut PickPlace,
        episodes: u64,
        horizon: u32,
        policy: &mut impl Policy<PickPlace>,
    ) -> (u64, u64) {
        let (mut successes, mut steps) = (0, 0);
        for seed in 0..episodes {
            let mut obs = env.reset(Some(seed));
            policy.reset(env, &obs);
            for t in 0..horizon {
                let a = policy.act(env, &obs, t);
                let step = env.step(a);
                obs = step.state;
                steps += 1;
                if step.terminated {
                    successes += 1;
                    break;
                }
            }
        }
        (successes, steps)
    }

    #[test]
    fn without_noise_every_policy_solves_every_start_in_the_plans_steps() {
        let task = Task::new(2, 6).unwrap();
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let planner = Planner::new(task, RewardKind::Shaped);
        let shortest: u64 = (0..100)
            .map(|seed| {
                planner
                    .plan(&env.reset(Some(seed)), Objective::Steps)
                    .unwrap()
                    .steps() as u64
            })
            .sum();
        let mut open = OpenLoop::new(task, RewardKind::Shaped);
        assert_eq!(run(&mut env, 100, 45, &mut open), (100, shortest));
        let mut replan = Replan::new(task, RewardKind::Shaped);
        assert_eq!(run(&mut env, 100, 45, &mut replan), (100, shortest));
        assert_eq!((replan.stats.searches, replan.stats.replans), (100, 0));
        let solver = StochasticSolver::new(task, Noise::default(), RewardKind::Shaped).unwrap();
        let mut optimal = OptimalPolicy::new(solver, 45).unwrap();
        assert_eq!(run(&mut env, 100, 45, &mut optimal), (100, shortest));
        assert_eq!(optimal.stats.off_table_steps, 0);
        assert_eq!(optimal.stats.solves + optimal.stats.reused, 100);
        assert!(
            optimal.stats.reused > 0,
            "starts with the same targets share a table"
        );
    }

    /// A pick that always fails (grasp = 1) on (1,3) from arm 1, object 2, target 3: the
    /// open-loop plan (move to 2, pick, move to 3, place: lesson actions 4, 1, 5, 2) runs blind,
    /// then stays on 3 (action 5); the replanner sees the failed pick at step 2 and replans at
    /// every step from then on, picking again.
    #[test]
    fn open_loop_runs_blind_and_replan_counts_its_replans() {
        let task = Task::new(1, 3).unwrap();
        let noise: Noise = "grasp=1".parse().unwrap();
        let start = st(task, &[1, 0, 2, 3]);
        let mut env =
            PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise).unwrap();
        let mut open = OpenLoop::new(task, RewardKind::Shaped);
        let mut replan = Replan::new(task, RewardKind::Shaped);
        for (which, expected) in [(0, [4, 1, 5, 2, 5, 5]), (1, [4, 1, 1, 1, 1, 1])] {
            env.set_state(start).unwrap();
            open.reset(&env, &start);
            replan.reset(&env, &start);
            let mut obs = start;
            let mut numbers = Vec::new();
            for t in 0..6 {
                let a = if which == 0 {
                    act(&mut open, &env, &obs, t)
                } else {
                    act(&mut replan, &env, &obs, t)
                };
                numbers.push(a.number());
                obs = env.step(a.index()).state;
            }
            assert_eq!(numbers, expected, "policy {which}");
        }
        assert_eq!((replan.stats.searches, replan.stats.replans), (5, 4));
        // A new episode plans afresh, which is no replan.
        replan.reset(&env, &start);
        act(&mut replan, &env, &start, 0);
        assert_eq!((replan.stats.searches, replan.stats.replans), (6, 4));
    }

    /// Simulated episodes of the optimal policy from one start agree with the exact numbers:
    /// 4,000 episodes, the success count and the mean steps within 4 standard errors.
    #[test]
    fn simulation_agrees_with_the_exact_optimum() {
        let task = Task::new(2, 6).unwrap();
        let noise: Noise = "grasp=0.3,slip=0.2,move=0.3,push=0.1".parse().unwrap();
        let horizon = 12;
        let mut env =
            PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise.clone()).unwrap();
        let start = env.reset(Some(3));
        let solver = StochasticSolver::new(task, noise, RewardKind::Shaped).unwrap();
        let exact = solver.solve(&start, horizon).unwrap();
        let mut policy = OptimalPolicy::new(solver, horizon).unwrap();
        let episodes = 4000;
        let (mut successes, mut steps, mut square) = (0u64, 0.0, 0.0);
        for _ in 0..episodes {
            env.set_state(start).unwrap();
            policy.reset(&env, &start);
            let mut obs = start;
            let mut n = 0.0;
            for t in 0..horizon {
                let a = act(&mut policy, &env, &obs, t);
                let step = env.step(a.index());
                obs = step.state;
                n += 1.0;
                if step.terminated {
                    successes += 1;
                    break;
                }
            }
            steps += n;
            square += n * n;
        }
        let p = exact.success_probability;
        assert!(p > 0.3 && p < 0.95, "a horizon that cuts: {p}");
        let se = (p * (1.0 - p) / episodes as f64).sqrt();
        let freq = successes as f64 / episodes as f64;
        assert!((freq - p).abs() < 4.0 * se, "{freq} vs {p}");
        let mean = steps / episodes as f64;
        let sd = (square / episodes as f64 - mean * mean).sqrt();
        assert!(
            (mean - exact.expected_steps).abs() < 4.0 * sd / (episodes as f64).sqrt(),
            "{mean} vs {}",
            exact.expected_steps
        );
        assert_eq!(policy.stats.off_table_steps, 0);
        assert_eq!(
            (policy.stats.solves, policy.stats.reused),
            (1, episodes - 1)
        );
        // The open-loop plan does worse, and replanning no better than the optimum.
        let mut open = OpenLoop::new(task, RewardKind::Shaped);
        let mut replan = Replan::new(task, RewardKind::Shaped);
        let mut wins = [0u64; 2];
        for _ in 0..episodes {
            for (k, which) in [0, 1].into_iter().enumerate() {
                env.set_state(start).unwrap();
                open.reset(&env, &start);
                replan.reset(&env, &start);
                let mut obs = start;
                for t in 0..horizon {
                    let a = if which == 0 {
                        act(&mut open, &env, &obs, t)
                    } else {
                        act(&mut replan, &env, &obs, t)
                    };
                    let step = env.step(a.index());
                    obs = step.state;
                    if step.terminated {
                        wins[k] += 1;
                        break;
                    }
                }
            }
        }
        let open_freq = wins[0] as f64 / episodes as f64;
        let replan_freq = wins[1] as f64 / episodes as f64;
        assert!(open_freq < p - 4.0 * se, "open loop {open_freq} vs {p}");
        assert!(replan_freq < p + 4.0 * se, "replan {replan_freq} vs {p}");
        assert!(replan.stats.replans > 0 && replan.stats.replan_time <= replan.stats.search_time);
    }

    /// Under sensor noise the optimum is labelled an upper bound, and observations the true
    /// dynamics cannot reach send the optimal policy to its replanning fallback.
    #[test]
    fn sensor_noise_labels_the_bound_and_falls_back_off_the_table() {
        let task = Task::new(1, 3).unwrap();
        let solver =
            StochasticSolver::new(task, "sensor=0.2".parse().unwrap(), RewardKind::Shaped).unwrap();
        let start = st(task, &[1, 0, 2, 3]);
        let solution = solver.solve(&start, 45).unwrap();
        assert!(solution.upper_bound);
        assert_eq!(
            (solution.success_probability, solution.expected_steps),
            (1.0, 4.0)
        );
        // With one object everything with target 3 is reachable; a state with another target
        // is not on this table.
        let elsewhere = st(task, &[1, 0, 3, 2]);
        assert!(!solution.contains(&elsewhere));
        let env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let mut policy = OptimalPolicy::new(solver, 45).unwrap();
        policy.reset(&env, &start);
        assert_eq!(act(&mut policy, &env, &start, 0), Action::MoveTo(2));
        assert_eq!(act(&mut policy, &env, &elsewhere, 1), Action::MoveTo(3));
        assert_eq!(policy.stats.off_table_steps, 1);
        assert_eq!(policy.fallback_stats().searches, 1);
        // Past the step limit too.
        assert_eq!(act(&mut policy, &env, &start, 45), Action::MoveTo(2));
        assert_eq!(policy.stats.off_table_steps, 2);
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

    /// The optimal policy caches one table per target tuple: over 300 seeded (2,6) starts it
    /// solves at most 30 times and acts as a fresh solve of each start would; precomputed
    /// tables leave nothing to solve; a cache too small for two tables is emptied.
    #[test]
    fn the_optimal_policy_caches_its_tables() {
        let task = Task::new(2, 6).unwrap();
        let noise: Noise = "grasp=0.2,move=0.1".parse().unwrap();
        let mut env =
            PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise.clone()).unwrap();
        let solver = StochasticSolver::new(task, noise, RewardKind::Shaped).unwrap();
        let mut policy = OptimalPolicy::new(solver.clone(), 30).unwrap();
        let starts: Vec<State> = (0..300).map(|seed| env.reset(Some(seed))).collect();
        for (k, start) in starts.iter().enumerate() {
            policy.reset(&env, start);
            if k % 30 == 0 {
                let fresh = solver.solve(start, 30).unwrap();
                for t in [0, 3, 10] {
                    assert_eq!(
                        Some(act(&mut policy, &env, start, t)),
                        fresh.action(start, t)
                    );
                }
            }
        }
        let st = policy.stats;
        assert!(st.solves <= 30, "{st:?}");
        assert_eq!(st.solves + st.reused, 300);
        assert_eq!(st.evictions, 0);
        let mut warm = OptimalPolicy::new(solver.clone(), 30).unwrap();
        warm.precompute(&starts).unwrap();
        for start in &starts {
            warm.reset(&env, start);
        }
        assert_eq!((warm.stats.solves, warm.stats.reused), (0, 300));
        let mut small = OptimalPolicy::new(solver, 30).unwrap();
        small.max_cached_entries = 30 * 252;
        for start in &starts[..20] {
            small.reset(&env, start);
        }
        assert!(small.stats.evictions > 0 && small.tables().len() == 1);
    }

    /// `PlanningPolicy` is the policy its kind names: the same actions as the policy itself.
    #[test]
    fn planning_policy_dispatches_to_its_kind() {
        let task = Task::new(2, 6).unwrap();
        let noise: Noise = "grasp=0.3,move=0.2".parse().unwrap();
        let mut env =
            PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise.clone()).unwrap();
        let solver = StochasticSolver::new(task, noise, RewardKind::Shaped).unwrap();
        for kind in [
            PolicyKind::OpenLoop,
            PolicyKind::Replan,
            PolicyKind::Optimal,
        ] {
            let mut wrapped = PlanningPolicy::new(kind, solver.clone(), 30).unwrap();
            assert_eq!(wrapped.kind(), kind);
            let mut own: Box<dyn Policy<PickPlace>> = match kind {
                PolicyKind::OpenLoop => Box::new(OpenLoop::new(task, RewardKind::Shaped)),
                PolicyKind::Replan => Box::new(Replan::new(task, RewardKind::Shaped)),
                PolicyKind::Optimal => Box::new(OptimalPolicy::new(solver.clone(), 30).unwrap()),
            };
            for seed in 0..5 {
                let mut obs = env.reset(Some(seed));
                wrapped.reset(&env, &obs);
                own.reset(&env, &obs);
                for t in 0..30 {
                    let a = wrapped.act(&env, &obs, t);
                    assert_eq!(a, own.act(&env, &obs, t), "{kind:?} seed {seed} t {t}");
                    let step = env.step(a);
                    obs = step.state;
                    if step.terminated {
                        break;
                    }
                }
            }
            if kind == PolicyKind::Replan {
                assert!(wrapped.planning().replans > 0);
            }
            assert_eq!(wrapped.optimal().is_some(), kind == PolicyKind::Optimal);
        }
    }
}
