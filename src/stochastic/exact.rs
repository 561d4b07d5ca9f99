//! stochastic › exact: any policy of a fully observed noisy task evaluated exactly over the
//! states reachable from its starts — its probability of success within the step limit T, its
//! expected steps E[min(τ, T)] and its expected (discounted) return, with no sampling — and the
//! optima an agent's gap to the task optimum splits by: the task optimum over an action set
//! (an agent's mask), and the optimal policy of an agent's own objective (its reward, its
//! discount, stationary or time-indexed) over that set.
//!
//! The split, for an agent: the **mask gap** is what restricting the task optimum to the
//! agent's action set costs (the optimum may wait for a push, an action that changes nothing,
//! which a mask forbids); the **objective gap** is what the agent's own objective costs when
//! optimised exactly (a discount, a shaped reward, a bootstrap past T ask for other things than
//! the most success in fewest steps); the **learning gap** is the rest: what the agent misses of
//! its own objective's optimum.

use rustc_hash::FxHashMap as HashMap;

use serde::{Deserialize, Serialize};

use super::solver::{Graph, SolveError, StateValue, StochasticSolver, TIE, check_discount};
use crate::env::RewardKind;
use crate::env::pick_place::{Action, MAX_OBJECTS, State, is_valid};

/// Which actions a policy may take in a state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionSet {
    /// Every action, those that change nothing included (the task optimum's).
    #[default]
    All,
    /// The actions that change the state (`pick_place::is_valid`): a masking agent's.
    Valid,
    /// Those and one no-op, the move to the arm's own location: a masking agent that may wait.
    ValidAndWait,
}

impl ActionSet {
    /// The actions an agent of `view` may take: all without masking, the valid ones with it,
    /// and the wait too when its mask keeps one.
    pub fn of_view(view: crate::env::policy::AgentView) -> ActionSet {
        match (view.mask_invalid, view.keep_wait) {
            (false, _) => ActionSet::All,
            (true, false) => ActionSet::Valid,
            (true, true) => ActionSet::ValidAndWait,
        }
    }

    /// Whether a policy of this set may take `a` in `s`.
    pub fn allows(self, s: &State, a: Action) -> bool {
        match self {
            ActionSet::All => true,
            ActionSet::Valid => is_valid(s, a),
            ActionSet::ValidAndWait => is_valid(s, a) || a == Action::MoveTo(s.arm_pos),
        }
    }
}

/// What an agent's training asks for: the optimum of this objective is the policy a perfect
/// learner of its config would reach.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Objective {
    /// The reward it is trained on.
    pub reward: RewardKind,
    /// Its discount γ.
    pub discount: f64,
    /// The actions it may take.
    pub actions: ActionSet,
    /// Time-aware (the steps left in its observation, no bootstrap past T: the finite-horizon
    /// optimum, time-indexed) or not (it bootstraps at T: the stationary infinite-horizon
    /// optimum).
    pub time_aware: bool,
}

/// The exact figures of a policy from one start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PolicyFigures {
    /// Probability of solving the task within the step limit T.
    pub success_probability: f64,
    /// E[min(τ, T)]: a failure counts T.
    pub expected_steps: f64,
    /// Expected undiscounted return (the solver's reward) until solved or T.
    pub expected_return: f64,
    /// Expected return discounted by the γ asked for (the same when none was).
    pub expected_discounted_return: f64,
}

impl From<StateValue> for PolicyFigures {
    fn from(v: StateValue) -> PolicyFigures {
        PolicyFigures {
            success_probability: v.success_probability,
            expected_steps: v.expected_steps,
            expected_return: v.expected_return,
            expected_discounted_return: v.expected_return,
        }
    }
}

