//! optimum: agents measured against the exact optimum, above `plan`, `stochastic` and `eval` in
//! the flow (env → … → train/eval → optimum → run → …). It runs a policy from a set of starts —
//! sampled by reset seed or every start the reset can draw, weighted by its probability — and
//! compares each episode with the planner's shortest and best-return plans (the optimality gap,
//! the share solved optimally, Episode Q0 against V*); under noise it compares with the exact
//! stochastic optimum instead (its success probability, expected steps and V*,
//! [`evaluate_under_noise`]), and gives the optimal policy's exact figures without sampling
//! ([`exact_figures`]). It also bounds the best value a training stop criterion can reach so
//! that `train` can warn when the stop value is out of reach.
//!
//! One definition of the figures serves every caller: success rate and mean steps (over all
//! episodes, a failure counted at the step limit T) from [`EvalSummary`], and the optimality gap
//! [`optimality_gap`] = mean steps ÷ the optimum's mean steps over the same starts — the
//! shortest plans' without noise, the optimal policy's expected steps E[min(τ, T)] with.

pub mod reference;
pub mod split;

use serde::Serialize;

use crate::config::{Criterion, EnvKind, TrainConfig};
use crate::env::belief::{Belief, BeliefEnv};
use crate::env::{Env, PickPlace, State, Task, noise};
use crate::error::ConfigError;
use crate::eval::{EvalSummary, run_episode_with};
use crate::learner::critic::Critic as QNetwork;
use crate::plan::{Objective, PlanError, Planner, max_non_final_reward};
use crate::policy::{Greedy, Policy};
use crate::seed;
use crate::stochastic::{Solution, SolveError, StateValue, StochasticSolver, Tables};

/// One start of an evaluation against the optimum.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Start {
    /// Its reset seed, or its index in an exhaustive list.
    pub id: u64,
    /// The starting state.
    pub state: State,
    /// Its weight (1 for sampled starts, the reset probability for exhaustive ones).
    pub weight: f64,
}

/// The (true) starts reset seeds `seeds` give, weight 1 each.
pub fn seeded_starts(env: &mut PickPlace, seeds: &[u64]) -> Vec<Start> {
    seeds
        .iter()
        .map(|&id| {
            env.reset(Some(id));
            Start {
                id,
                state: env.true_state(),
                weight: 1.0,
            }
        })
        .collect()
}

/// Every start the reset can draw, weighted by its probability; `None` when there are more
/// than `limit` of them.
pub fn all_starts(task: Task, limit: usize) -> Option<Vec<Start>> {
    let starts = task.starts(limit)?;
    Some(
        starts
            .into_iter()
            .enumerate()
            .map(|(i, (state, weight))| Start {
                id: i as u64,
                state,
                weight,
            })
            .collect(),
    )
}

/// An agent's critic, for comparing its Episode Q0 with the true V*(s0).
#[derive(Clone, Copy, Debug)]
pub struct Critic<'a> {
    /// The Q-network.
    pub net: &'a QNetwork,
    /// How the agent sees states (its Q0 is the max over the actions its mask leaves).
    pub view: crate::policy::AgentView,
    /// The training discount γ that V* is computed under.
    pub discount: f64,
    /// k of its potential-based shaping (`agent.potential_shaping`; 0: none): its Q estimates
    /// the shaped return, Q(s, a) − Φ(s) with Φ(s) = −k × the objects off target.
    pub potential_shaping: f64,
    /// It observes its belief (`env.belief`): Q0 is read on the belief after the first
    /// reading.
    pub belief: bool,
}

impl Critic<'_> {
    /// max over the agent's actions of Q(·) at a start whose first reading is `first`: on the
    /// reading itself, or for a belief agent on its belief after that reading.
    pub fn q0(&self, env: &PickPlace, first: &State) -> f32 {
        let mut greedy = Greedy::with_view(self.net, self.view);
        if !self.belief {
            return greedy.max_q(env, first);
        }
        let mut belief = Belief::new(env.task, env.noise().clone());
        belief.reset(first);
        greedy.max_q(&BeliefEnv::new(env.clone()), &belief.state(first))
    }
}

/// One start of an evaluation against the optimum, as `eval --json --per-start` lists it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StartReport {
    /// Reset seed or exhaustive index.
    pub id: u64,
    /// The lesson's state vector of the start.
    pub state: Vec<i64>,
    /// Its weight.
    pub weight: f64,
    /// Steps the policy took.
    pub steps: u32,
    /// It reached the goal.
    pub success: bool,
    /// Its return.
    pub reward: f64,
    /// Steps of a shortest plan.
    pub optimal_steps: usize,
    /// Return of a best-return plan: `None` when the best-return optimum was not asked for or
    /// its search from this start outgrew its state bound ([`BestReturnSearch`]).
    pub optimal_return: Option<f64>,
    /// The agent's max_a Q(s0, a), when the policy is an agent.
    pub q0: Option<f32>,
    /// The optimal discounted return V*(s0) under the training discount (None if too large).
    pub v_star: Option<f64>,
}

/// How far a policy is from optimal over a set of starts (weighted means throughout).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OptimumSummary {
    /// Mean steps of shortest plans.
    pub optimal_mean_steps: f64,
    /// Mean return of best-return plans: `None` unless every start has one.
    pub optimal_mean_return: Option<f64>,
    /// Starts whose best-return search outgrew its state bound, their best return missing
    /// (`None` when the best-return optimum was not asked for).
    pub optimal_return_missing: Option<usize>,
    /// [`optimality_gap`]: mean steps with failures counted at the step limit ÷ optimal mean
    /// steps, over the same starts (1 = optimal).
    pub optimality_gap: f64,
    /// Share of episodes solved in exactly the optimal number of steps.
    pub optimal_share: f64,
    /// Mean Episode Q0 (agents only).
    pub q0_mean: Option<f64>,
    /// Mean V*(s0) under the training discount.
    pub v_star_mean: Option<f64>,
    /// Mean |Q0 − V*|.
    pub q0_mean_abs_error: Option<f64>,
}

/// What [`evaluate_against_optimum`] measured.
#[derive(Clone, Debug, PartialEq)]
pub struct OptimumEvaluation {
    /// The evaluation figures of the policy's episodes (weighted by the starts' weights).
    pub summary: EvalSummary,
    /// The comparison with the optimum.
    pub optimum: OptimumSummary,
    /// Every start.
    pub starts: Vec<StartReport>,
}

