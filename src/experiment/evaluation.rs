//! experiment › evaluation: the evaluation protocol of `pickplace eval` — a saved agent, the
//! planner or a planning policy, on held-out starts, every start the reset can draw, or one
//! state, measured against the optimum: the planner's without noise, the exact stochastic
//! optimum under noise (the agent's own noise, or another). [`evaluate`] takes an
//! [`EvalSpec`] and returns an [`EvalReport`], typed; [`EvalReport::json`] is `eval --json`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use serde::Serialize;
use serde_json::json;

use crate::config::EnvKind;
use crate::env::{BitFlip, Encoding, Env, Noise, PickPlace, RewardKind, Task};
use crate::eval::{
    EvalSummary, HOLDOUT_SEED_BASE, Timed, evaluate as run_evaluation, holdout_seeds,
};
pub use crate::optimum::split::ExactSplit;
use crate::optimum::{
    BestReturnSearch, Critic, ExactFigures, NoisyEvaluation, NoisyOptimumSummary, NoisyStartReport,
    OptimumEvaluation, OptimumSummary, Start, StartReport, all_starts, evaluate_against_optimum,
    evaluate_under_noise, evaluate_under_noise_solving, optimality_gap, seeded_starts,
    solve_exact_figures,
};
use crate::plan::{Objective, Planner, PlannerPolicy};
use crate::policy::Policy;
use crate::run::Agent;
use crate::stochastic::{
    PlanningPolicy, PolicyKind, SolveError, SolverLimits, StochasticSolver, Tables,
};

/// Who is evaluated.
#[derive(Clone, Debug, PartialEq)]
pub enum Who {
    /// A trained agent: a run folder, its `agent/` folder, or `agent.safetensors`.
    Agent(PathBuf),
    /// The optimal (noise-free) planner, replanning whenever the observation departs from its
    /// plan, optimising this.
    Planner(Objective),
    /// A planning policy (open-loop, replan, optimal).
    Policy(PolicyKind),
}

/// What `pickplace eval` evaluates, and how.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalSpec {
    /// The agent or planner.
    pub who: Who,
    /// The task (N, M) of a planner (an agent brings its own).
    pub task: Option<(usize, usize)>,
    /// A planner's reward function (default shaped; an agent brings its own).
    pub reward: Option<RewardKind>,
    /// The uncertain world to evaluate in (default: the agent's own noise; none for planners).
    pub noise: Option<Noise>,
    /// Number of held-out starts.
    pub episodes: u64,
    /// First reset seed; start i uses it + i (default 10⁹, never used in training).
    pub seed: Option<u64>,
    /// Every start the reset can draw once, weighted by its probability.
    pub all_starts: bool,
    /// Every episode from this state (the lesson's vector), each with its own reset seed's
    /// noise.
    pub state: Option<Vec<i64>>,
    /// Step limit per episode (default: the agent's; planner: 10·N + 10).
    pub max_steps: Option<u32>,
    /// An agent's exact figures and gap split ([`ExactSplit`]), where the tables fit.
    pub split: bool,
    /// Without noise: whether each start's best-return plan is searched for, and within how
    /// many states (the gap needs only shortest plans; a start beyond the bound has its best
    /// return missing, counted, and the evaluation goes on).
    pub best_return: BestReturnSearch,
    /// The exact solver's caps (`--max-transitions`): the stochastic optimum, the optimal
    /// policy and an agent's split exist where one table fits them.
    pub solver_limits: SolverLimits,
}

/// Most starts `all_starts` enumerates for the optimal policy's exact figures (every (3,8)
/// start, 381,360 of them, solved one target tuple at a time).
pub const MAX_EXACT_STARTS: usize = 1_000_000;
/// Most starts `all_starts` runs an episode from (every (2,6) start, for agents and planners).
pub const MAX_EPISODE_STARTS: usize = 200_000;

/// What every report of `eval` heads with.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalHead {
    /// Who was evaluated, as the report names it ("agent runs/x (episode 40)", …).
    pub who: String,
    /// The task, when it is PickPlace: (N, M).
    pub task: Option<(usize, usize)>,
    /// Bits of a bit-flip task.
    pub bits: Option<u32>,
    /// Step limit of each episode.
    pub max_steps: u32,
    /// First reset seed of the starts (none: every start, exhaustively).
    pub first_seed: Option<u64>,
    /// The one state every episode starts from, when given.
    pub state: Option<Vec<i64>>,
    /// Every start, weighted by its reset probability.
    pub all_starts: bool,
    /// The best-return search asked for (without noise; its bound is said in the table).
    #[serde(skip)]
    pub best_return: BestReturnSearch,
}