/// `starts` grouped by their targets (one reachable graph each), with each start's position.
fn groups(starts: &[State]) -> Vec<(Vec<State>, Vec<usize>)> {
    let mut out: Vec<(Vec<State>, Vec<usize>)> = Vec::new();
    let mut of: HashMap<[u8; MAX_OBJECTS], usize> = HashMap::default();
    for (k, s) in starts.iter().enumerate() {
        let g = *of.entry(s.target_pos).or_insert_with(|| {
            out.push((Vec::new(), Vec::new()));
            out.len() - 1
        });
        out[g].0.push(*s);
        out[g].1.push(k);
    }
    out
}

/// The flags of `set` per state and action of `g` (`states × actions`).
fn allowed(g: &Graph, actions: usize, set: ActionSet) -> Vec<bool> {
    let mut flags = Vec::with_capacity(g.states.len() * actions);
    for s in &g.states {
        flags.extend((0..actions).map(|a| set.allows(s, Action::from_index(a))));
    }
    flags
}

impl StochasticSolver {
    /// The graphs of `starts` (one per target tuple, sizes checked first), each with its
    /// starts' positions in `starts`, handed to `each`.
    fn per_group<T: Default + Clone>(
        &self,
        starts: &[State],
        horizon: u32,
        mut each: impl FnMut(&StochasticSolver, Graph, &[State]) -> Result<Vec<T>, SolveError>,
    ) -> Result<Vec<T>, SolveError> {
        for s in starts {
            self.check_start(s)?;
        }
        self.check_size(horizon)?;
        let mut out = vec![T::default(); starts.len()];
        for (roots, at) in groups(starts) {
            let graph = self.graph(&roots);
            for (k, value) in at.into_iter().zip(each(self, graph, &roots)?) {
                out[k] = value;
            }
        }
        Ok(out)
    }

    /// The exact figures of `policy` (`state, step t from 0 → action index`) from each of
    /// `starts`, within `horizon` steps, its return discounted by `gamma` (`None`: not
    /// discounted). The policy is asked once for each reachable state and step.
    pub fn evaluate_policy(
        &self,
        starts: &[State],
        horizon: u32,
        gamma: Option<f64>,
        policy: &mut dyn FnMut(&State, u32) -> usize,
    ) -> Result<Vec<PolicyFigures>, SolveError> {
        if let Some(g) = gamma {
            check_discount(g)?;
        }
        let actions = self.task.num_actions();
        self.per_group(starts, horizon, |_, g, roots| {
            let values = backward(&g, horizon, gamma.unwrap_or(1.0), actions, |i, k| {
                let t = horizon - k as u32;
                let a = policy(&g.states[i], t);
                assert!(a < actions, "the policy chose action {a} of {actions}");
                a
            });
            Ok(roots.iter().map(|r| values[g.index[r] as usize]).collect())
        })
    }

    /// The task optimum (most success within `horizon`, then fewest expected steps, then the
    /// largest return) over the actions `set` allows, from each of `starts`.
    pub fn optimum_over(
        &self,
        starts: &[State],
        horizon: u32,
        set: ActionSet,
    ) -> Result<Vec<PolicyFigures>, SolveError> {
        let actions = self.task.num_actions();
        self.per_group(starts, horizon, |solver, g, roots| {
            let flags = (set != ActionSet::All).then(|| allowed(&g, actions, set));
            let solution = solver.finite_horizon(g, horizon, None, flags.as_deref());
            Ok(roots
                .iter()
                .map(|r| solution.value(r).expect("a root is on its table").into())
                .collect())
        })
    }

    /// The optimal policy of `objective` (its reward and discount over its action set; the
    /// stationary infinite-horizon optimum, or with `time_aware` the finite-horizon one over
    /// `horizon` steps), evaluated exactly from each of `starts` for the task's figures within
    /// `horizon`: success, expected steps, and its own reward's return (plain and discounted).
    /// Ties between actions go to the lowest index, as a greedy agent's do.
    pub fn objective_optimum(
        &self,
        starts: &[State],
        horizon: u32,
        objective: &Objective,
    ) -> Result<Vec<PolicyFigures>, SolveError> {
        check_discount(objective.discount)?;
        let solver = StochasticSolver {
            reward: objective.reward,
            ..self.clone()
        };
        let actions = self.task.num_actions();
        let gamma = objective.discount;
        solver.per_group(starts, horizon, |_, g, roots| {
            let flags = allowed(&g, actions, objective.actions);
            let own = objective_policy(&g, horizon, objective, actions, &flags)?;
            let values = backward(&g, horizon, gamma, actions, own);
            Ok(roots.iter().map(|r| values[g.index[r] as usize]).collect())
        })
    }
}