/// The optimality gap: `mean_steps` (over all episodes, a failed one counted at the step limit
/// T) ÷ `optimal_mean_steps` (the shortest plans' mean over the same starts, weighted alike).
/// 1 is optimal; failures raise it. It can fall below 1 only when T is shorter than some
/// start's shortest plan. NaN when the optimal mean is 0 (every start already solved).
pub fn optimality_gap(mean_steps: f64, optimal_mean_steps: f64) -> f64 {
    if optimal_mean_steps > 0.0 {
        mean_steps / optimal_mean_steps
    } else {
        f64::NAN
    }
}

/// Whether an evaluation against the optimum also finds every start's best-return plan, and
/// the most states each of those searches may hold. The optimality gap needs only shortest
/// plans; the best return is a figure beside the mean return, and a start whose search outgrows
/// the bound has it missing (counted) rather than stopping the evaluation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BestReturnSearch {
    /// Not computed.
    Off,
    /// Computed, each start's search holding at most this many states.
    Within(usize),
}

impl BestReturnSearch {
    /// The default: computed within the planner's default bound, 5 M states a start.
    pub const DEFAULT: BestReturnSearch = BestReturnSearch::Within(crate::plan::DEFAULT_MAX_STATES);
}

impl Default for BestReturnSearch {
    fn default() -> Self {
        BestReturnSearch::DEFAULT
    }
}

/// Runs `policy` from each start, at most `max_steps` steps each, and compares with the
/// planner's optimum: shortest plans (`planner`'s search; the optimality gap) and, as
/// `best_return` asks, best-return plans, a start whose search outgrows that bound reported
/// with its best return missing. With a `critic` it also compares the critic's Q0 with V*(s0).
/// Fails only when a shortest-plan search outgrows `planner`'s bound or a goal is unreachable.
pub fn evaluate_against_optimum(
    env: &mut PickPlace,
    policy: &mut impl Policy<PickPlace>,
    starts: &[Start],
    max_steps: u32,
    planner: &Planner,
    best_return: BestReturnSearch,
    critic: Option<Critic<'_>>,
) -> Result<OptimumEvaluation, PlanError> {
    let mut results = Vec::with_capacity(starts.len());
    let mut reports = Vec::with_capacity(starts.len());
    let mut q_policy = critic.map(|c| Greedy::with_view(c.net, c.view));
    let value_planner = Planner {
        max_states: 200_000,
        ..planner.clone()
    };
    let return_planner = match best_return {
        BestReturnSearch::Off => None,
        BestReturnSearch::Within(max_states) => Some(Planner {
            max_states,
            ..planner.clone()
        }),
    };
    let mut missing = 0usize;
    for start in starts {
        let r = run_episode_with(
            env,
            policy,
            start.id,
            |e| {
                e.set_state(start.state).expect("starts are valid states");
                start.state
            },
            max_steps,
            |_| {},
        );
        let shortest = planner.plan(&start.state, Objective::Steps)?;
        let best = match &return_planner {
            None => None,
            Some(p) => match p.plan(&start.state, Objective::Return) {
                Ok(plan) => Some(plan.total_return()),
                Err(PlanError::TooLarge { .. }) => {
                    missing += 1;
                    None
                }
                Err(e) => return Err(e),
            },
        };
        let q0 = q_policy.as_mut().map(|g| g.max_q(env, &start.state));
        let v_star =
            critic.and_then(|c| value_planner.optimal_value(&start.state, c.discount).ok());
        reports.push(StartReport {
            id: start.id,
            state: env.task.state_vec(&start.state),
            weight: start.weight,
            steps: r.steps,
            success: r.success,
            reward: r.reward,
            optimal_steps: shortest.steps(),
            optimal_return: best,
            q0,
            v_star,
        });
        results.push(r);
    }
    let weights: Vec<f64> = starts.iter().map(|s| s.weight).collect();
    let all_some = |f: &dyn Fn(&StartReport) -> Option<f64>| weighted_mean(&reports, &weights, f);
    // Every report has these: no starts at all give 0, as an empty weighted sum does.
    let wmean = |f: &dyn Fn(&StartReport) -> f64| all_some(&|r| Some(f(r))).unwrap_or(0.0);
    let summary = EvalSummary::weighted(results, &weights);
    let optimal_mean_steps = wmean(&|r| r.optimal_steps as f64);
    let optimum = OptimumSummary {
        optimal_mean_steps,
        optimal_mean_return: all_some(&|r| r.optimal_return),
        optimal_return_missing: return_planner.as_ref().map(|_| missing),
        optimality_gap: optimality_gap(summary.mean_steps, optimal_mean_steps),
        optimal_share: wmean(&|r| (r.success && r.steps as usize == r.optimal_steps) as u8 as f64),
        q0_mean: all_some(&|r| r.q0.map(f64::from)),
        v_star_mean: all_some(&|r| r.v_star),
        q0_mean_abs_error: all_some(&|r| Some((r.q0? as f64 - r.v_star?).abs())),
    };
    Ok(OptimumEvaluation {
        summary,
        optimum,
        starts: reports,
    })
}

/// One start of an evaluation under noise, as `eval --json --per-start` lists it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NoisyStartReport {
    /// Reset seed or exhaustive index.
    pub id: u64,
    /// The lesson's state vector of the true start.
    pub state: Vec<i64>,
    /// Its weight.
    pub weight: f64,
    /// Steps the policy took.
    pub steps: u32,
    /// It reached the goal.
    pub success: bool,
    /// Its return.
    pub reward: f64,
    /// The optimal policy's figures from the true start (none without an exact optimum).
    pub optimal: Option<StateValue>,
    /// The agent's max_a Q(o0, a) on the start's observation, when the policy is an agent.
    pub q0: Option<f32>,
    /// V*(s0) of the true start under the training discount.
    pub v_star: Option<f64>,
}