/// What `eval` measured.
#[derive(Clone, Debug, PartialEq)]
pub enum EvalBody {
    /// Without noise: against the planner's shortest plans (the gap) and, when asked, its
    /// best-return plans.
    NoiseFree {
        /// The figures of the episodes.
        summary: EvalSummary,
        /// The comparison with the optimum.
        optimum: OptimumSummary,
        /// Every start.
        starts: Vec<StartReport>,
    },
    /// Under noise: against the exact stochastic optimum, when its tables fit.
    Noisy {
        /// The noise.
        noise: Noise,
        /// The figures of the episodes.
        summary: EvalSummary,
        /// The comparison with the optimum (none when the task is too large for its tables).
        optimum: Option<NoisyOptimumSummary>,
        /// Why there is no optimum, when there is none.
        no_reference: Option<String>,
        /// µs per decision of the policy.
        us_per_decision: f64,
        /// A* searches beyond each episode's first (planning policies).
        replans_per_episode: Option<f64>,
        /// Every start.
        starts: Vec<NoisyStartReport>,
    },
    /// The optimal policy's exact figures over every start (no sampling).
    Exact {
        /// The noise.
        noise: Noise,
        /// The figures.
        exact: ExactFigures,
    },
    /// A bit-flip agent: against one step per bit that differs from the goal.
    BitFlip {
        /// The figures of the episodes.
        summary: EvalSummary,
        /// One step per differing bit, averaged over the starts.
        optimal_mean_steps: f64,
        /// Mean steps (failures at the limit) ÷ `optimal_mean_steps`.
        optimality_gap: f64,
    },
}

/// The result of `pickplace eval`.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalReport {
    /// Who, on what, how.
    pub head: EvalHead,
    /// The figures.
    pub body: EvalBody,
    /// An agent's exact figures and gap split.
    pub split: ExactSplit,
}

impl EvalReport {
    /// Episodes (or starts) evaluated.
    pub fn episodes(&self) -> usize {
        match &self.body {
            EvalBody::NoiseFree { summary, .. }
            | EvalBody::Noisy { summary, .. }
            | EvalBody::BitFlip { summary, .. } => summary.episodes,
            EvalBody::Exact { exact, .. } => exact.episodes,
        }
    }

    /// `eval --json`: one object (keys sorted), with every start when `per_start`; an agent's
    /// exact split under `"exact"` (`null` with `"exact_unavailable"` when it could not be
    /// computed).
    pub fn json(&self, per_start: bool) -> Result<serde_json::Value> {
        let mut v = self.body_json(per_start)?;
        match &self.split {
            ExactSplit::NotAsked => {}
            ExactSplit::Split(s) => v["exact"] = serde_json::to_value(s)?,
            ExactSplit::Unavailable(why) => {
                v["exact"] = serde_json::Value::Null;
                v["exact_unavailable"] = why.as_str().into();
            }
        }
        Ok(v)
    }

