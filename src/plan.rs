//! plan: the exact optimal planner, beside the learner between env and train/eval, depending
//! on env only. Every PickPlace task is a finite deterministic MDP, so from any state A* finds a
//! shortest plan or a best-return plan exactly, searching from that state only. Also: the
//! optimal discounted value V*(s) (value iteration over the states reachable from s) and the
//! planner as a [`Policy`]. Comparing agents with the optimum, and the stop-value bounds, sit
//! above this and `eval`, in `optimum`.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap, VecDeque};

use serde::{Deserialize, Serialize};

use crate::env::pick_place::{
    self, Action, State, Task, is_done, transition, valid_pick, valid_place,
};
use crate::env::policy::Policy;
use crate::env::{PickPlace, RewardKind};

/// What a plan optimises.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// Fewest steps.
    #[default]
    Steps,
    /// Largest undiscounted return.
    Return,
}

impl Objective {
    /// The names [`Objective`] parses from, in order.
    pub const NAMES: [&'static str; 2] = ["steps", "return"];
}

impl std::str::FromStr for Objective {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "steps" => Ok(Objective::Steps),
            "return" => Ok(Objective::Return),
            other => Err(format!(
                "unknown objective {other:?}: expected \"steps\" or \"return\""
            )),
        }
    }
}

/// Why no plan was produced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error(
        "the search from {state} needed more than {limit} states; raise the limit or plan a \
         smaller task"
    )]
    TooLarge { state: String, limit: usize },

    /// A start whose targets no state reaches ([`Task::check_goal`]).
    #[error("no plan from {state}: {reason}")]
    Unreachable { state: String, reason: String },
}

/// An optimal plan from a state.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// The actions, in order.
    pub actions: Vec<Action>,
    /// The states visited: the start, then one per action.
    pub states: Vec<State>,
    /// The rewards, one per action (the environment's, bit for bit).
    pub rewards: Vec<f64>,
}

impl Plan {
    /// Number of actions.
    pub fn steps(&self) -> usize {
        self.actions.len()
    }

    /// Sum of rewards, in order (as an episode sums them).
    pub fn total_return(&self) -> f64 {
        // From +0.0: an empty f64 `sum()` is −0.0.
        self.rewards.iter().fold(0.0, |a, r| a + r)
    }
}

/// The largest reward a step that does not finish the task can have: shaped −0.5 (at least one
/// object misplaced costs −2, the best action part is +1.5), sparse −0.01.
pub fn max_non_final_reward(reward: RewardKind) -> f64 {
    match reward {
        RewardKind::Shaped => -0.5,
        RewardKind::Sparse => -0.01,
    }
}

/// The bound [`Planner::new`] gives a search: 5 million states (about 200 MB).
pub const DEFAULT_MAX_STATES: usize = 5_000_000;

/// A* over PickPlace states.
#[derive(Clone, Debug)]
pub struct Planner {
    /// The task.
    pub task: Task,
    /// The reward plans are scored with.
    pub reward: RewardKind,
    /// Most states one search may hold before it stops with [`PlanError::TooLarge`].
    pub max_states: usize,
}

struct Node {
    state: State,
    parent: u32,
    action: Action,
    g: i64,
}

impl Planner {
    /// A planner with a bound of [`DEFAULT_MAX_STATES`] states per search.
    pub fn new(task: Task, reward: RewardKind) -> Planner {
        Planner {
            task,
            reward,
            max_states: DEFAULT_MAX_STATES,
        }
    }

    /// The actions that can change `s`: a valid pick or place, and moves elsewhere. The others
    /// only spend a step, so no optimal plan uses them.
    fn useful_actions(&self, s: &State, out: &mut Vec<Action>) {
        out.clear();
        if valid_pick(s) {
            out.push(Action::Pick);
        }
        if valid_place(s) {
            out.push(Action::Place);
        }
        out.extend(
            (1..=self.task.locations() as u8)
                .filter(|&l| l != s.arm_pos)
                .map(Action::MoveTo),
        );
    }

    /// A lower bound on the steps to the goal: per misplaced object on the floor a pick, a
    /// place, a move to its target and a move to it unless the arm is there; per carried one a
    /// place and a move unless the arm is at its target. It ignores blocking, so it never
    /// overestimates.
    fn steps_bound(s: &State) -> i64 {
        let mut h = 0;
        for i in 0..pick_place::MAX_OBJECTS {
            let (p, t) = (s.objects_pos[i], s.target_pos[i]);
            if p == t {
                continue;
            }
            h += if p == 0 {
                1 + (s.arm_pos != t) as i64
            } else {
                3 + (s.arm_pos != p) as i64
            };
        }
        h
    }