/// How far a policy is from the stochastic optimum over a set of starts (weighted means).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NoisyOptimumSummary {
    /// Mean over the starts of the optimal policy's probability of success within T.
    pub optimal_success_probability: f64,
    /// Mean of its expected steps E[min(τ, T)].
    pub optimal_mean_steps: f64,
    /// Mean of its expected return.
    pub optimal_mean_return: f64,
    /// [`optimality_gap`]: the policy's mean steps (failures at T) ÷ `optimal_mean_steps`.
    pub optimality_gap: f64,
    /// The policy's success rate ÷ `optimal_success_probability`.
    pub success_ratio: f64,
    /// The noise has sensor noise: the optimum is the fully observed one, an upper bound on
    /// any policy acting on observations.
    pub upper_bound: bool,
    /// Mean Episode Q0 (agents only).
    pub q0_mean: Option<f64>,
    /// Mean V*(s0) under the training discount.
    pub v_star_mean: Option<f64>,
    /// Mean |Q0 − V*|.
    pub q0_mean_abs_error: Option<f64>,
}

/// What [`evaluate_under_noise`] measured.
#[derive(Clone, Debug, PartialEq)]
pub struct NoisyEvaluation {
    /// The evaluation figures of the policy's episodes (weighted by the starts' weights).
    pub summary: EvalSummary,
    /// The comparison with the stochastic optimum, when there is one.
    pub optimum: Option<NoisyOptimumSummary>,
    /// Every start.
    pub starts: Vec<NoisyStartReport>,
}

/// Runs one episode of `policy` in the noisy `env` from `start`, at most `max_steps` steps:
/// from `reset(Some(start.id))` — the reset seed's start, its observation and its noise —
/// when that draws `start.state`, as it does for seeded starts; otherwise (an exhaustive list)
/// the env is reseeded with the id and put in `start.state`, observed through the sensor noise
/// with a generator of the id (`seed::Stream::Eval`). Returns the result and the first
/// observation.
pub fn run_noisy_start(
    env: &mut PickPlace,
    policy: &mut impl Policy<PickPlace>,
    start: &Start,
    max_steps: u32,
) -> (crate::eval::EpisodeResult, State) {
    let mut first = start.state;
    let result = run_episode_with(
        env,
        policy,
        start.id,
        |e| {
            let obs = e.reset(Some(start.id));
            first = if e.true_state() == start.state {
                obs
            } else {
                e.set_state(start.state).expect("starts are valid states");
                let mut rng = seed::stream(start.id, seed::Stream::Eval);
                noise::observe(e.task, e.noise(), &start.state, &mut rng)
            };
            first
        },
        max_steps,
        |_| {},
    );
    (result, first)
}

/// Runs `policy` from each start in the noisy `env`, at most `max_steps` steps each (see
/// [`run_noisy_start`]), and compares with the stochastic optimum `reference` — tables solved
/// for step limit `max_steps` holding every start ([`crate::stochastic::StochasticSolver::tables`],
/// with the critic's discount for V*) — when given. With a `critic` it also compares Q0 on the
/// start's observation with V*(s0).
pub fn evaluate_under_noise(
    env: &mut PickPlace,
    policy: &mut impl Policy<PickPlace>,
    starts: &[Start],
    max_steps: u32,
    reference: Option<&Tables>,
    critic: Option<Critic<'_>>,
) -> NoisyEvaluation {
    let mut results = Vec::with_capacity(starts.len());
    let mut reports = Vec::with_capacity(starts.len());
    for start in starts {
        let table = reference.and_then(|t| t.get(&start.state));
        let (r, report) = noisy_start(env, policy, start, max_steps, table, critic);
        results.push(r);
        reports.push(report);
    }
    noisy_evaluation(env, starts, results, reports)
}

/// [`evaluate_under_noise`] against the stochastic optimum of `solver`, solved one target
/// tuple at a time: each tuple's table (step limit `max_steps`, V* under `gamma` when given) is
/// solved just before the episodes of the starts with those targets, handed to `on_table`
/// (an optimal policy adopts it there), and dropped after them — the memory of one table,
/// whatever the number of starts ((4,12) under push noise: some 960 tables of 0.4 GB to solve
/// for 1,000 starts, 25 MB each once solved). Every start's episode, report and figure is the
/// one [`evaluate_under_noise`] gives with all the tables at once, in the starts' order: the
/// episodes are seeded by their starts and the policies' actions do not depend on the order.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_under_noise_solving<P: Policy<PickPlace>>(
    env: &mut PickPlace,
    policy: &mut P,
    starts: &[Start],
    max_steps: u32,
    solver: &StochasticSolver,
    gamma: Option<f64>,
    critic: Option<Critic<'_>>,
    mut on_table: impl FnMut(&mut P, &Tables),
) -> Result<NoisyEvaluation, SolveError> {
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut group_of: rustc_hash::FxHashMap<[u8; crate::env::pick_place::MAX_OBJECTS], usize> =
        Default::default();
    for (i, s) in starts.iter().enumerate() {
        let g = *group_of.entry(s.state.target_pos).or_insert_with(|| {
            groups.push(Vec::new());
            groups.len() - 1
        });
        groups[g].push(i);
    }
    let mut done: Vec<Option<(crate::eval::EpisodeResult, NoisyStartReport)>> =
        vec![None; starts.len()];
    for group in groups {
        let roots: Vec<State> = group.iter().map(|&i| starts[i].state).collect();
        let tables = solver.tables(&roots, max_steps, gamma)?;
        on_table(policy, &tables);
        for i in group {
            let table = tables.get(&starts[i].state);
            done[i] = Some(noisy_start(
                env, policy, &starts[i], max_steps, table, critic,
            ));
        }
    }
    let (results, reports) = done
        .into_iter()
        .map(|x| x.expect("every start is in a group"))
        .unzip();
    Ok(noisy_evaluation(env, starts, results, reports))
}

/// One start's episode under noise and its report, against `table` when there is one.
fn noisy_start(
    env: &mut PickPlace,
    policy: &mut impl Policy<PickPlace>,
    start: &Start,
    max_steps: u32,
    table: Option<&Solution>,
    critic: Option<Critic<'_>>,
) -> (crate::eval::EpisodeResult, NoisyStartReport) {
    let (r, first) = run_noisy_start(env, policy, start, max_steps);
    let report = NoisyStartReport {
        id: start.id,
        state: env.task.state_vec(&start.state),
        weight: start.weight,
        steps: r.steps,
        success: r.success,
        reward: r.reward,
        optimal: table.and_then(|t| t.value(&start.state)),
        q0: critic.map(|c| c.q0(env, &first)),
        v_star: table.and_then(|t| t.optimal_value(&start.state)),
    };
    (r, report)
}