    fn body_json(&self, per_start: bool) -> Result<serde_json::Value> {
        let head = &self.head;
        let mut v = match &self.body {
            EvalBody::NoiseFree {
                summary,
                optimum,
                starts,
            } => {
                let mut v = serde_json::to_value(summary)?;
                merge(&mut v, serde_json::to_value(optimum)?);
                if per_start {
                    v["starts"] = json!(starts);
                }
                v
            }
            EvalBody::Noisy {
                noise,
                summary,
                optimum,
                no_reference,
                us_per_decision,
                replans_per_episode,
                starts,
            } => {
                let mut v = serde_json::to_value(summary)?;
                if let Some(o) = optimum {
                    merge(&mut v, serde_json::to_value(o)?);
                }
                v["noise"] = noise.to_string().into();
                v["reference"] = match no_reference {
                    None => "stochastic optimum".into(),
                    Some(e) => format!("none: {e}").into(),
                };
                v["us_per_decision"] = (*us_per_decision).into();
                if let Some(r) = replans_per_episode {
                    v["replans_per_episode"] = (*r).into();
                }
                if per_start {
                    v["starts"] = json!(starts);
                }
                v
            }
            EvalBody::Exact { noise, exact } => {
                let mut v = serde_json::to_value(exact)?;
                v["exact"] = true.into();
                v["noise"] = noise.to_string().into();
                v["optimality_gap"] = 1.0.into();
                if per_start {
                    v["starts"] = json!(exact.starts);
                }
                v
            }
            EvalBody::BitFlip {
                summary,
                optimal_mean_steps,
                optimality_gap,
            } => {
                let mut v = serde_json::to_value(summary)?;
                v["optimal_mean_steps"] = (*optimal_mean_steps).into();
                v["optimality_gap"] = (*optimality_gap).into();
                v["max_steps"] = head.max_steps.into();
                v["first_seed"] = head.first_seed.into();
                return Ok(v);
            }
        };
        v["max_steps"] = head.max_steps.into();
        v["all_starts"] = head.all_starts.into();
        v["first_seed"] = head.first_seed.map_or(serde_json::Value::Null, Into::into);
        Ok(v)
    }
}

/// Copies every field of `from` (a JSON object) into `into`.
fn merge(into: &mut serde_json::Value, from: serde_json::Value) {
    if let serde_json::Value::Object(map) = from {
        for (k, x) in map {
            into[k] = x;
        }
    }
}

/// Runs the evaluation `spec` asks for.
pub fn evaluate(spec: &EvalSpec) -> Result<EvalReport> {
    let agent = match (&spec.who, spec.task) {
        (Who::Agent(path), None) => Some(Agent::load(path)?),
        // Another size than its own: an entity agent's transfer.
        (Who::Agent(path), Some((n, m))) => Some(Agent::load(path)?.on_task(n, m)?),
        _ => None,
    };
    if let Some(a) = agent
        .as_ref()
        .filter(|a| a.env_config().kind == EnvKind::BitFlip)
    {
        if spec.noise.is_some() {
            bail!("--noise does not apply to a bit-flip agent");
        }
        return evaluate_bit_flip(spec, a);
    }
    let noise = match (&spec.noise, &agent) {
        (Some(n), _) => n.clone(),
        (None, Some(a)) => a.env_config().noise.clone(),
        (None, None) => Noise::default(),
    };
    let mut env = match &agent {
        Some(a) => {
            let e = a.pick_place()?;
            PickPlace::with_noise(e.task, e.reward, e.encoding, noise.clone())?
        }
        None => {
            let (n, m) = spec
                .task
                .context("the task is needed: give --objects N and --locations M")?;
            PickPlace::with_noise(
                Task::new(n, m)?,
                spec.reward.unwrap_or_default(),
                Encoding::Raw,
                noise.clone(),
            )?
        }
    };
    let task = env.task;
    let max_steps = spec.max_steps.unwrap_or(match &agent {
        Some(a) => a.max_steps(),
        None => 10 * task.objects() as u32 + 10,
    });
    let (starts, first_seed) = starts(spec, &mut env, &noise)?;
    let who = match (&spec.who, &agent) {
        (Who::Agent(p), Some(a)) => format!("agent {} (episode {})", p.display(), a.meta.episode),
        (Who::Policy(kind), _) => format!("{} policy", kind.name()),
        (Who::Planner(objective), _) => format!("optimal planner ({objective:?})"),
        (Who::Agent(_), None) => unreachable!("an agent was loaded above"),
    };
    let head = EvalHead {
        who,
        task: Some((task.objects(), task.locations())),
        bits: None,
        max_steps,
        first_seed,
        state: spec.state.clone(),
        all_starts: spec.all_starts,
        best_return: spec.best_return,
    };
    let body = if noise.is_zero() {
        noise_free(spec, &mut env, agent.as_ref(), &starts, max_steps)?
    } else {
        noisy(spec, &mut env, agent.as_ref(), &starts, max_steps)?
    };
    let split = match &agent {
        Some(a) if spec.split => exact_split(&env, a, &starts, max_steps, spec.solver_limits)?,
        _ => ExactSplit::NotAsked,
    };
    Ok(EvalReport { head, body, split })
}