/// The four figures an agent's gap split compares, from one start.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SplitFigures {
    /// The policy evaluated (the agent's greedy one).
    pub policy: PolicyFigures,
    /// The optimal policy of its objective over its action set.
    pub objective_optimum: PolicyFigures,
    /// The task optimum over its action set.
    pub optimum_over_actions: PolicyFigures,
    /// The task optimum over every action.
    pub task_optimum: PolicyFigures,
}

impl StochasticSolver {
    /// What [`StochasticSolver::evaluate_policy`], [`StochasticSolver::objective_optimum`] and
    /// [`StochasticSolver::optimum_over`] (the objective's action set, and every action) give
    /// from each of `starts`, each reachable graph built once for the four (the solver's
    /// reward is the objective's: the task optima break their last ties by its return).
    pub fn split_figures(
        &self,
        starts: &[State],
        horizon: u32,
        objective: &Objective,
        policy: &mut dyn FnMut(&State, u32) -> usize,
    ) -> Result<Vec<SplitFigures>, SolveError> {
        check_discount(objective.discount)?;
        let solver = StochasticSolver {
            reward: objective.reward,
            ..self.clone()
        };
        let actions = self.task.num_actions();
        let gamma = objective.discount;
        solver.per_group(starts, horizon, |solver, g, roots| {
            let at = |values: &[PolicyFigures]| -> Vec<PolicyFigures> {
                roots.iter().map(|r| values[g.index[r] as usize]).collect()
            };
            let agent = at(&backward(&g, horizon, 1.0, actions, |i, k| {
                let a = policy(&g.states[i], horizon - k as u32);
                assert!(a < actions, "the policy chose action {a} of {actions}");
                a
            }));
            let flags = allowed(&g, actions, objective.actions);
            let own = objective_policy(&g, horizon, objective, actions, &flags)?;
            let own = at(&backward(&g, horizon, gamma, actions, own));
            let lexicographic = |flags: Option<&[bool]>| {
                let (_, values) = solver.lexicographic(&g, horizon, flags);
                at(&values
                    .into_iter()
                    .map(PolicyFigures::from)
                    .collect::<Vec<_>>())
            };
            let over_all = lexicographic(None);
            let over_set = if objective.actions == ActionSet::All {
                over_all.clone()
            } else {
                lexicographic(Some(&flags))
            };
            Ok((0..roots.len())
                .map(|k| SplitFigures {
                    policy: agent[k],
                    objective_optimum: own[k],
                    optimum_over_actions: over_set[k],
                    task_optimum: over_all[k],
                })
                .collect())
        })
    }
}

/// The optimal policy of `objective` on `g` as `(state index, steps left) → action`.
fn objective_policy(
    g: &Graph,
    horizon: u32,
    objective: &Objective,
    actions: usize,
    flags: &[bool],
) -> Result<impl Fn(usize, usize) -> usize, SolveError> {
    let tables: Vec<Vec<u8>> = if objective.time_aware {
        time_indexed_optimum(g, horizon, objective.discount, actions, flags)
    } else {
        vec![stationary_optimum(g, objective.discount, actions, flags)?]
    };
    let time_aware = objective.time_aware;
    Ok(move |i: usize, k: usize| {
        let table = if time_aware {
            &tables[k - 1]
        } else {
            &tables[0]
        };
        table[i] as usize
    })
}