/// The figures of the episodes and reports of `starts`, in their order.
fn noisy_evaluation(
    env: &PickPlace,
    starts: &[Start],
    results: Vec<crate::eval::EpisodeResult>,
    reports: Vec<NoisyStartReport>,
) -> NoisyEvaluation {
    let weights: Vec<f64> = starts.iter().map(|s| s.weight).collect();
    let summary = EvalSummary::weighted(results, &weights);
    let mean = |f: &dyn Fn(&NoisyStartReport) -> Option<f64>| weighted_mean(&reports, &weights, f);
    let optimum = mean(&|r| r.optimal.map(|v| v.success_probability)).map(|p| {
        let steps = mean(&|r| r.optimal.map(|v| v.expected_steps)).expect("with the success");
        NoisyOptimumSummary {
            optimal_success_probability: p,
            optimal_mean_steps: steps,
            optimal_mean_return: mean(&|r| r.optimal.map(|v| v.expected_return))
                .expect("with the success"),
            optimality_gap: optimality_gap(summary.mean_steps, steps),
            success_ratio: if p > 0.0 {
                summary.success_rate / p
            } else {
                f64::NAN
            },
            upper_bound: env.noise().has_sensor(),
            q0_mean: mean(&|r| r.q0.map(f64::from)),
            v_star_mean: mean(&|r| r.v_star),
            q0_mean_abs_error: mean(&|r| Some((r.q0? as f64 - r.v_star?).abs())),
        }
    });
    NoisyEvaluation {
        summary,
        optimum,
        starts: reports,
    }
}

/// The weighted mean of `f` over `reports` when every report has a value (and there is one).
fn weighted_mean<R>(reports: &[R], weights: &[f64], f: &dyn Fn(&R) -> Option<f64>) -> Option<f64> {
    let total: f64 = weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    let values = reports.iter().map(f).collect::<Option<Vec<f64>>>()?;
    (!values.is_empty())
        .then(|| values.iter().zip(weights).map(|(x, w)| x * w).sum::<f64>() / total)
}

/// One start of the optimal policy's exact figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExactStartReport {
    /// Exhaustive index or reset seed.
    pub id: u64,
    /// The lesson's state vector of the start.
    pub state: Vec<i64>,
    /// Its weight.
    pub weight: f64,
    /// The optimal policy's success probability, expected steps and expected return from it.
    #[serde(flatten)]
    pub value: StateValue,
    /// V*(s0) under the discount the tables were solved with.
    pub v_star: Option<f64>,
}

/// The optimal policy's figures over a set of starts, exact (no episode is sampled): the
/// weighted means of its per-start values.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExactFigures {
    /// Number of starts.
    pub episodes: usize,
    /// Success probability within the step limit.
    pub success_rate: f64,
    /// Expected steps E[min(τ, T)].
    pub mean_steps: f64,
    /// Expected return.
    pub mean_return: f64,
    /// Mean V*(s0), when the tables were solved with a discount.
    pub v_star_mean: Option<f64>,
    /// Under sensor noise these are the fully observed optimum's: an upper bound, not what
    /// the policy acting on noisy observations reaches.
    pub upper_bound: bool,
    /// Every start.
    #[serde(skip)]
    pub starts: Vec<ExactStartReport>,
}

/// The optimal policy's exact figures from `starts`, read off `tables` (which must hold every
/// start: [`crate::stochastic::StochasticSolver::tables`] of them); `None` if one is missing.
pub fn exact_figures(task: Task, tables: &Tables, starts: &[Start]) -> Option<ExactFigures> {
    let mut reports = Vec::with_capacity(starts.len());
    let mut upper_bound = false;
    for s in starts {
        let table = tables.get(&s.state)?;
        upper_bound |= table.upper_bound;
        reports.push(exact_report(task, table, s)?);
    }
    figures_of(reports, upper_bound)
}

/// The optimal policy's exact figures from `starts`, solving one target tuple's table at a time
/// and dropping it once its starts are read: the memory of one table, whatever the number of
/// starts (every (3,8) start, 336 tables, fits where holding them all would not).
///
/// # Panics
/// If `starts` is empty (there are no figures of no starts; the CLI never asks).
pub fn solve_exact_figures(
    solver: &StochasticSolver,
    starts: &[Start],
    horizon: u32,
    gamma: Option<f64>,
) -> Result<ExactFigures, SolveError> {
    let mut order: Vec<usize> = (0..starts.len()).collect();
    order.sort_by_key(|&i| starts[i].state.target_pos);
    let mut reports: Vec<Option<ExactStartReport>> = vec![None; starts.len()];
    let mut upper_bound = false;
    for group in order.chunk_by(|&a, &b| starts[a].state.target_pos == starts[b].state.target_pos) {
        let roots: Vec<State> = group.iter().map(|&i| starts[i].state).collect();
        let tables = solver.tables(&roots, horizon, gamma)?;
        for &i in group {
            let table = tables
                .get(&starts[i].state)
                .expect("a group's table holds its roots");
            upper_bound |= table.upper_bound;
            reports[i] = exact_report(solver.task, table, &starts[i]);
        }
    }
    let reports = reports
        .into_iter()
        .collect::<Option<Vec<_>>>()
        .expect("a table holds the value of its roots");
    Ok(figures_of(reports, upper_bound).expect("the figures of solved starts"))
}

fn exact_report(task: Task, table: &Solution, s: &Start) -> Option<ExactStartReport> {
    Some(ExactStartReport {
        id: s.id,
        state: task.state_vec(&s.state),
        weight: s.weight,
        value: table.value(&s.state)?,
        v_star: table.optimal_value(&s.state),
    })
}

fn figures_of(reports: Vec<ExactStartReport>, upper_bound: bool) -> Option<ExactFigures> {
    let weights: Vec<f64> = reports.iter().map(|r| r.weight).collect();
    let mean = |f: &dyn Fn(&ExactStartReport) -> Option<f64>| weighted_mean(&reports, &weights, f);
    Some(ExactFigures {
        episodes: reports.len(),
        success_rate: mean(&|r| Some(r.value.success_probability))?,
        mean_steps: mean(&|r| Some(r.value.expected_steps))?,
        mean_return: mean(&|r| Some(r.value.expected_return))?,
        v_star_mean: mean(&|r| r.v_star),
        upper_bound,
        starts: reports,
    })
}