/// The agent's exact figures and gap split over `starts` in `env` (its encoding and reward,
/// the evaluation's noise) within the solver's caps `limits`, or why there are none
/// ([`crate::optimum::split::exact_split`]).
pub fn exact_split(
    env: &PickPlace,
    agent: &Agent,
    starts: &[Start],
    max_steps: u32,
    limits: SolverLimits,
) -> Result<ExactSplit> {
    Ok(crate::optimum::split::exact_split_within(
        env,
        &agent.critic(),
        starts,
        max_steps,
        limits,
    )?)
}

/// The exact solver of `env`'s task, noise and reward, with `spec`'s caps.
fn solver(spec: &EvalSpec, env: &PickPlace) -> Result<StochasticSolver> {
    Ok(
        StochasticSolver::new(env.task, env.noise().clone(), env.reward)?
            .with_limits(spec.solver_limits),
    )
}

/// The starts `spec` asks for in `env`, and the first reset seed when they are seeded.
fn starts(
    spec: &EvalSpec,
    env: &mut PickPlace,
    noise: &Noise,
) -> Result<(Vec<Start>, Option<u64>)> {
    let task = env.task;
    if let Some(v) = &spec.state {
        let state = task
            .state_from_slice(v)
            .with_context(|| format!("--state {v:?}"))?;
        let first = spec.seed.unwrap_or(HOLDOUT_SEED_BASE);
        let starts = holdout_seeds(Some(first), spec.episodes as usize)
            .into_iter()
            .map(|id| Start {
                id,
                state,
                weight: 1.0,
            })
            .collect();
        return Ok((starts, Some(first)));
    }
    if spec.all_starts {
        // The optimal policy's exact figures under noise hold one table at a time (every
        // (3,8) start); everything else runs an episode and keeps a report per start.
        let limit = if spec.who == Who::Policy(PolicyKind::Optimal) && !noise.is_zero() {
            MAX_EXACT_STARTS
        } else {
            MAX_EPISODE_STARTS
        };
        return match all_starts(task, limit) {
            Some(s) => Ok((s, None)),
            None => bail!(
                "--all-starts: {} objects on {} locations have more than {limit} starts; sample \
                 them with --episodes instead",
                task.objects(),
                task.locations()
            ),
        };
    }
    let first = spec.seed.unwrap_or(HOLDOUT_SEED_BASE);
    let seeds = holdout_seeds(Some(first), spec.episodes as usize);
    Ok((seeded_starts(env, &seeds), Some(first)))
}

/// Without noise: against the planner's shortest plans (the gap) and, as `spec.best_return`
/// asks, its best-return plans.
fn noise_free(
    spec: &EvalSpec,
    env: &mut PickPlace,
    agent: Option<&Agent>,
    starts: &[Start],
    max_steps: u32,
) -> Result<EvalBody> {
    let planner = Planner::new(env.task, env.reward);
    let OptimumEvaluation {
        summary,
        optimum,
        starts,
    } = match (agent, &spec.who) {
        (Some(a), _) => {
            let mut policy = a.reading_policy(env);
            evaluate_against_optimum(
                env,
                &mut policy,
                starts,
                max_steps,
                &planner,
                spec.best_return,
                Some(a.critic()),
            )?
        }
        (None, Who::Policy(kind)) => {
            let mut policy = PlanningPolicy::new(*kind, solver(spec, env)?, max_steps)?;
            evaluate_against_optimum(
                env,
                &mut policy,
                starts,
                max_steps,
                &planner,
                spec.best_return,
                None,
            )?
        }
        (None, Who::Planner(objective)) => {
            let mut policy = PlannerPolicy::new(planner.clone(), *objective);
            evaluate_against_optimum(
                env,
                &mut policy,
                starts,
                max_steps,
                &planner,
                spec.best_return,
                None,
            )?
        }
        (None, Who::Agent(_)) => unreachable!("an agent is loaded before"),
    };
    Ok(EvalBody::NoiseFree {
        summary,
        optimum,
        starts,
    })
}