/// Backward induction of a given policy (`choose(state index, steps left k) → action`) over
/// `horizon` steps: the figures of every state with the whole horizon ahead, the return also
/// discounted by `gamma`.
fn backward(
    g: &Graph,
    horizon: u32,
    gamma: f64,
    actions: usize,
    mut choose: impl FnMut(usize, usize) -> usize,
) -> Vec<PolicyFigures> {
    let n = g.states.len();
    let mut prev: Vec<PolicyFigures> = (0..n)
        .map(|i| PolicyFigures {
            success_probability: if g.done[i] { 1.0 } else { 0.0 },
            ..PolicyFigures::default()
        })
        .collect();
    let mut cur = prev.clone();
    for k in 1..=horizon as usize {
        for (i, slot) in cur.iter_mut().enumerate() {
            if g.done[i] {
                continue;
            }
            let a = choose(i, k);
            let mut v = PolicyFigures {
                expected_steps: 1.0,
                ..PolicyFigures::default()
            };
            for e in g.edges(i, a, actions) {
                let (p, next) = (g.prob[e], &prev[g.next[e] as usize]);
                v.success_probability += p * next.success_probability;
                v.expected_steps += p * next.expected_steps;
                v.expected_return += p * (g.reward[e] + next.expected_return);
                v.expected_discounted_return +=
                    p * (g.reward[e] + gamma * next.expected_discounted_return);
            }
            *slot = v;
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev
}

/// Q(i, a) = Σ p · (r + γ · V(next)), a solved next state worth 0.
fn q_value(g: &Graph, i: usize, a: usize, actions: usize, gamma: f64, v: &[f64]) -> f64 {
    g.edges(i, a, actions)
        .map(|e| {
            let j = g.next[e] as usize;
            let future = if g.done[j] { 0.0 } else { gamma * v[j] };
            g.prob[e] * (g.reward[e] + future)
        })
        .sum()
}

/// The allowed action of largest Q (the lowest index within [`TIE`]); every action when the
/// state allows none.
fn argmax(q: impl Fn(usize) -> f64, actions: usize, flags: &[bool]) -> usize {
    let any = flags.iter().any(|&f| f);
    let mut best: Option<(usize, f64)> = None;
    for a in (0..actions).filter(|&a| !any || flags[a]) {
        let value = q(a);
        if best.is_none_or(|(_, b)| value > b + TIE) {
            best = Some((a, value));
        }
    }
    best.expect("an action").0
}

/// The stationary γ-optimal policy over the allowed actions: Gauss–Seidel value iteration to a
/// change below [`TIE`], then the greedy action of every state.
fn stationary_optimum(
    g: &Graph,
    gamma: f64,
    actions: usize,
    flags: &[bool],
) -> Result<Vec<u8>, SolveError> {
    const MAX_SWEEPS: usize = 100_000;
    let n = g.states.len();
    let mut v = vec![0.0f64; n];
    let mut change = f64::INFINITY;
    let row = |i: usize| &flags[i * actions..(i + 1) * actions];
    for _ in 0..MAX_SWEEPS {
        change = 0.0;
        for i in (0..n).rev() {
            if g.done[i] {
                continue;
            }
            let a = argmax(|a| q_value(g, i, a, actions, gamma, &v), actions, row(i));
            let best = q_value(g, i, a, actions, gamma, &v);
            change = change.max((best - v[i]).abs());
            v[i] = best;
        }
        if change < TIE {
            let policy = (0..n)
                .map(|i| argmax(|a| q_value(g, i, a, actions, gamma, &v), actions, row(i)) as u8)
                .collect();
            return Ok(policy);
        }
    }
    Err(SolveError::NotConverged {
        sweeps: MAX_SWEEPS,
        change,
    })
}

/// The finite-horizon γ-optimal policy over the allowed actions: `policy[k − 1][i]` with k
/// steps left.
fn time_indexed_optimum(
    g: &Graph,
    horizon: u32,
    gamma: f64,
    actions: usize,
    flags: &[bool],
) -> Vec<Vec<u8>> {
    let n = g.states.len();
    let mut v = vec![0.0f64; n];
    let mut next_v = v.clone();
    let mut policy = Vec::with_capacity(horizon as usize);
    for _ in 1..=horizon {
        let mut choice = vec![0u8; n];
        for i in 0..n {
            if g.done[i] {
                continue;
            }
            let row = &flags[i * actions..(i + 1) * actions];
            let a = argmax(|a| q_value(g, i, a, actions, gamma, &v), actions, row);
            choice[i] = a as u8;
            next_v[i] = q_value(g, i, a, actions, gamma, &v);
        }
        std::mem::swap(&mut v, &mut next_v);
        policy.push(choice);
    }
    policy
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::noise::tests::st;
    use crate::stochastic::testing::{close, solver};

    /// By hand on (1,3) with the arm empty on 1 and the object on 2: pick (nothing under the
    /// arm), place (nothing held) and the move to 1 (the arm's own location) change nothing,
    /// so the valid actions are the moves to 2 and 3; the wait adds the move to 1.
    #[test]
    fn action_sets_allow_what_they_say() {
        let s = st(crate::env::Task::new(1, 3).unwrap(), &[1, 0, 2, 3]);
        let actions = [
            Action::Pick,
            Action::Place,
            Action::MoveTo(1),
            Action::MoveTo(2),
            Action::MoveTo(3),
        ];
        let allowed = |set: ActionSet| actions.map(|a| set.allows(&s, a));
        assert_eq!(allowed(ActionSet::All), [true; 5]);
        assert_eq!(allowed(ActionSet::Valid), [false, false, false, true, true]);
        assert_eq!(
            allowed(ActionSet::ValidAndWait),
            [false, false, true, true, true]
        );
    }

    /// A shaped-reward solver asked for a sparse objective, stationary or time-indexed: on
    /// (1,3) without noise from arm 1, object 2, target 3, the only shortest plan (move to 2,
    /// pick, move to 3, place) is every optimum here, and its returns are the objective's by
    /// hand — sparse: three steps of
    /// −0.01 then +2, 1.97; discounted by 0.9, −0.01 + 0.9(−0.01 + 0.9(−0.01 + 0.9 · 2)) =
    /// 1.4309 — not the shaped −1.5 − 1 − 0.5 + 2 = −1.
    #[test]
    fn the_objectives_optimum_is_scored_with_the_objectives_reward() {
        let s = solver(1, 3, "none");
        let start = [st(s.task, &[1, 0, 2, 3])];
        for time_aware in [false, true] {
            let sparse = Objective {
                reward: RewardKind::Sparse,
                discount: 0.9,
                actions: ActionSet::Valid,
                time_aware,
            };
            let f = s.objective_optimum(&start, 10, &sparse).unwrap()[0];
            close(f.success_probability, 1.0, "success");
            close(f.expected_steps, 4.0, "steps");
            close(f.expected_return, 1.97, "sparse return");
            close(f.expected_discounted_return, 1.4309, "discounted");
        }
    }

    /// The split's four figures by hand on the start above, T = 10, the sparse objective over
    /// the valid actions: an agent that always waits (a move to the arm's own location, −0.02
    /// each) never succeeds, 10 steps, return −0.2; the objective's optimum, the optimum over
    /// the valid actions and the task optimum are the 4-step plan, sparse return 1.97.
    #[test]
    fn split_figures_by_hand() {
        let s = solver(1, 3, "none");
        let start = [st(s.task, &[1, 0, 2, 3])];
        let sparse = Objective {
            reward: RewardKind::Sparse,
            discount: 0.9,
            actions: ActionSet::Valid,
            time_aware: false,
        };
        let mut wait = |state: &State, _t: u32| Action::MoveTo(state.arm_pos).index();
        let split = s.split_figures(&start, 10, &sparse, &mut wait).unwrap();
        assert_eq!(split.len(), 1);
        let f = split[0];
        close(f.policy.success_probability, 0.0, "agent success");
        close(f.policy.expected_steps, 10.0, "agent steps");
        close(f.policy.expected_return, -0.2, "agent return");
        for (what, o) in [
            ("objective optimum", f.objective_optimum),
            ("optimum over the valid actions", f.optimum_over_actions),
            ("task optimum", f.task_optimum),
        ] {
            close(o.success_probability, 1.0, what);
            close(o.expected_steps, 4.0, what);
            close(o.expected_return, 1.97, what);
        }
    }

    /// The mask gap by hand on (1,2) under push 0.5, T = 4, from the arm empty on the object
    /// (location 1, target 2). Over every action the optimum waits once (a push puts the object
    /// on its target with ½; the arm does not block it), then picks, moves and places: success
    /// 1, ½ · 1 + ½ · 4 = 2.5 steps, shaped return ½ · 2 + ½ · (−2.01 − 1 − 0.5 + 2) = 0.245.
    /// Over the valid actions it cannot wait (waiting by a move to 2 leaves 3 steps for a
    /// 4-step plan, success below 1), so it picks at once: 3 steps, return −1 − 0.5 + 2 = 0.5.
    /// The agent follows that plan by the clock (pick, move to 2, place, then wait), so it has
    /// its figures.
    #[test]
    fn the_mask_gap_by_hand() {
        let s = solver(1, 2, "push=0.5");
        let start = [st(s.task, &[1, 0, 1, 2])];
        let shaped = Objective {
            reward: RewardKind::Shaped,
            discount: 0.9,
            actions: ActionSet::Valid,
            time_aware: false,
        };
        let mut by_clock = |state: &State, t: u32| {
            match t {
                0 => Action::Pick,
                1 => Action::MoveTo(2),
                2 => Action::Place,
                _ => Action::MoveTo(state.arm_pos),
            }
            .index()
        };
        let f = s.split_figures(&start, 4, &shaped, &mut by_clock).unwrap()[0];
        for (what, o, steps, ret) in [
            ("agent", f.policy, 3.0, 0.5),
            (
                "optimum over the valid actions",
                f.optimum_over_actions,
                3.0,
                0.5,
            ),
            ("task optimum", f.task_optimum, 2.5, 0.245),
        ] {
            close(o.success_probability, 1.0, what);
            close(o.expected_steps, steps, what);
            close(o.expected_return, ret, what);
        }
        let masked = s.optimum_over(&start, 4, ActionSet::Valid).unwrap()[0];
        close(masked.expected_steps, 3.0, "optimum_over the valid actions");
    }

    /// The same start for a time-aware agent of the sparse reward (−0.01 a step, −0.02 for a
    /// wait, +2 on success) at γ 0.99, by hand. Picking at once is worth −0.01 + 0.99(−0.01 +
    /// 0.99 · 2) = 1.9403 (return 1.98, 3 steps). Over every action, waiting first is worth
    /// ½ · 2 + ½(−0.02 + 0.99 · 1.9403) = 1.9504485, more: 2.5 steps. Over the valid actions
    /// the wait's stand-in, a move to 2, leaves a 4-step plan for 3 steps and is worth less
    /// (1.854505, pushes only: with 1 step left from arm 2 a move to 1 is worth ½ · 2 + ½ ·
    /// (−0.01) = 0.995, with 2 from arm 1 1.487525, with 3 from arm 2 1.731325), so it picks.
    #[test]
    fn a_time_aware_objective_keeps_its_mask() {
        let s = solver(1, 2, "push=0.5");
        let start = [st(s.task, &[1, 0, 1, 2])];
        let objective = |actions| Objective {
            reward: RewardKind::Sparse,
            discount: 0.99,
            actions,
            time_aware: true,
        };
        let valid = s
            .objective_optimum(&start, 4, &objective(ActionSet::Valid))
            .unwrap()[0];
        close(valid.success_probability, 1.0, "valid success");
        close(valid.expected_steps, 3.0, "valid steps");
        close(valid.expected_return, 1.98, "valid return");
        close(valid.expected_discounted_return, 1.9403, "valid discounted");
        let all = s
            .objective_optimum(&start, 4, &objective(ActionSet::All))
            .unwrap()[0];
        close(all.success_probability, 1.0, "all success");
        close(all.expected_steps, 2.5, "all steps");
        close(all.expected_discounted_return, 1.9504485, "all discounted");
    }

    /// By hand: values within [`TIE`] of the best are ties, which go to the lowest index —
    /// exactly TIE above is still a tie, twice TIE is not; masked actions are skipped, and a
    /// state allowing none allows every action.
    #[test]
    fn argmax_breaks_ties_to_the_lowest_index() {
        let all = [true, true];
        assert_eq!(argmax(|a| [0.0, TIE][a], 2, &all), 0);
        assert_eq!(argmax(|a| [0.0, 2.0 * TIE][a], 2, &all), 1);
        assert_eq!(argmax(|a| [1.0, 1.0][a], 2, &all), 0);
        assert_eq!(argmax(|a| [1.0, 0.0][a], 2, &[false, true]), 1);
        assert_eq!(argmax(|a| [0.0, 1.0][a], 2, &[false, false]), 1);
    }

    /// The task optimum over every action is the solver's own, and the solver's table,
    /// evaluated as a policy, has the figures the solve reports (mixed noise on (2,6), a few
    /// starts of different targets).
    #[test]
    fn the_optimum_and_its_table_evaluate_to_the_solvers_figures() {
        let s = solver(2, 6, "grasp=0.1,slip=0.05,move=0.1,push=0.05");
        let starts: Vec<State> = [[1, 0, 2, 3, 3, 2], [6, 0, 1, 4, 2, 5], [3, 0, 5, 6, 1, 4]]
            .iter()
            .map(|v| st(s.task, v))
            .collect();
        let over_all = s.optimum_over(&starts, 30, ActionSet::All).unwrap();
        let tables = s.tables(&starts, 30, None).unwrap();
        let mut table_policy = |state: &State, t: u32| {
            tables
                .get(state)
                .and_then(|sol| sol.action(state, t))
                .map_or(0, |a| a.index())
        };
        let evaluated = s
            .evaluate_policy(&starts, 30, None, &mut table_policy)
            .unwrap();
        for (k, start) in starts.iter().enumerate() {
            let v = tables.get(start).unwrap().value(start).unwrap();
            for f in [over_all[k], evaluated[k]] {
                close(f.success_probability, v.success_probability, "success");
                close(f.expected_steps, v.expected_steps, "steps");
                close(f.expected_return, v.expected_return, "return");
            }
        }
    }

    /// The measurement of `risky-2obj` (slip 0.8 when leaving location 1 of (2,4)),
    /// from the swap start 4,0,2,3,3,2 with T = 40 and the mask: the γ-optimal policy of the
    /// preset's shaped reward succeeds with probability 0.891 in 22.05 expected steps at
    /// γ = 0.8 — what the agents learned (89.25 %, 22.04) — and is the task optimum (100 %,
    /// 12.00) at γ = 0.9, as every masked task optimum from that start is.
    #[test]
    fn the_discount_is_what_risky_2obj_asks_the_wrong_thing_of() {
        let s = solver(2, 4, "slip_at=0.8:0:0:0");
        let swap = [st(s.task, &[4, 0, 2, 3, 3, 2])];
        let objective = |discount| Objective {
            reward: RewardKind::Shaped,
            discount,
            actions: ActionSet::Valid,
            time_aware: false,
        };
        let at = |g: f64| s.objective_optimum(&swap, 40, &objective(g)).unwrap()[0];
        let low = at(0.8);
        assert!((low.success_probability - 0.891).abs() < 5e-4, "{low:?}");
        assert!((low.expected_steps - 22.05).abs() < 5e-3, "{low:?}");
        let high = at(0.9);
        close(high.success_probability, 1.0, "γ 0.9 success");
        close(high.expected_steps, 12.0, "γ 0.9 steps");
        let masked = s.optimum_over(&swap, 40, ActionSet::Valid).unwrap()[0];
        close(masked.success_probability, 1.0, "masked optimum");
        close(masked.expected_steps, 12.0, "masked optimum steps");
    }
}