/// The best value a stop criterion could reach, for the unreachable-goal warning.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct StopBound {
    /// The criterion.
    pub criterion: Criterion,
    /// The best achievable value (or an upper bound on it).
    #[serde(deserialize_with = "crate::records::f64_or_nan")]
    pub best: f64,
    /// `best` is exactly achievable, not only an upper bound.
    pub exact: bool,
    /// Where it comes from.
    pub basis: String,
}

/// The best return an episode from a start can have within a step limit.
#[derive(Clone, Copy, Debug, PartialEq)]
struct BestReturn {
    /// The best return, or an upper bound on it.
    value: f64,
    /// `value` is exactly achievable.
    exact: bool,
}

/// The best return an episode from `start` can have within `max_steps` steps: the best-return
/// plan's return if it fits (exact when that beats every truncated episode), else the bound on
/// a truncated episode, `max_steps` × the largest non-final reward.
fn best_episode_return(
    planner: &Planner,
    start: &State,
    max_steps: u32,
) -> Result<BestReturn, PlanError> {
    let truncated = max_steps as f64 * max_non_final_reward(planner.reward);
    let plan = planner.plan(start, Objective::Return)?;
    let fits = plan.steps() <= max_steps as usize;
    let best = plan.total_return();
    // No successful episode beats the best-return plan, however long, and no truncated one
    // beats `truncated`: the larger of the two is an upper bound, exact when the plan fits
    // and beats every truncated episode.
    Ok(BestReturn {
        value: best.max(truncated),
        exact: fits && best >= truncated,
    })
}

