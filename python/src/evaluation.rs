//! python › evaluation: `pickplace eval` from Python — an agent, the planner or a planning
//! policy on held-out starts, every start, or one state, under any noise, with the agent's
//! exact figures and gap split where the tables fit; the report is `eval --json`'s.

use std::path::PathBuf;

use pyo3::prelude::*;

use pickplace_rl::env::RewardKind;
use pickplace_rl::env::noise::Noise;
use pickplace_rl::experiment::evaluation::{EvalSpec, Who, evaluate as run_eval};
use pickplace_rl::optimum::BestReturnSearch;
use pickplace_rl::plan::Objective;
use pickplace_rl::stochastic::{PolicyKind, SolverLimits};

use crate::convert::value_error;

/// `eval --json`'s report (a JSON text) of `agent` (a run folder, its `agent/` or an
/// `agent.safetensors`), else `policy` ("open-loop", "replan", "optimal"), else the planner
/// optimising `objective`, on (`objects`, `locations`) for the planners; `noise` in the CLI's
/// syntax ("" for none; an agent's own by default). Bad arguments are a `ValueError` naming
/// them, as the CLI's are.
#[pyfunction]
#[pyo3(signature = (agent=None, policy=None, objective=None, objects=None, locations=None,
    reward=None, noise=None, episodes=1000, seed=None, all_starts=false, state=None,
    max_steps=None, exact=true, per_start=false))]
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    py: Python<'_>,
    agent: Option<PathBuf>,
    policy: Option<&str>,
    objective: Option<&str>,
    objects: Option<usize>,
    locations: Option<usize>,
    reward: Option<&str>,
    noise: Option<&str>,
    episodes: u64,
    seed: Option<u64>,
    all_starts: bool,
    state: Option<Vec<i64>>,
    max_steps: Option<u32>,
    exact: bool,
    per_start: bool,
) -> PyResult<String> {
    let who = match (agent, policy) {
        (Some(path), None) => Who::Agent(path),
        (None, Some(kind)) => Who::Policy(kind.parse::<PolicyKind>().map_err(value_error)?),
        (None, None) => Who::Planner(match objective {
            Some(o) => o.parse::<Objective>().map_err(value_error)?,
            None => Objective::default(),
        }),
        (Some(_), Some(_)) => {
            return Err(value_error(
                "give an agent or a policy, not both (the planner: neither)",
            ));
        }
    };
    let task = match (&who, objects, locations) {
        (Who::Agent(_), None, None) => None,
        (Who::Agent(_), _, _) => {
            return Err(value_error(
                "an agent brings its own task: give no objects or locations",
            ));
        }
        (_, Some(n), Some(m)) => Some((n, m)),
        _ => return Err(value_error("a planner needs objects and locations")),
    };
    if episodes == 0 {
        return Err(value_error("episodes must be at least 1, got 0"));
    }
    let spec = EvalSpec {
        who,
        task,
        reward: reward
            .map(|r| r.parse::<RewardKind>().map_err(value_error))
            .transpose()?,
        noise: noise
            .map(|n| n.parse::<Noise>().map_err(value_error))
            .transpose()?,
        episodes,
        seed,
        all_starts,
        state,
        max_steps,
        split: exact,
        best_return: BestReturnSearch::DEFAULT,
        solver_limits: SolverLimits::DEFAULT,
    };
    let report = py
        .detach(|| run_eval(&spec))
        .map_err(|e| value_error(format!("{e:#}")))?;
    let json = report
        .json(per_start)
        .map_err(|e| value_error(format!("{e:#}")))?;
    Ok(json.to_string())
}
