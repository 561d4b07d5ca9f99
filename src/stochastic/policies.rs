//! stochastic › policies: the three planning policies that act under noise — open-loop,
//! replan (FF-Replan) and the optimal policy of the value-iteration tables — and
//! [`PlanningPolicy`], any of them by [`PolicyKind`].

use std::time::{Duration, Instant};

use crate::env::pick_place::{Action, MAX_OBJECTS, State, Task};
use crate::env::policy::Policy;
use crate::env::{PickPlace, RewardKind};
use crate::plan::{Objective, Plan, Planner};

use super::solver::{Solution, SolveError, StochasticSolver, Tables};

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
    use crate::env::Noise;
    use crate::env::noise::tests::st;
    use crate::env::{Encoding, Env, PickPlace};
    use crate::stochastic::testing::act;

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

    /// By hand: from a solved state ((1,3), the object on its target 3) the plan has no step,
    /// so the replanner waits — the move to the arm's own location — rather than read past
    /// the plan's end; it plans again each time, and no search failed.
    #[test]
    fn a_used_up_plan_makes_the_replanner_wait() {
        let task = Task::new(1, 3).unwrap();
        let solved = st(task, &[1, 0, 3, 3]);
        let mut replan = Replan::new(task, RewardKind::Shaped);
        for k in 1..=2 {
            assert_eq!(replan.next_action(&solved), Action::MoveTo(1));
            assert_eq!((replan.stats.searches, replan.stats.failures), (k, 0));
        }
    }

    /// Two (1,3) starts with different targets (3 and 2), so two tables.
    fn two_tables() -> (StochasticSolver, [State; 2], PickPlace) {
        let task = Task::new(1, 3).unwrap();
        let noise: Noise = "grasp=0.5".parse().unwrap();
        let solver = StochasticSolver::new(task, noise, RewardKind::Shaped).unwrap();
        let starts = [st(task, &[1, 0, 2, 3]), st(task, &[1, 0, 3, 2])];
        (
            solver,
            starts,
            PickPlace::new(task, RewardKind::Shaped, Encoding::Raw),
        )
    }

    /// Tables solved elsewhere for its own step limit serve its episodes (a reset of their
    /// starts reuses them and solves nothing); tables of another limit are dropped.
    #[test]
    fn adopted_tables_of_its_limit_serve_and_others_are_dropped() {
        let (solver, starts, env) = two_tables();
        let mut policy = OptimalPolicy::new(solver.clone(), 10).unwrap();
        assert_eq!(policy.horizon(), 10);
        policy.adopt(solver.tables(&starts, 11, None).unwrap());
        assert!(policy.tables().is_empty());
        policy.adopt(solver.tables(&starts, 10, None).unwrap());
        assert_eq!(policy.tables().len(), 2);
        for s in &starts {
            policy.reset(&env, s);
        }
        assert_eq!((policy.stats.solves, policy.stats.reused), (0, 2));
    }

    /// The cache's cap is inclusive: set to exactly the two tables' entries (each solved the
    /// way a reset solves it) it keeps both; one entry fewer, the second table empties it.
    #[test]
    fn the_cache_keeps_tables_up_to_its_cap_inclusive() {
        let (solver, starts, env) = two_tables();
        let entries: usize = starts
            .iter()
            .map(|s| solver.solve(s, 10).unwrap().policy_entries())
            .sum();
        for (cap, evictions, kept) in [(entries, 0, 2), (entries - 1, 1, 1)] {
            let mut policy = OptimalPolicy::new(solver.clone(), 10).unwrap();
            policy.max_cached_entries = cap;
            for s in &starts {
                policy.reset(&env, s);
            }
            assert_eq!(policy.stats.evictions, evictions, "cap {cap}");
            assert_eq!(policy.tables().len(), kept, "cap {cap}");
        }
    }

    /// A refused solve (an unreachable goal: two objects, one target) is counted each time and
    /// its error kept; the episode has no table and falls back to replanning, which cannot
    /// plan it either and waits.
    #[test]
    fn refused_solves_are_counted() {
        let task = Task::new(2, 6).unwrap();
        let s = task.state_from_slice(&[1, 0, 2, 3, 4, 4]).unwrap();
        let solver = StochasticSolver::new(task, Noise::default(), RewardKind::Shaped).unwrap();
        let mut policy = OptimalPolicy::new(solver, 20).unwrap();
        let env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        for k in 1..=2 {
            policy.reset(&env, &s);
            assert_eq!((policy.stats.solves, policy.stats.failed_solves), (k, k));
            assert!(policy.last_error.is_some() && policy.solution().is_none());
        }
        assert_eq!(act(&mut policy, &env, &s, 0), Action::MoveTo(1));
    }

    /// The names `--policy` takes, as the CLI documents them, read back to their kinds; any
    /// other name is refused, listing them.
    #[test]
    fn policy_kinds_parse_from_their_names() {
        let names = PolicyKind::ALL.map(PolicyKind::name);
        assert_eq!(names, ["open-loop", "replan", "optimal"]);
        for kind in PolicyKind::ALL {
            assert_eq!(kind.name().parse::<PolicyKind>(), Ok(kind));
        }
        let err = "greedy".parse::<PolicyKind>().unwrap_err();
        assert_eq!(
            err,
            "unknown policy \"greedy\": expected \"open-loop\", \"replan\" or \"optimal\""
        );
    }

    /// A goal no plan reaches (two objects, one target): each search fails and is counted, and
    /// the replanner waits (the move to the arm's own location) rather than act on no plan.
    #[test]
    fn failed_searches_are_counted_and_the_replanner_waits() {
        let task = Task::new(2, 6).unwrap();
        let s = task.state_from_slice(&[1, 0, 2, 3, 4, 4]).unwrap();
        let mut replan = Replan::new(task, RewardKind::Shaped);
        for k in 1..=2 {
            assert_eq!(replan.next_action(&s), Action::MoveTo(1));
            assert_eq!((replan.stats.searches, replan.stats.failures), (k, k));
        }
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