/// For stop criteria that compare a return (average reward, episode reward, evaluation
/// statistic): the best value training could ever reach. Exact on tasks whose starts can be
/// enumerated (and for the evaluation statistic, whose starts are the evaluator's seeds: the
/// evaluator's [`crate::config::Statistic`] of their best returns); otherwise an upper bound
/// from the fewest steps any start needs (4 per object: the arm never starts on an object).
/// `None` for other criteria.
pub fn stop_bound(config: &TrainConfig) -> Result<Option<StopBound>, ConfigError> {
    let criterion = config.training.stop_training_criteria;
    if config.env.kind != EnvKind::PickPlace {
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
                        Ok(b) => {
                            best = best.max(b.value);
                            exact &= b.exact;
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
            let mut env = PickPlace::new(task, config.env.reward, config.env.encoding);
            let mut returns = Vec::new();
            let mut exact = true;
            for seed in ev.seeds() {
                let start = env.reset(Some(seed));
                match best_episode_return(&planner, &start, max_steps) {
                    Ok(b) => {
                        returns.push(b.value);
                        exact &= b.exact;
                    }
                    Err(_) => return Ok(Some(general_bound(criterion, general))),
                }
            }
            StopBound {
                criterion,
                best: ev.evaluation_statistic_type.of(&returns),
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
            "stop_training_value {value} ({}) can never be reached: the best achievable value is {} {:.4}, from {}; training will run all {} episodes",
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
    use crate::config::Statistic;
    use crate::env::{Action, Encoding, RewardKind};
    use crate::eval::{evaluate, holdout_seeds};
    use crate::plan::PlannerPolicy;

    fn planner(n: usize, m: usize) -> Planner {
        Planner::new(Task::new(n, m).unwrap(), RewardKind::Shaped)
    }

    /// A random critic of `env`'s observations (seeded), unmasked, γ 0.9.
    fn critic_net(env: &PickPlace) -> QNetwork {
        let mut rng = seed::stream(11, seed::Stream::Init);
        crate::learner::qnet::Mlp::new(&[env.obs_len(), 16, env.task.num_actions()], &mut rng)
            .into()
    }

    fn critic(net: &QNetwork, belief: bool) -> Critic<'_> {
        Critic {
            net,
            view: crate::policy::AgentView::default(),
            discount: 0.9,
            potential_shaping: 0.0,
            belief,
        }
    }

    /// Seeded starts are the true states the reset seeds draw, in order, weight 1 each.
    #[test]
    fn seeded_starts_are_the_resets_states() {
        let task = Task::new(2, 6).unwrap();
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let starts = seeded_starts(&mut env, &[5, 1, 9]);
        assert_eq!(starts.len(), 3);
        for (start, seed) in starts.iter().zip([5, 1, 9]) {
            env.reset(Some(seed));
            assert_eq!(
                (start.id, start.state, start.weight),
                (seed, env.true_state(), 1.0)
            );
        }
    }

    /// By definition (the doc above): the gap is the ratio of the mean steps, NaN when the
    /// optimum takes no step, whatever the policy took.
    #[test]
    fn the_gap_is_a_ratio_and_nan_over_no_optimal_steps() {
        assert_eq!(optimality_gap(10.0, 8.0), 1.25);
        assert!(optimality_gap(3.0, 0.0).is_nan());
        assert!(optimality_gap(0.0, 0.0).is_nan());
    }

    /// A plain critic's Q0 is the greedy max of its network on the first reading; a belief
    /// critic's is read on the belief after it, which under sensor noise (one-hot, where the
    /// belief's marginals spread over locations 2 and 3 — the reset law allows both for the
    /// object on (1,4) with the arm on 1 and the target on 4) is another input and another
    /// value.
    #[test]
    fn q0_reads_the_reading_or_the_belief() {
        let task = Task::new(1, 4).unwrap();
        let noise: crate::env::Noise = "sensor=0.3".parse().unwrap();
        let env = PickPlace::with_noise(task, RewardKind::Shaped, Encoding::OneHot, noise).unwrap();
        let net = critic_net(&env);
        let first = crate::env::noise::tests::st(task, &[1, 0, 2, 4]);
        let plain =
            Greedy::with_view(&net, crate::policy::AgentView::default()).max_q(&env, &first);
        assert_eq!(critic(&net, false).q0(&env, &first), plain);
        assert_ne!(critic(&net, true).q0(&env, &first), plain);
    }

    /// With a critic, every start has Q0 (the greedy max on the start) and V* (the planner's
    /// value iteration under the critic's γ — not bound by the state limit of the planner the
    /// caller gave, 200 here, which A* fits in from these (2,6) starts but value iteration's
    /// 240-odd states do not), and the mean |Q0 − V*| is the weighted mean of the starts'
    /// differences.
    #[test]
    fn a_critic_is_compared_with_v_star_at_every_start() {
        let task = Task::new(2, 6).unwrap();
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let starts = seeded_starts(&mut env, &[1, 2, 3, 4]);
        let small = Planner {
            max_states: 200,
            ..planner(2, 6)
        };
        assert!(small.optimal_value(&starts[0].state, 0.9).is_err());
        let net = critic_net(&env);
        let mut policy = PlannerPolicy::new(planner(2, 6), Objective::Steps);
        let e = evaluate_against_optimum(
            &mut env,
            &mut policy,
            &starts,
            45,
            &small,
            BestReturnSearch::DEFAULT,
            Some(critic(&net, false)),
        )
        .unwrap();
        let mut greedy = Greedy::with_view(&net, crate::policy::AgentView::default());
        let full = planner(2, 6);
        let mut error = 0.0;
        for (r, s) in e.starts.iter().zip(&starts) {
            let v = full.optimal_value(&s.state, 0.9).unwrap();
            assert_eq!(r.v_star, Some(v));
            assert_eq!(r.q0, Some(greedy.max_q(&env, &s.state)));
            error += (f64::from(r.q0.unwrap()) - v).abs() / 4.0;
        }
        assert!((e.optimum.q0_mean_abs_error.unwrap() - error).abs() < 1e-12);
    }

    /// A start whose best-return search outgrows its bound has its best return missing, not an
    /// error: with a bound some (2,6) starts' searches fit and others do not, each start's
    /// figure is the planner's when it fits and missing when it does not, the missing ones are
    /// counted, the mean best return is unknown, and everything else — the shortest plans and
    /// the gap — is as with no bound. Off, nothing is searched or counted.
    #[test]
    fn a_best_return_search_beyond_its_bound_is_missing_not_an_error() {
        let task = Task::new(2, 6).unwrap();
        let p = Planner::new(task, RewardKind::Shaped);
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let starts = seeded_starts(&mut env, &holdout_seeds(None, 40));
        // The smallest bound at which some but not every start's search fits.
        let fits = |bound: usize, s: &Start| {
            Planner {
                max_states: bound,
                ..p.clone()
            }
            .plan(&s.state, Objective::Return)
            .is_ok()
        };
        let bound = (1..1000)
            .find(|&b| starts.iter().any(|s| fits(b, s)))
            .unwrap();
        let too_large = starts.iter().filter(|s| !fits(bound, s)).count();
        assert!(too_large > 0 && too_large < starts.len(), "{too_large}");
        let mut run = |best_return| {
            let mut policy = PlannerPolicy::new(p.clone(), Objective::Steps);
            evaluate_against_optimum(&mut env, &mut policy, &starts, 30, &p, best_return, None)
                .unwrap()
        };
        let full = run(BestReturnSearch::DEFAULT);
        let bounded = run(BestReturnSearch::Within(bound));
        let off = run(BestReturnSearch::Off);
        assert_eq!(full.optimum.optimal_return_missing, Some(0));
        assert!(full.optimum.optimal_mean_return.is_some());
        assert_eq!(bounded.optimum.optimal_return_missing, Some(too_large));
        assert_eq!(bounded.optimum.optimal_mean_return, None);
        for ((b, f), s) in bounded.starts.iter().zip(&full.starts).zip(&starts) {
            let expected = fits(bound, s).then_some(f.optimal_return.unwrap());
            assert_eq!(b.optimal_return, expected, "{:?}", s.state);
        }
        assert_eq!(off.optimum.optimal_return_missing, None);
        assert!(off.starts.iter().all(|r| r.optimal_return.is_none()));
        for e in [&bounded, &off] {
            assert_eq!(e.summary, full.summary);
            assert_eq!(
                e.optimum.optimal_mean_steps,
                full.optimum.optimal_mean_steps
            );
            assert_eq!(e.optimum.optimality_gap, full.optimum.optimality_gap);
            assert_eq!(e.optimum.optimal_share, full.optimum.optimal_share);
        }
    }

    #[test]
    fn the_planner_policy_solves_every_start_optimally() {
        let p = planner(2, 6);
        let mut policy = PlannerPolicy::new(p.clone(), Objective::Steps);
        let mut env = PickPlace::new(p.task, RewardKind::Shaped, Encoding::Raw);
        let s = evaluate(&mut env, &mut policy, &holdout_seeds(None, 300), 45);
        assert_eq!(s.success_rate, 1.0);
        assert_eq!(s.invalid_action_rate, 0.0);
    }

    /// The planner against itself: gap 1, every episode optimal; exhaustive weights sum to 1.
    /// Reference (lesson, see `plan`): 8.16 steps expected over (2,6) resets.
    #[test]
    fn the_planner_is_optimal_over_every_start() {
        let task = Task::new(2, 6).unwrap();
        let planner = Planner::new(task, RewardKind::Shaped);
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let starts = all_starts(task, 10_000).unwrap();
        assert!((starts.iter().map(|s| s.weight).sum::<f64>() - 1.0).abs() < 1e-12);
        let mut policy = PlannerPolicy::new(planner.clone(), Objective::Return);
        let OptimumEvaluation {
            summary: s,
            optimum: opt,
            starts: reports,
        } = evaluate_against_optimum(
            &mut env,
            &mut policy,
            &starts,
            45,
            &planner,
            BestReturnSearch::DEFAULT,
            None,
        )
        .unwrap();
        assert_eq!(s.success_rate, 1.0);
        assert!((opt.optimality_gap - 1.0).abs() < 1e-12);
        assert!((opt.optimal_share - 1.0).abs() < 1e-12);
        assert!((opt.optimal_mean_steps - 8.16).abs() < 1e-9);
        assert!((s.mean_steps - 8.16).abs() < 1e-9);
        assert_eq!(reports.len(), 2520);
        assert_eq!(opt.q0_mean, None);
    }

    /// Failures count at the step limit. By hand from the lesson's reference: on (2,6) with
    /// T = 10 the planner solves every start in 8 steps except the swap starts (probability
    /// 1/25, 12 steps), which fail and count 10: mean steps 0.96·8 + 0.04·10 = 8.08 against
    /// the optimal 8.16, gap 8.08 / 8.16. A policy that never solves (1,3) (optimum 4 steps
    /// from every start) has gap T / 4.
    #[test]
    fn the_gap_counts_failures_at_the_step_limit() {
        let task = Task::new(2, 6).unwrap();
        let p = Planner::new(task, RewardKind::Shaped);
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let starts = all_starts(task, 10_000).unwrap();
        let mut policy = PlannerPolicy::new(p.clone(), Objective::Steps);
        let e = evaluate_against_optimum(
            &mut env,
            &mut policy,
            &starts,
            10,
            &p,
            BestReturnSearch::DEFAULT,
            None,
        )
        .unwrap();
        assert!((e.summary.success_rate - 0.96).abs() < 1e-12);
        assert!((e.summary.mean_steps - 8.08).abs() < 1e-9);
        assert!((e.optimum.optimality_gap - 8.08 / 8.16).abs() < 1e-9);
        assert!((e.optimum.optimal_share - 0.96).abs() < 1e-12);

        struct Stay;
        impl Policy<PickPlace> for Stay {
            fn act(&mut self, _env: &PickPlace, obs: &State, _t: u32) -> usize {
                Action::MoveTo(obs.arm_pos).index()
            }
        }
        let task = Task::new(1, 3).unwrap();
        let p = Planner::new(task, RewardKind::Shaped);
        let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let starts = all_starts(task, 100).unwrap();
        let e = evaluate_against_optimum(
            &mut env,
            &mut Stay,
            &starts,
            10,
            &p,
            BestReturnSearch::DEFAULT,
            None,
        )
        .unwrap();
        assert_eq!(e.summary.success_rate, 0.0);
        assert!((e.optimum.optimality_gap - 2.5).abs() < 1e-12);
        assert_eq!(e.optimum.optimal_share, 0.0);
    }

    /// Under noise, every start of an exhaustive list runs from its own state (observed
    /// through the sensor noise: a valid state), the reference holds the optimum of each, and
    /// the optimal policy's exact figures are the weighted means of the per-start values.
    #[test]
    fn noisy_evaluation_compares_with_the_stochastic_optimum() {
        let task = Task::new(1, 3).unwrap();
        let noise: crate::env::Noise = "grasp=0.5,sensor=0.3".parse().unwrap();
        let mut env =
            PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise.clone()).unwrap();
        let solver =
            crate::stochastic::StochasticSolver::new(task, noise, RewardKind::Shaped).unwrap();
        let starts = all_starts(task, 100).unwrap();
        let states: Vec<State> = starts.iter().map(|s| s.state).collect();
        let tables = solver.tables(&states, 10, Some(0.9)).unwrap();
        let mut policy = crate::stochastic::Replan::new(task, RewardKind::Shaped);
        for start in &starts {
            let (_, first) = run_noisy_start(&mut env, &mut policy, start, 10);
            assert_eq!(task.check_state(&first), Ok(()));
            assert_eq!(first.target_pos, start.state.target_pos);
            assert_eq!(run_noisy_start(&mut env, &mut policy, start, 10).1, first);
        }
        let e = evaluate_under_noise(&mut env, &mut policy, &starts, 10, Some(&tables), None);
        let o = e.optimum.clone().unwrap();
        // The policy's success over the optimum's, by definition.
        assert_eq!(
            o.success_ratio,
            e.summary.success_rate / o.optimal_success_probability
        );
        // By hand (see tests/noise.rs): 1 − 2⁻⁷ and 3 + (1 − 2⁻⁷)/(1/2) from every start.
        assert!((o.optimal_success_probability - (1.0 - 0.5f64.powi(7))).abs() < 1e-12);
        assert!((o.optimal_mean_steps - 4.984375).abs() < 1e-12);
        assert!(o.upper_bound);
        assert!(
            e.starts
                .iter()
                .all(|r| r.v_star.is_some() && r.q0.is_none())
        );
        // With a critic, the mean |Q0 − V*| is the weighted mean of the starts' differences.
        let net = critic_net(&env);
        let c = evaluate_under_noise(
            &mut env,
            &mut policy,
            &starts,
            10,
            Some(&tables),
            Some(critic(&net, false)),
        );
        let (mut error, mut total) = (0.0, 0.0);
        for r in &c.starts {
            error += r.weight * (f64::from(r.q0.unwrap()) - r.v_star.unwrap()).abs();
            total += r.weight;
        }
        let q0_error = c.optimum.unwrap().q0_mean_abs_error.unwrap();
        assert!((q0_error - error / total).abs() < 1e-12);
        let exact = exact_figures(task, &tables, &starts).unwrap();
        assert_eq!(exact.success_rate, o.optimal_success_probability);
        assert_eq!(exact.mean_steps, o.optimal_mean_steps);
        assert!(exact.upper_bound && exact.v_star_mean.is_some());
        assert_eq!(exact_figures(task, &Tables::default(), &starts), None);
        // Solving one table at a time gives the same figures, start by start.
        let solver = StochasticSolver::new(task, env.noise().clone(), env.reward).unwrap();
        let streamed = solve_exact_figures(&solver, &starts, 10, Some(0.9)).unwrap();
        assert_eq!(streamed, exact);
    }

    /// Solving one target tuple's table at a time beside its starts' episodes gives the
    /// evaluation all the tables at once give, start by start and in the starts' order — for
    /// replanning and for the optimal policy adopting each table as it comes, on 200 (2,6)
    /// starts under push noise (about 30 target tuples), with V* under a discount.
    #[test]
    fn solving_table_by_table_gives_the_evaluation_of_all_the_tables() {
        let task = Task::new(2, 6).unwrap();
        let noise: noise::Noise = "push=0.3".parse().unwrap();
        let mut env =
            PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise.clone()).unwrap();
        let solver = StochasticSolver::new(task, noise, RewardKind::Shaped).unwrap();
        let starts = seeded_starts(&mut env, &holdout_seeds(None, 200));
        let states: Vec<State> = starts.iter().map(|s| s.state).collect();
        let tables = solver.tables(&states, 30, Some(0.9)).unwrap();
        assert!(tables.len() > 20, "{}", tables.len());
        let mut replan = crate::stochastic::Replan::new(task, RewardKind::Shaped);
        let all = evaluate_under_noise(&mut env, &mut replan, &starts, 30, Some(&tables), None);
        let streamed = evaluate_under_noise_solving(
            &mut env,
            &mut replan,
            &starts,
            30,
            &solver,
            Some(0.9),
            None,
            |_, _| {},
        )
        .unwrap();
        assert_eq!(streamed, all);
        let mut optimal = crate::stochastic::OptimalPolicy::new(solver.clone(), 30).unwrap();
        optimal.adopt(tables.clone());
        let all = evaluate_under_noise(&mut env, &mut optimal, &starts, 30, Some(&tables), None);
        let mut fresh = crate::stochastic::OptimalPolicy::new(solver.clone(), 30).unwrap();
        let streamed = evaluate_under_noise_solving(
            &mut env,
            &mut fresh,
            &starts,
            30,
            &solver,
            Some(0.9),
            None,
            |p, t| p.adopt(t.clone()),
        )
        .unwrap();
        assert_eq!(streamed, all);
        assert_eq!(fresh.stats.solves, 0, "every start found its adopted table");
    }

    /// Over every (2,6) start (30 target tuples) the one-table-at-a-time figures equal those
    /// read off all the tables at once, start by start and in the starts' order.
    #[test]
    fn streamed_exact_figures_equal_the_tables_figures() {
        let task = Task::new(2, 6).unwrap();
        let noise: noise::Noise = "grasp=0.1,push=0.05".parse().unwrap();
        let solver = StochasticSolver::new(task, noise, RewardKind::Shaped).unwrap();
        let starts = all_starts(task, 10_000).unwrap();
        let states: Vec<State> = starts.iter().map(|s| s.state).collect();
        let tables = solver.tables(&states, 20, None).unwrap();
        assert_eq!(tables.len(), 30);
        let all = exact_figures(task, &tables, &starts).unwrap();
        let streamed = solve_exact_figures(&solver, &starts, 20, None).unwrap();
        assert_eq!(streamed, all);
        assert!(
            streamed
                .starts
                .iter()
                .zip(&starts)
                .all(|(r, s)| r.id == s.id)
        );
    }

    /// By hand on (1,3) from arm 1, object 2, target 3: the best-return plan is the 4-step one,
    /// −1.5 − 1 − 0.5 + 2 = −1, and a truncated episode earns at most −0.5 a step. T = 10: it
    /// fits and beats −5, exact. T = 3: it does not fit; −1 against −1.5, an upper bound. T =
    /// 1: one truncated step's −0.5 beats it, also a bound.
    #[test]
    fn the_best_episode_return_by_hand() {
        let p = planner(1, 3);
        let start = crate::env::noise::tests::st(p.task, &[1, 0, 2, 3]);
        let best = |t| best_episode_return(&p, &start, t).unwrap();
        for (t, value, exact) in [(10, -1.0, true), (3, -1.0, false), (1, -0.5, false)] {
            assert_eq!(best(t), BestReturn { value, exact }, "T = {t}");
        }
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

    /// By hand: a task with more than 20,000 starts ((3,8)) gets the general bound, a success's
    /// +2 after the fewest steps any start needs, 4 per object, the other 11 each at most the
    /// best non-final reward: shaped 2 − 0.5 · 11 = −3.5, sparse 2 − 0.01 · 11 = 1.89; an upper
    /// bound, not exact.
    #[test]
    fn a_task_too_large_to_enumerate_gets_the_general_bound() {
        let mut config = TrainConfig::preset("lesson-1obj-dqn").unwrap();
        (config.env.objects, config.env.locations) = (3, 8);
        assert!(config.task().unwrap().starts(20_000).is_none());
        config.training.stop_training_criteria = Criterion::AverageReward;
        for (reward, best) in [(RewardKind::Shaped, -3.5), (RewardKind::Sparse, 1.89)] {
            config.env.reward = reward;
            let b = stop_bound(&config).unwrap().unwrap();
            assert!((b.best - best).abs() < 1e-12, "{reward}: {}", b.best);
            assert!(!b.exact);
            assert_eq!(b.basis, "every start needs at least 4 steps per object");
        }
    }

    /// By hand: with T = 5 no (2,6) plan fits (every start needs at least 8 steps), so each
    /// evaluator start's bound is a truncated episode's 5 · −0.5 = −2.5, above any plan's
    /// return, and the statistic of them is an upper bound, not exact.
    #[test]
    fn a_step_limit_too_short_for_every_plan_gives_an_inexact_bound() {
        let mut config = TrainConfig::preset("lesson-1obj-dqn").unwrap();
        (config.env.objects, config.env.locations) = (2, 6);
        config.training.max_steps_per_episode = 5;
        let b = stop_bound(&config).unwrap().unwrap();
        assert_eq!(b.criterion, Criterion::EvaluationStatistic);
        assert_eq!(b.best, -2.5);
        assert!(!b.exact);
    }

    /// The evaluation-statistic bound is the evaluator's statistic of its starts' best returns.
    /// By hand from the lesson's reference: a (2,6) start's best return is −12.0, or −26.51 for
    /// a swap start (target 1 on object 2's start and target 2 on object 1's). With T = 60 both
    /// plans fit and beat any truncated episode (at most 60 · −0.5 = −30), so the bound is exact.
    #[test]
    fn the_evaluation_statistic_bound_takes_the_evaluators_statistic() {
        let mut config = TrainConfig::preset("lesson-1obj-dqn").unwrap();
        config.env.objects = 2;
        config.env.locations = 6;
        config.training.max_steps_per_episode = 60;
        let ev = config.evaluator.as_mut().unwrap();
        ev.num_episodes = 50;
        ev.random_seeds = vec![1];
        let seeds = ev.seeds();
        let mut env = PickPlace::new(config.task().unwrap(), RewardKind::Shaped, Encoding::Raw);
        let returns: Vec<f64> = seeds
            .iter()
            .map(|&seed| {
                let s = env.reset(Some(seed));
                let swap =
                    s.target_pos[0] == s.objects_pos[1] && s.target_pos[1] == s.objects_pos[0];
                if swap { -26.51 } else { -12.0 }
            })
            .collect();
        let swaps = returns.iter().filter(|&&r| r != -12.0).count();
        assert!(
            swaps > 0,
            "seeds 1..=50 hold a swap start, so min and max differ"
        );
        for (stat, expected) in [
            (Statistic::Max, -12.0),
            (Statistic::Median, -12.0),
            (Statistic::Min, if swaps > 0 { -26.51 } else { -12.0 }),
            (
                Statistic::Mean,
                (-12.0 * (50 - swaps) as f64 - 26.51 * swaps as f64) / 50.0,
            ),
        ] {
            config.evaluator.as_mut().unwrap().evaluation_statistic_type = stat;
            let b = stop_bound(&config).unwrap().unwrap();
            assert!(
                (b.best - expected).abs() < 1e-9,
                "{stat:?}: {} vs {expected}",
                b.best
            );
            assert!(b.exact);
        }
    }
}