    /// Edge cost and heuristic in the objective's integer units. Returns are searched in
    /// hundredths (every reward is a multiple of 0.01), so ties and sums are exact; the final
    /// +2 ends every plan and is left out (cost 0).
    fn cost(&self, objective: Objective, s: &State, a: Action, next: &State) -> i64 {
        match objective {
            Objective::Steps => 1,
            Objective::Return if is_done(next) => 0,
            Objective::Return => -(self.reward.reward(s, a, next) * 100.0).round() as i64,
        }
    }

    fn heuristic(&self, objective: Objective, s: &State) -> i64 {
        let h = Self::steps_bound(s);
        match objective {
            Objective::Steps => h,
            Objective::Return => {
                let per_step = -(max_non_final_reward(self.reward) * 100.0).round() as i64;
                per_step * (h - 1).max(0)
            }
        }
    }

    /// A lower bound on the cost of a best-return plan from `s` (not solved), in hundredths,
    /// for pruning (shaped reward): every step but the last costs 2 per object misplaced after
    /// it, less at most 1.5 (the largest action part: a move onto the carried object's
    /// target); the last step costs nothing. The misplaced count falls only by a place on a
    /// target, by one. The first such fall takes at least `first` steps (the fewest one object
    /// needs, as [`Self::steps_bound`] counts them); each further net fall takes at least 4
    /// more: the arm stands empty on the target it just filled, so it moves, picks an object
    /// from a place that is not its target (a pick from a target would raise the count), moves
    /// to that target and places it. At least one object stays misplaced until the last step,
    /// and a plan has at least `steps_bound` steps, each costing at least 0.5.
    fn return_bound(&self, s: &State) -> i64 {
        let (mut misplaced, mut first) = (0i64, i64::MAX);
        for i in 0..pick_place::MAX_OBJECTS {
            let (p, t) = (s.objects_pos[i], s.target_pos[i]);
            if p == t {
                continue;
            }
            misplaced += 1;
            first = first.min(if p == 0 {
                1 + (s.arm_pos != t) as i64
            } else {
                3 + (s.arm_pos != p) as i64
            });
        }
        let steps = Self::steps_bound(s);
        (1..steps)
            .map(|t| {
                let placed = if t < first { 0 } else { 1 + (t - first) / 4 };
                200 * (misplaced - placed).max(1) - 150
            })
            .sum()
    }

    /// An optimal plan from `start` (ties broken deterministically: lower f, then lower h, then
    /// earlier discovery). A start that is already solved gets the empty plan.
    ///
    /// A best-return search under the shaped reward first finds a shortest plan and then leaves
    /// out every state whose cost so far plus a lower bound on the cost still to come (two per
    /// misplaced object a step, the objects placed at most one per four steps after the first)
    /// exceeds that plan's: no such state lies on a plan at least as good, so the search
    /// returns the same plan as one without the cut (it expands the same states in the same
    /// order up to the first optimal goal), holding far fewer states — on (8,16) at most
    /// 50,000 over the first 100 held-out starts, where the uncut search outgrows 5 million.
    pub fn plan(&self, start: &State, objective: Objective) -> Result<Plan, PlanError> {
        let incumbent = match (objective, self.reward) {
            // The sparse heuristic is already the steps bound: a cut would gain nothing.
            (Objective::Steps, _) | (Objective::Return, RewardKind::Sparse) => None,
            (Objective::Return, RewardKind::Shaped) => {
                match self.search(start, Objective::Steps, None) {
                    Ok(shortest) => Some(self.plan_cost(Objective::Return, &shortest)),
                    Err(e @ PlanError::Unreachable { .. }) => return Err(e),
                    Err(PlanError::TooLarge { .. }) => None,
                }
            }
        };
        self.search(start, objective, incumbent)
    }

    /// The cost of `plan` in `objective`'s integer units.
    fn plan_cost(&self, objective: Objective, plan: &Plan) -> i64 {
        plan.actions
            .iter()
            .zip(plan.states.windows(2))
            .map(|(&a, w)| self.cost(objective, &w[0], a, &w[1]))
            .sum()
    }

