//! plan: the exact optimal planner, beside the learner between env and train/eval. Every
//! PickPlace task is a finite deterministic MDP, so from any state A* finds a shortest plan or
//! a best-return plan exactly, searching from that state only. Also: the optimal discounted
//! value V*(s) (value iteration over the states reachable from s), the planner as a [`Policy`],
//! and bounds on the best achievable value of a training stop criterion.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap, VecDeque};

use serde::{Deserialize, Serialize};

use crate::config::{Criterion, Statistic, TrainConfig};
use crate::env::pick_place::{
    self, Action, State, Task, is_done, transition, valid_pick, valid_place,
};
use crate::env::{PickPlace, RewardKind};
use crate::policy::Policy;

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
    /// A planner with a bound of 5 million states per search (about 200 MB).
    pub fn new(task: Task, reward: RewardKind) -> Planner {
        Planner {
            task,
            reward,
            max_states: 5_000_000,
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

    /// An optimal plan from `start` (ties broken deterministically: lower f, then lower h, then
    /// earlier discovery). A start that is already solved gets the empty plan.
    pub fn plan(&self, start: &State, objective: Objective) -> Result<Plan, PlanError> {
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
        unreachable!("with M ≥ N + 1 every PickPlace goal is reachable")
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

/// The planner as a policy: it follows an optimal plan from the state it is asked about, and
/// plans anew whenever the state is not the one its plan expected.
pub struct PlannerPolicy {
    planner: Planner,
    objective: Objective,
    plan: Option<Plan>,
    position: usize,
}

impl PlannerPolicy {
    /// Plans with `planner` for `objective`.
    pub fn new(planner: Planner, objective: Objective) -> Self {
        PlannerPolicy {
            planner,
            objective,
            plan: None,
            position: 0,
        }
    }
}

impl Policy<PickPlace> for PlannerPolicy {
    fn act(&mut self, _env: &PickPlace, state: &State) -> usize {
        let on_plan = self
            .plan
            .as_ref()
            .is_some_and(|p| self.position < p.steps() && p.states[self.position] == *state);
        if !on_plan {
            // A search that exceeds the memory bound falls back to staying put (a move to the
            // arm's own location), which the evaluation counts as a failure.
            self.plan = self.planner.plan(state, self.objective).ok();
            self.position = 0;
        }
        match &self.plan {
            Some(p) if self.position < p.steps() => {
                self.position += 1;
                p.actions[self.position - 1].index()
            }
            _ => Action::MoveTo(state.arm_pos).index(),
        }
    }
}

/// The best value a stop criterion could reach, for the unreachable-goal warning.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StopBound {
    /// The criterion.
    pub criterion: Criterion,
    /// The best achievable value (or an upper bound on it).
    pub best: f64,
    /// `best` is exactly achievable, not only an upper bound.
    pub exact: bool,
    /// Where it comes from.
    pub basis: String,
}

/// The best return an episode from `start` can have within `max_steps` steps: the best-return
/// plan's return if it fits (exact when that beats every truncated episode), else the bound on
/// a truncated episode, `max_steps` × the largest non-final reward.
fn best_episode_return(
    planner: &Planner,
    start: &State,
    max_steps: u32,
) -> Result<(f64, bool), PlanError> {
    let truncated = max_steps as f64 * max_non_final_reward(planner.reward);
    let plan = planner.plan(start, Objective::Return)?;
    let fits = plan.steps() <= max_steps as usize;
    let best = plan.total_return();
    // No successful episode beats the best-return plan, however long, and no truncated one
    // beats `truncated`: the larger of the two is an upper bound, exact when the plan fits
    // and beats every truncated episode.
    Ok((best.max(truncated), fits && best >= truncated))
}

/// For stop criteria that compare a return (average reward, episode reward, evaluation
/// statistic): the best value training could ever reach. Exact on tasks whose starts can be
/// enumerated (and for the evaluation statistic, whose starts are the evaluator's seeds);
/// otherwise an upper bound from the fewest steps any start needs (4 per object: the arm never
/// starts on an object). `None` for other criteria.
pub fn stop_bound(config: &TrainConfig) -> Result<Option<StopBound>, crate::error::ConfigError> {
    let criterion = config.training.stop_training_criteria;
    if config.env.kind != crate::config::EnvKind::PickPlace {
        return Ok(None);
    }
    let task = config.task()?;
    let planner = Planner::new(task, config.env.reward);
    let max_steps = config.training.max_steps_per_episode;
    let general = 2.0 + max_non_final_reward(config.env.reward) * (4 * task.objects() - 1) as f64;
    let bound = match criterion {
        Criterion::AverageReward | Criterion::EpisodeReward => match task.starts(20_000) {
            Some(starts) => {
                let mut best = f64::NEG_INFINITY;
                let mut exact = true;
                for (s, _) in &starts {
                    match best_episode_return(&planner, s, max_steps) {
                        Ok((r, e)) => {
                            best = best.max(r);
                            exact &= e;
                        }
                        Err(_) => return Ok(Some(general_bound(criterion, general))),
                    }
                }
                StopBound {
                    criterion,
                    best,
                    exact,
                    basis: format!(
                        "the best-return plan of every one of the {} possible starts",
                        starts.len()
                    ),
                }
            }
            None => general_bound(criterion, general),
        },
        Criterion::EvaluationStatistic => {
            let Some(ev) = &config.evaluator else {
                return Ok(None);
            };
            let env = PickPlace::new(task, config.env.reward, config.env.encoding);
            let mut returns = Vec::new();
            let mut exact = true;
            for seed in ev.seeds() {
                let mut e = env.clone();
                let start = crate::env::Env::reset(&mut e, Some(seed));
                match best_episode_return(&planner, &start, max_steps) {
                    Ok((r, x)) => {
                        returns.push(r);
                        exact &= x;
                    }
                    Err(_) => return Ok(Some(general_bound(criterion, general))),
                }
            }
            let summary = crate::eval::EvalSummary::new(
                returns
                    .iter()
                    .map(|&reward| crate::eval::EpisodeResult {
                        seed: 0,
                        steps: 0,
                        reward,
                        success: true,
                        invalid_actions: 0,
                    })
                    .collect(),
            );
            let stat: Statistic = ev.evaluation_statistic_type;
            StopBound {
                criterion,
                best: summary.statistic(stat),
                exact,
                basis: format!(
                    "the best-return plans of the evaluator's {} starts (seeds {:?}…)",
                    returns.len(),
                    ev.seeds().first().copied().unwrap_or_default()
                ),
            }
        }
        _ => return Ok(None),
    };
    Ok(Some(bound))
}

fn general_bound(criterion: Criterion, best: f64) -> StopBound {
    StopBound {
        criterion,
        best,
        exact: false,
        basis: "every start needs at least 4 steps per object".into(),
    }
}

/// The warning `train` prints when the stop value can never be reached.
pub fn unreachable_warning(config: &TrainConfig, bound: &StopBound) -> Option<String> {
    let value = config.training.stop_training_value;
    (value > bound.best + 1e-9).then(|| {
        format!(
            "stop_training_value {value} ({:?}) can never be reached: the best achievable value is {} {:.4}, from {}; training will run all {} episodes",
            bound.criterion,
            if bound.exact { "exactly" } else { "at most" },
            bound.best,
            bound.basis,
            config.training.max_episodes
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Encoding, Env};

    fn planner(n: usize, m: usize) -> Planner {
        Planner::new(Task::new(n, m).unwrap(), RewardKind::Shaped)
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

    #[test]
    fn the_planner_policy_solves_every_start_optimally() {
        let p = planner(2, 6);
        let mut policy = PlannerPolicy::new(p.clone(), Objective::Steps);
        let mut env = PickPlace::new(p.task, RewardKind::Shaped, Encoding::Raw);
        let s = crate::eval::evaluate(
            &mut env,
            &mut policy,
            &crate::eval::holdout_seeds(None, 300),
            45,
        );
        assert_eq!(s.success_rate, 1.0);
        assert_eq!(s.invalid_action_rate, 0.0);
    }

    #[test]
    fn the_warning_fires_for_the_lessons_presets_only() {
        let lesson = TrainConfig::preset("lesson-1obj-dqn").unwrap();
        let bound = stop_bound(&lesson).unwrap().unwrap();
        assert_eq!(bound.best, -1.0);
        assert!(bound.exact);
        let warning = unreachable_warning(&lesson, &bound).unwrap();
        assert!(
            warning.contains("exactly -1.0000") && warning.contains("all 100 episodes"),
            "{warning}"
        );
        let mut reachable = lesson.clone();
        reachable.training.stop_training_value = -1.0;
        assert_eq!(unreachable_warning(&reachable, &bound), None);
        let mut average = lesson;
        average.training.stop_training_criteria = Criterion::AverageReward;
        let b = stop_bound(&average).unwrap().unwrap();
        assert_eq!(b.best, -1.0);
        average.training.stop_training_criteria = Criterion::EpisodeCount;
        assert_eq!(stop_bound(&average).unwrap(), None);
    }
}