/// Under noise: against the exact stochastic optimum, solved one target tuple at a time beside
/// the episodes of its starts ([`evaluate_under_noise_solving`]) when one table fits the
/// solver's caps; without it, and saying why, when it does not.
fn noisy(
    spec: &EvalSpec,
    env: &mut PickPlace,
    agent: Option<&Agent>,
    starts: &[Start],
    max_steps: u32,
) -> Result<EvalBody> {
    let gamma = agent.map(|a| a.discount());
    let optimal = spec.who == Who::Policy(PolicyKind::Optimal);
    let solver = solver(spec, env)?;
    let fits = match solver.check_size(max_steps) {
        Ok(()) => Ok(solver.clone()),
        // The optimal policy needs its tables: a task too large for them is refused up front.
        Err(e @ SolveError::TooLarge { .. }) if !optimal => Err(e),
        Err(e) => return Err(e.into()),
    };
    if optimal && spec.all_starts {
        return Ok(EvalBody::Exact {
            noise: env.noise().clone(),
            exact: solve_exact_figures(&solver, starts, max_steps, gamma)?,
        });
    }
    let reference = fits.as_ref().ok();
    let mut replans = None;
    let (evaluation, us_per_decision) = match (agent, &spec.who) {
        (Some(a), _) => {
            let greedy = a.reading_policy(env);
            let (e, us, _) = timed_under_noise(
                env,
                greedy,
                starts,
                max_steps,
                reference,
                gamma,
                Some(a.critic()),
                |_, _| {},
            )?;
            (e, us)
        }
        (None, Who::Policy(kind)) => {
            let policy = PlanningPolicy::new(*kind, solver.clone(), max_steps)?;
            let (e, us, policy) = timed_under_noise(
                env,
                policy,
                starts,
                max_steps,
                reference,
                gamma,
                None,
                |p, tables| {
                    if let PlanningPolicy::Optimal(o) = &mut p.inner {
                        o.adopt(tables.clone());
                    }
                },
            )?;
            replans = Some(policy.inner.planning().replans as f64 / starts.len() as f64);
            (e, us)
        }
        (None, Who::Planner(objective)) => {
            let planner = Planner::new(env.task, env.reward);
            let policy = PlannerPolicy::new(planner, *objective);
            let (e, us, _) = timed_under_noise(
                env,
                policy,
                starts,
                max_steps,
                reference,
                gamma,
                None,
                |_, _| {},
            )?;
            (e, us)
        }
        (None, Who::Agent(_)) => unreachable!("an agent is loaded before"),
    };
    let NoisyEvaluation {
        summary,
        optimum,
        starts,
    } = evaluation;
    Ok(EvalBody::Noisy {
        noise: env.noise().clone(),
        summary,
        optimum,
        no_reference: fits.err().map(|e| e.to_string()),
        us_per_decision,
        replans_per_episode: replans,
        starts,
    })
}

/// `policy` from every start under `env`'s noise, timed, against `solver`'s optimum when there
/// is one (each table handed to `on_table` before its starts' episodes): the evaluation, the µs
/// per decision and the policy afterwards (for its planning counts).
#[allow(clippy::too_many_arguments)]
fn timed_under_noise<P: Policy<PickPlace>>(
    env: &mut PickPlace,
    policy: P,
    starts: &[Start],
    max_steps: u32,
    solver: Option<&StochasticSolver>,
    gamma: Option<f64>,
    critic: Option<Critic<'_>>,
    on_table: impl FnMut(&mut Timed<P>, &Tables),
) -> Result<(NoisyEvaluation, f64, Timed<P>)> {
    let mut policy = Timed::new(policy);
    let e = match solver {
        Some(solver) => evaluate_under_noise_solving(
            env,
            &mut policy,
            starts,
            max_steps,
            solver,
            gamma,
            critic,
            on_table,
        )?,
        None => evaluate_under_noise(env, &mut policy, starts, max_steps, None, critic),
    };
    let us = policy.us_per_decision();
    Ok((e, us, policy))
}