    /// A* from `start`; with an `incumbent` cost (best-return searches only) every state whose
    /// cost so far plus [`Self::return_bound`] exceeds it is left out.
    fn search(
        &self,
        start: &State,
        objective: Objective,
        incumbent: Option<i64>,
    ) -> Result<Plan, PlanError> {
        let unreachable = |reason: String| PlanError::Unreachable {
            state: format!("{:?}", self.task.state_vec(start)),
            reason,
        };
        self.task
            .check_goal(start)
            .map_err(|e| unreachable(e.to_string()))?;
        let mut nodes = vec![Node {
            state: *start,
            parent: u32::MAX,
            action: Action::Pick,
            g: 0,
        }];
        let mut best: HashMap<State, i64> = HashMap::from([(*start, 0)]);
        let mut open = BinaryHeap::from([Reverse((self.heuristic(objective, start), 0i64, 0u32))]);
        let mut actions = Vec::new();
        while let Some(Reverse((_, _, idx))) = open.pop() {
            let (state, g) = (nodes[idx as usize].state, nodes[idx as usize].g);
            if best.get(&state).is_some_and(|&b| b < g) {
                continue; // a better path to this state was found after this entry was queued
            }
            if is_done(&state) {
                return Ok(self.reconstruct(&nodes, idx));
            }
            self.useful_actions(&state, &mut actions);
            for &a in &actions {
                let next = transition(&state, a);
                let ng = g + self.cost(objective, &state, a, &next);
                if best.get(&next).is_some_and(|&b| b <= ng) {
                    continue;
                }
                if incumbent.is_some_and(|c| !is_done(&next) && ng + self.return_bound(&next) > c) {
                    continue;
                }
                if nodes.len() >= self.max_states {
                    return Err(PlanError::TooLarge {
                        state: format!("{:?}", self.task.state_vec(start)),
                        limit: self.max_states,
                    });
                }
                best.insert(next, ng);
                let h = self.heuristic(objective, &next);
                nodes.push(Node {
                    state: next,
                    parent: idx,
                    action: a,
                    g: ng,
                });
                open.push(Reverse((ng + h, h, nodes.len() as u32 - 1)));
            }
        }
        // With M ≥ N + 1 and distinct targets (checked above) every goal is reachable: the
        // search ends on a solved state before the queue empties.
        Err(unreachable(
            "the search visited every reachable state and none solves the task".into(),
        ))
    }

    fn reconstruct(&self, nodes: &[Node], mut idx: u32) -> Plan {
        let mut actions = Vec::new();
        while nodes[idx as usize].parent != u32::MAX {
            actions.push(nodes[idx as usize].action);
            idx = nodes[idx as usize].parent;
        }
        actions.reverse();
        let mut states = vec![nodes[0].state];
        let mut rewards = Vec::with_capacity(actions.len());
        for &a in &actions {
            let s = *states.last().unwrap();
            let next = transition(&s, a);
            rewards.push(self.reward.reward(&s, a, &next));
            states.push(next);
        }
        Plan {
            actions,
            states,
            rewards,
        }
    }

    /// V*(start): the optimal discounted return Σ γᵗ rₜ, the episode ending when the task is
    /// solved, by value iteration over the states reachable from `start` (all M + 2 actions).
    pub fn optimal_value(&self, start: &State, discount: f64) -> Result<f64, PlanError> {
        let mut index: HashMap<State, usize> = HashMap::from([(*start, 0)]);
        let mut states = vec![*start];
        let mut queue = VecDeque::from([0usize]);
        let n_actions = self.task.num_actions();
        let mut edges: Vec<(f64, usize, bool)> = Vec::new(); // per state, per action
        while let Some(i) = queue.pop_front() {
            let s = states[i];
            for a in 0..n_actions {
                let a = Action::from_index(a);
                let next = transition(&s, a);
                let done = is_done(&next);
                let j = match index.get(&next) {
                    Some(&j) => j,
                    None if done => usize::MAX,
                    None => {
                        if states.len() >= self.max_states {
                            return Err(PlanError::TooLarge {
                                state: format!("{:?}", self.task.state_vec(start)),
                                limit: self.max_states,
                            });
                        }
                        index.insert(next, states.len());
                        states.push(next);
                        queue.push_back(states.len() - 1);
                        states.len() - 1
                    }
                };
                edges.push((self.reward.reward(&s, a, &next), j, done));
            }
        }
        let mut v = vec![0.0f64; states.len()];
        for _ in 0..100_000 {
            let mut change = 0.0f64;
            for i in 0..states.len() {
                let row = &edges[i * n_actions..(i + 1) * n_actions];
                let best = row
                    .iter()
                    .map(|&(r, j, done)| if done { r } else { r + discount * v[j] })
                    .fold(f64::NEG_INFINITY, f64::max);
                change = change.max((best - v[i]).abs());
                v[i] = best;
            }
            if change < 1e-12 {
                break;
            }
        }
        Ok(v[0])
    }
}