/// A bit-flip agent on held-out starts: success, steps and return, against the optimum (one
/// step per bit that differs from the goal).
fn evaluate_bit_flip(spec: &EvalSpec, agent: &Agent) -> Result<EvalReport> {
    let n = agent.env_config().bits;
    if spec.all_starts {
        bail!(
            "--all-starts: a bit-flip task of {n} bits has 4^{n} starts; sample them with \
             --episodes instead"
        );
    }
    let first = spec.seed.unwrap_or(HOLDOUT_SEED_BASE);
    let seeds = holdout_seeds(Some(first), spec.episodes as usize);
    let max_steps = spec.max_steps.unwrap_or(agent.max_steps());
    let mut env = BitFlip::new(n).expect("validated when loaded");
    let optimal_mean_steps = seeds
        .iter()
        .map(|&s| {
            let start = env.reset(Some(s));
            (start.bits ^ start.goal).count_ones() as f64
        })
        .sum::<f64>()
        / seeds.len() as f64;
    let mut policy = agent.policy();
    let summary = run_evaluation(&mut env, &mut policy, &seeds, max_steps);
    let gap = optimality_gap(summary.mean_steps, optimal_mean_steps);
    let who = match &spec.who {
        Who::Agent(p) => format!("agent {} (episode {})", p.display(), agent.meta.episode),
        _ => unreachable!("bit-flip evaluations are of agents"),
    };
    Ok(EvalReport {
        head: EvalHead {
            who,
            task: None,
            bits: Some(n),
            max_steps,
            first_seed: Some(first),
            state: None,
            all_starts: false,
            best_return: spec.best_return,
        },
        body: EvalBody::BitFlip {
            summary,
            optimal_mean_steps,
            optimality_gap: gap,
        },
        split: ExactSplit::NotAsked,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planner_spec(noise: Option<Noise>) -> EvalSpec {
        EvalSpec {
            who: Who::Planner(Objective::Steps),
            task: Some((1, 3)),
            reward: None,
            noise,
            episodes: 50,
            seed: None,
            all_starts: false,
            state: None,
            max_steps: None,
            split: true,
            best_return: BestReturnSearch::DEFAULT,
            solver_limits: SolverLimits::DEFAULT,
        }
    }

    /// The planner without noise is optimal on every start: success 1, gap 1, every start
    /// solved optimally; the report's JSON carries the head fields (T = 10·1 + 10 = 20).
    #[test]
    fn the_noise_free_planner_is_optimal() {
        let report = evaluate(&planner_spec(None)).unwrap();
        let EvalBody::NoiseFree {
            summary, optimum, ..
        } = &report.body
        else {
            panic!("{:?}", report.body)
        };
        assert_eq!(summary.success_rate, 1.0);
        assert_eq!((optimum.optimality_gap, optimum.optimal_share), (1.0, 1.0));
        let v = report.json(false).unwrap();
        assert_eq!(
            (v["max_steps"].as_u64(), v["episodes"].as_u64()),
            (Some(20), Some(50))
        );
        assert_eq!(v["first_seed"], 1_000_000_000u64);
        assert!(v.get("starts").is_none());
        assert_eq!(
            report.json(true).unwrap()["starts"]
                .as_array()
                .unwrap()
                .len(),
            50
        );
    }

    /// Under grasp noise the report is against the stochastic optimum, with a decision time;
    /// the optimal policy over every start gives exact figures.
    #[test]
    fn noisy_evaluations_compare_with_the_stochastic_optimum() {
        let noise: Noise = "grasp=0.2".parse().unwrap();
        let report = evaluate(&planner_spec(Some(noise.clone()))).unwrap();
        let EvalBody::Noisy {
            optimum,
            no_reference,
            ..
        } = &report.body
        else {
            panic!("{:?}", report.body)
        };
        assert!(optimum.is_some() && no_reference.is_none());
        let v = report.json(false).unwrap();
        assert_eq!(v["reference"], "stochastic optimum");
        assert_eq!(v["noise"], "grasp=0.2");
        let exact = evaluate(&EvalSpec {
            who: Who::Policy(PolicyKind::Optimal),
            all_starts: true,
            ..planner_spec(Some(noise))
        })
        .unwrap();
        let EvalBody::Exact { exact: figures, .. } = &exact.body else {
            panic!("{:?}", exact.body)
        };
        assert_eq!(figures.episodes, 12);
        assert_eq!(exact.json(false).unwrap()["optimality_gap"], 1.0);
    }

    #[test]
    fn a_planner_needs_its_task() {
        let e = evaluate(&EvalSpec {
            task: None,
            ..planner_spec(None)
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("give --objects N and --locations M"), "{e}");
    }
}