/// The planner as a policy: it follows an optimal plan from the observation it is asked about,
/// step by step (by the step index `t`), and plans anew whenever the observation is not the
/// state its plan expected at `t` — or when a new episode starts ([`Policy::reset`] drops the
/// plan).
pub struct PlannerPolicy {
    planner: Planner,
    objective: Objective,
    /// The plan being followed and the step index its first action was taken at.
    plan: Option<(Plan, u32)>,
}

impl PlannerPolicy {
    /// Plans with `planner` for `objective`.
    pub fn new(planner: Planner, objective: Objective) -> Self {
        PlannerPolicy {
            planner,
            objective,
            plan: None,
        }
    }

    /// The position in the current plan of step `t` when `obs` is the state the plan expects
    /// there and an action remains.
    fn position(&self, obs: &State, t: u32) -> Option<usize> {
        let (plan, first) = self.plan.as_ref()?;
        let k = t.checked_sub(*first)? as usize;
        (k < plan.steps() && plan.states[k] == *obs).then_some(k)
    }
}

impl Policy<PickPlace> for PlannerPolicy {
    fn reset(&mut self, _env: &PickPlace, _obs: &State) {
        self.plan = None;
    }

    fn act(&mut self, _env: &PickPlace, obs: &State, t: u32) -> usize {
        if self.position(obs, t).is_none() {
            // A search that exceeds the memory bound falls back to staying put (a move to the
            // arm's own location), which the evaluation counts as a failure.
            self.plan = self.planner.plan(obs, self.objective).ok().map(|p| (p, t));
        }
        match self.position(obs, t) {
            Some(k) => self.plan.as_ref().unwrap().0.actions[k].index(),
            None => Action::MoveTo(obs.arm_pos).index(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Encoding, Env};

    fn planner(n: usize, m: usize) -> Planner {
        Planner::new(Task::new(n, m).unwrap(), RewardKind::Shaped)
    }

    /// Two objects with one target: the task accepts the state (the environment steps it), the
    /// planner and the exact solver refuse it by name, at once, for both objectives.
    #[test]
    fn an_unreachable_goal_is_an_error_not_a_search() {
        let p = planner(2, 6);
        let s = p.task.state_from_slice(&[1, 0, 2, 3, 4, 4]).unwrap();
        for objective in [Objective::Steps, Objective::Return] {
            let err = p.plan(&s, objective).unwrap_err();
            assert!(matches!(err, PlanError::Unreachable { .. }), "{err}");
            assert!(
                err.to_string()
                    .contains("objects 1 and 2 both have target 4")
            );
        }
        let noise: crate::env::noise::Noise = "push=0.3".parse().unwrap();
        let solver = crate::stochastic::StochasticSolver::new(p.task, noise, p.reward).unwrap();
        assert!(matches!(
            solver.solve(&s, 30),
            Err(crate::stochastic::SolveError::Goal(_))
        ));
        // Distinct targets plan as before.
        let ok = p.task.state_from_slice(&[1, 0, 2, 3, 4, 5]).unwrap();
        assert!(p.plan(&ok, Objective::Steps).is_ok());
    }

    /// Replaying a plan in the environment reaches done in its steps with its return.
    fn assert_valid(p: &Planner, start: &State, plan: &Plan) {
        let mut env = PickPlace::new(p.task, p.reward, Encoding::Raw);
        env.set_state(*start).unwrap();
        let mut ret = 0.0;
        for (k, a) in plan.actions.iter().enumerate() {
            let step = env.step(a.index());
            ret += step.reward;
            assert_eq!(
                step.terminated,
                k + 1 == plan.steps(),
                "done only at the end"
            );
            assert_eq!(step.state, plan.states[k + 1]);
        }
        assert_eq!(ret, plan.total_return());
    }

    /// Reference from the lesson's code: (1,3) needs 4 steps and returns −1.0 from every start
    /// (−1.5, −1, −0.5, +2).
    #[test]
    fn one_object_plans_are_four_steps_and_minus_one() {
        let p = planner(1, 3);
        for (s, _) in p.task.starts(100).unwrap() {
            for objective in [Objective::Steps, Objective::Return] {
                let plan = p.plan(&s, objective).unwrap();
                assert_valid(&p, &s, &plan);
                assert_eq!(plan.steps(), 4);
                assert_eq!(plan.total_return(), -1.0);
            }
        }
    }

    /// Reference: (2,6) — 8 steps / −12.0 except the swap starts (target 1 = object 2's start
    /// and target 2 = object 1's), which need 12 steps / −26.51; 8.16 steps expected over
    /// resets (the swap has probability 1/5 · 1/5); a shortest plan is always a best-return
    /// plan.
    #[test]
    fn two_object_plans_match_the_reference() {
        let p = planner(2, 6);
        let mut expected_steps = 0.0;
        for (s, prob) in p.task.starts(10_000).unwrap() {
            let shortest = p.plan(&s, Objective::Steps).unwrap();
            let best = p.plan(&s, Objective::Return).unwrap();
            assert_valid(&p, &s, &shortest);
            assert_valid(&p, &s, &best);
            let swap = s.target_pos[0] == s.objects_pos[1] && s.target_pos[1] == s.objects_pos[0];
            let (steps, ret) = if swap { (12, -26.51) } else { (8, -12.0) };
            assert_eq!(shortest.steps(), steps, "{s:?}");
            assert_eq!(best.steps(), steps, "{s:?}");
            assert!(
                (best.total_return() - ret).abs() < 1e-9,
                "{s:?}: {}",
                best.total_return()
            );
            assert!(shortest.total_return() <= best.total_return());
            expected_steps += prob * steps as f64;
        }
        assert!((expected_steps - 8.16).abs() < 1e-9, "{expected_steps}");
    }

    #[test]
    fn larger_tasks_plan_fast_and_the_memory_bound_is_an_error() {
        let task = Task::new(4, 12).unwrap();
        let p = Planner::new(task, RewardKind::Shaped);
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        for seed in 0..5 {
            let s = env.reset(Some(seed));
            let plan = p.plan(&s, Objective::Steps).unwrap();
            assert_valid(&p, &s, &plan);
            assert!(plan.steps() >= 16);
        }
        let tiny = Planner {
            max_states: 10,
            ..p
        };
        let s = env.reset(Some(0));
        let err = tiny.plan(&s, Objective::Steps).unwrap_err().to_string();
        assert!(err.contains("more than 10 states"), "{err}");
    }

    /// Every state of (2,5) and (3,5) that is not solved — every arm position and load, every
    /// placement, every target tuple: the pruning bound never exceeds the cost of a best-return
    /// plan (found without the cut), so the cut leaves out no state of an optimal plan.
    #[test]
    fn the_return_bound_never_overestimates() {
        for (n, m) in [(2, 5), (3, 5)] {
            let p = planner(n, m);
            let mut checked = 0;
            let len = p.task.state_len();
            let mut v = vec![0i64; len];
            // Every vector of the right ranges; the task's own checks keep the states.
            let radix: Vec<i64> = (0..len)
                .map(|k| match k {
                    0 => m as i64,
                    1 => n as i64 + 1,
                    k if k < 2 + n => m as i64 + 1,
                    _ => m as i64,
                })
                .collect();
            let total: i64 = radix.iter().product();
            for code in 0..total {
                let mut c = code;
                for k in 0..len {
                    let lo = if k == 0 || k >= 2 + n { 1 } else { 0 };
                    v[k] = lo + c % radix[k];
                    c /= radix[k];
                }
                let Ok(s) = p.task.state_from_slice(&v) else {
                    continue;
                };
                if p.task.check_goal(&s).is_err() || is_done(&s) {
                    continue;
                }
                let plan = p.search(&s, Objective::Return, None).unwrap();
                let cost = p.plan_cost(Objective::Return, &plan);
                assert!(
                    p.return_bound(&s) <= cost,
                    "{v:?}: {} > {cost}",
                    p.return_bound(&s)
                );
                checked += 1;
            }
            assert!(checked > 1000, "({n},{m}): {checked} states");
        }
    }

    /// The cut changes nothing but the work: best-return plans with it equal those without it,
    /// action for action, from starts and from states a random walk leads to, for both rewards.
    #[test]
    fn best_return_plans_are_the_same_with_the_cut() {
        use rand::Rng;
        let mut rng = crate::seed::stream(3, crate::seed::Stream::Eval);
        for reward in [RewardKind::Shaped, RewardKind::Sparse] {
            for (n, m, count) in [(2, 6, 400), (3, 8, 200), (4, 12, 40), (5, 12, 10)] {
                let task = Task::new(n, m).unwrap();
                let p = Planner::new(task, reward);
                let mut env = PickPlace::new(task, reward, Encoding::Raw);
                for seed in 0..count {
                    let mut s = env.reset(Some(seed));
                    if seed % 2 == 1 {
                        for _ in 0..rng.random_range(0..12) {
                            let a = Action::from_index(rng.random_range(0..task.num_actions()));
                            let next = transition(&s, a);
                            if !is_done(&next) {
                                s = next;
                            }
                        }
                    }
                    let cut = p.plan(&s, Objective::Return).unwrap();
                    assert_eq!(cut, p.search(&s, Objective::Return, None).unwrap(), "{s:?}");
                }
            }
        }
    }

    /// With the cut a best-return search on (8,16) fits the default bound with room to spare
    /// (without it the first held-out start needs more than 5 M states), and its plan is at
    /// least as good as a shortest one.
    #[test]
    fn best_return_plans_fit_on_eight_objects() {
        let task = Task::new(8, 16).unwrap();
        let p = Planner {
            max_states: 500_000,
            ..Planner::new(task, RewardKind::Shaped)
        };
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        for seed in 1_000_000_000..1_000_000_005 {
            let s = env.reset(Some(seed));
            let best = p.plan(&s, Objective::Return).unwrap();
            assert_valid(&p, &s, &best);
            let shortest = p.plan(&s, Objective::Steps).unwrap();
            assert!(best.total_return() >= shortest.total_return());
        }
    }

    /// V* of (1,3) is the discounted return of its 4-step plan (rewards −1.5, −1, −0.5, +2):
    /// with γ = 0.99, −1.5 − 0.99·1 − 0.9801·0.5 + 0.970299·2 = −1.039452; with γ → 1, −1.
    #[test]
    fn optimal_value_is_the_discounted_plan_return() {
        let p = planner(1, 3);
        let s = p.task.starts(100).unwrap()[0].0;
        let v = p.optimal_value(&s, 0.99).unwrap();
        let by_hand = -1.5 - 0.99 * 1.0 - 0.9801 * 0.5 + 0.970299 * 2.0;
        assert!((v - by_hand).abs() < 1e-9, "{v} vs {by_hand}");
        assert!((p.optimal_value(&s, 1.0 - 1e-9).unwrap() - -1.0).abs() < 1e-6);
    }

    /// The policy replays its plan by step index, replans when the observation leaves the plan
    /// (here: one step of a different action put in by hand), and drops its plan on `reset`.
    #[test]
    fn the_planner_policy_follows_replans_and_resets() {
        let p = planner(2, 6);
        let mut env = PickPlace::new(p.task, RewardKind::Shaped, Encoding::Raw);
        let start = env.reset(Some(7));
        let plan = p.plan(&start, Objective::Steps).unwrap();
        let mut policy = PlannerPolicy::new(p.clone(), Objective::Steps);
        policy.reset(&env, &start);
        for (t, s) in plan.states[..plan.steps()].iter().enumerate() {
            assert_eq!(policy.act(&env, s, t as u32), plan.actions[t].index());
        }
        // Off the plan at step 1 (a move the plan does not make first): it plans from the
        // state it sees.
        let off = (1..=6u8)
            .map(Action::MoveTo)
            .find(|&a| a != Action::MoveTo(start.arm_pos) && a != plan.actions[0])
            .unwrap();
        let detour = transition(&start, off);
        assert_ne!(detour, plan.states[1]);
        let replanned = p.plan(&detour, Objective::Steps).unwrap();
        assert_eq!(policy.act(&env, &detour, 1), replanned.actions[0].index());
        assert_eq!(
            policy.act(&env, &replanned.states[1], 2),
            replanned.actions[1].index()
        );
        // A new episode drops the plan; from the same start at step 0 it plans the same again.
        policy.reset(&env, &start);
        assert!(policy.plan.is_none());
        assert_eq!(policy.act(&env, &start, 0), plan.actions[0].index());
    }
}
