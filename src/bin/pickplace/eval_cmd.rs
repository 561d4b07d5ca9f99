//! cli › eval: `pickplace eval`, greedy evaluation of a saved agent (or of a planner) on
//! held-out or all starts, measured against the optimum: the planner's without noise, the exact
//! stochastic optimum under noise (the agent's own, or `--noise`).

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use crate::common::TaskArgs;
use pickplace_rl::config::EnvKind;
use pickplace_rl::env::{BitFlip, Encoding, Env, Noise, PickPlace, RewardKind};
use pickplace_rl::eval::{HOLDOUT_SEED_BASE, Timed, evaluate, holdout_seeds};
use pickplace_rl::optimum::{
    Critic, ExactFigures, NoisyEvaluation, OptimumEvaluation, Start, all_starts,
    evaluate_against_optimum, evaluate_under_noise, seeded_starts, solve_exact_figures,
};
use pickplace_rl::plan::{Objective, Planner, PlannerPolicy};
use pickplace_rl::policy::{Greedy, Policy};
use pickplace_rl::run::Agent;
use pickplace_rl::stochastic::{PlanningPolicy, PolicyKind, SolveError, StochasticSolver, Tables};
use serde_json::json;

#[derive(Args)]
#[command(group(clap::ArgGroup::new("who").required(true).args(["agent", "planner", "policy"])))]
pub struct EvalArgs {
    /// The agent: a run folder, its agent/ folder, or agent.safetensors.
    #[arg(long)]
    agent: Option<PathBuf>,
    /// Evaluate the optimal (noise-free) planner instead of an agent, replanning whenever the
    /// observation departs from its plan (needs --objects and --locations).
    #[arg(long)]
    planner: bool,
    /// Evaluate a planning policy: open-loop (A* once, executed blindly), replan (A* again
    /// whenever the observation departs from the plan) or optimal (the exact value-iteration
    /// policy under the noise, up to (3,8); with --all-starts its exact figures, no sampling).
    #[arg(long, value_enum)]
    policy: Option<PolicyKind>,
    /// Planners only (an agent brings its own task).
    #[command(flatten)]
    task: TaskArgs,
    /// --planner only: what it optimises [default: steps].
    #[arg(long, value_enum, conflicts_with_all = ["agent", "policy"])]
    objective: Option<Objective>,
    /// Planners only: reward function [default: shaped].
    #[arg(long, value_enum, conflicts_with = "agent")]
    reward: Option<RewardKind>,
    /// The uncertain world to evaluate in, e.g. grasp=0.1,slip=0.05,move=0.1,push=0.02
    /// (default: the agent's own noise; none for planners); "none" evaluates a noisy agent
    /// without noise. Under noise the reference is the exact stochastic optimum (up to (3,8)).
    #[arg(long)]
    noise: Option<Noise>,
    /// Number of held-out starts.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    episodes: u64,
    /// First reset seed; start i uses SEED + i (default 1000000000, never used in training).
    #[arg(long)]
    seed: Option<u64>,
    /// Run every start the reset can draw once, weighted by its probability: the exact
    /// success rate, with no sampling error ((1,3): 12 starts, (2,6): 2,520). Under noise each
    /// start runs one noisy episode, except for --policy optimal, whose figures are then exact.
    #[arg(long, conflicts_with_all = ["episodes", "seed"])]
    all_starts: bool,
    /// Start every episode from this state (the lesson's vector, e.g. 4,0,2,3,3,2 for (2,6)),
    /// each with the noise of its own reset seed: one start's figures.
    #[arg(long, value_delimiter = ',', conflicts_with = "all_starts")]
    state: Option<Vec<i64>>,
    /// Step limit per episode (default: the agent's max_steps_per_episode; planner: 10·N + 10).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    max_steps: Option<u32>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// With --json: also list every start (state, steps, optimum, Q0, V*).
    #[arg(long, requires = "json")]
    per_start: bool,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let agent = args.agent.as_deref().map(Agent::load).transpose()?;
    if let Some(a) = agent
        .as_ref()
        .filter(|a| a.env_config().kind == EnvKind::BitFlip)
    {
        if args.noise.is_some() {
            bail!("--noise does not apply to a bit-flip agent");
        }
        return eval_bit_flip(&args, a);
    }
    let noise = match (&args.noise, &agent) {
        (Some(n), _) => n.clone(),
        (None, Some(a)) => a.env_config().noise.clone(),
        (None, None) => Noise::default(),
    };
    let mut env = match &agent {
        Some(a) => {
            args.task.refuse("--agent")?;
            let e = a.pick_place()?;
            PickPlace::with_noise(e.task, e.reward, e.encoding, noise.clone())?
        }
        None => PickPlace::with_noise(
            args.task.task(None)?,
            args.reward.unwrap_or_default(),
            Encoding::Raw,
            noise.clone(),
        )?,
    };
    let task = env.task;
    let max_steps = args.max_steps.unwrap_or(match &agent {
        Some(a) => a.max_steps(),
        None => 10 * task.objects() as u32 + 10,
    });
    let (starts, first_seed) = if let Some(v) = &args.state {
        let state = task
            .state_from_slice(v)
            .with_context(|| format!("--state {v:?}"))?;
        let first = args.seed.unwrap_or(HOLDOUT_SEED_BASE);
        let seeds = holdout_seeds(Some(first), args.episodes as usize);
        let starts = seeds
            .into_iter()
            .map(|id| Start {
                id,
                state,
                weight: 1.0,
            })
            .collect();
        (starts, Some(first))
    } else if args.all_starts {
        // The optimal policy's exact figures under noise hold one table at a time (every
        // (3,8) start); everything else runs an episode and keeps a report per start.
        let limit = if args.policy == Some(PolicyKind::Optimal) && !noise.is_zero() {
            MAX_EXACT_STARTS
        } else {
            MAX_EPISODE_STARTS
        };
        match all_starts(task, limit) {
            Some(s) => (s, None),
            None => bail!(
                "--all-starts: {} objects on {} locations have more than {limit} starts; sample \
                 them with --episodes instead",
                task.objects(),
                task.locations()
            ),
        }
    } else {
        let first = args.seed.unwrap_or(HOLDOUT_SEED_BASE);
        (
            seeded_starts(
                &mut env,
                &holdout_seeds(Some(first), args.episodes as usize),
            ),
            Some(first),
        )
    };
    let who = match (&args.agent, args.policy) {
        (Some(p), _) => format!(
            "agent {} (episode {})",
            p.display(),
            agent.as_ref().unwrap().meta.episode
        ),
        (None, Some(kind)) => format!("{} policy", kind.name()),
        (None, None) => format!("optimal planner ({:?})", args.objective.unwrap_or_default()),
    };
    let shown = Shown {
        args: &args,
        who,
        task,
        max_steps,
        first_seed,
    };
    if noise.is_zero() {
        eval_noise_free(&shown, &mut env, agent.as_ref(), &starts)
    } else {
        eval_noisy(&shown, &mut env, agent.as_ref(), &starts)
    }
}

/// Most starts `--all-starts` enumerates for the optimal policy's exact figures (every (3,8)
/// start, 381,360 of them, solved one target tuple at a time).
const MAX_EXACT_STARTS: usize = 1_000_000;
/// Most starts `--all-starts` runs an episode from (every (2,6) start, for agents and planners).
const MAX_EPISODE_STARTS: usize = 200_000;

/// What every report of `eval` heads with.
struct Shown<'a> {
    args: &'a EvalArgs,
    who: String,
    task: pickplace_rl::env::Task,
    max_steps: u32,
    first_seed: Option<u64>,
}

impl Shown<'_> {
    fn head(&self, out: &mut impl std::io::Write, episodes: usize) -> Result<()> {
        writeln!(
            out,
            "policy:              {}, {} object(s) on {} locations",
            self.who,
            self.task.objects(),
            self.task.locations()
        )?;
        let max_steps = self.max_steps;
        match self.first_seed {
            Some(first) if self.args.state.is_some() => writeln!(
                out,
                "starts:              {episodes} episodes from the state {:?} (noise of reset seeds {first}..), at most {max_steps} steps",
                self.args.state.as_deref().unwrap_or_default()
            )?,
            Some(first) => writeln!(
                out,
                "starts:              {episodes} held-out (reset seeds {first}..), at most {max_steps} steps",
            )?,
            None => writeln!(
                out,
                "starts:              all {episodes} possible, weighted by reset probability, at most {max_steps} steps",
            )?,
        }
        Ok(())
    }

    /// The JSON fields every report has.
    fn json_head(&self, v: &mut serde_json::Value) {
        v["max_steps"] = self.max_steps.into();
        v["all_starts"] = self.args.all_starts.into();
        v["first_seed"] = self.first_seed.map_or(serde_json::Value::Null, Into::into);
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

/// Without noise: against the planner's shortest and best-return plans.
fn eval_noise_free(
    shown: &Shown,
    env: &mut PickPlace,
    agent: Option<&Agent>,
    starts: &[Start],
) -> Result<()> {
    let args = shown.args;
    let max_steps = shown.max_steps;
    let planner = Planner::new(env.task, env.reward);
    let OptimumEvaluation {
        summary: s,
        optimum: opt,
        starts: reports,
    } = match (agent, args.policy) {
        (Some(a), _) => {
            let mut policy = Greedy::new(&a.net, a.mask_invalid_actions());
            let critic = Some(Critic {
                net: &a.net,
                mask_invalid: a.mask_invalid_actions(),
                discount: a.discount(),
            });
            evaluate_against_optimum(env, &mut policy, starts, max_steps, &planner, critic)?
        }
        (None, Some(kind)) => {
            let solver = StochasticSolver::new(env.task, env.noise().clone(), env.reward)?;
            let mut policy = PlanningPolicy::new(kind, solver, max_steps)?;
            evaluate_against_optimum(env, &mut policy, starts, max_steps, &planner, None)?
        }
        (None, None) => {
            let objective = args.objective.unwrap_or_default();
            let mut policy = PlannerPolicy::new(planner.clone(), objective);
            evaluate_against_optimum(env, &mut policy, starts, max_steps, &planner, None)?
        }
    };
    let mut out = std::io::stdout().lock();
    if args.json {
        let mut v = serde_json::to_value(&s)?;
        merge(&mut v, serde_json::to_value(&opt)?);
        shown.json_head(&mut v);
        if args.per_start {
            v["starts"] = json!(reports);
        }
        writeln!(out, "{v}")?;
        return Ok(());
    }
    shown.head(&mut out, s.episodes)?;
    writeln!(out, "success rate:        {:.2} %", 100.0 * s.success_rate)?;
    writeln!(
        out,
        "mean return:         {:.3} (optimal {:.3}; median {:.3}, min {:.3}, max {:.3})",
        s.mean_return, opt.optimal_mean_return, s.median_return, s.min_return, s.max_return
    )?;
    writeln!(
        out,
        "mean steps:          {:.3} (successful: {:.3}; optimal {:.3})",
        s.mean_steps, s.mean_steps_success, opt.optimal_mean_steps
    )?;
    writeln!(
        out,
        "optimality gap:      {:.4} (mean steps, failures at {max_steps}, ÷ optimal mean steps)",
        opt.optimality_gap
    )?;
    writeln!(
        out,
        "solved optimally:    {:.2} %",
        100.0 * opt.optimal_share
    )?;
    writeln!(
        out,
        "invalid-action rate: {:.2} %",
        100.0 * s.invalid_action_rate
    )?;
    if let (Some(q0), Some(v)) = (opt.q0_mean, opt.v_star_mean) {
        writeln!(
            out,
            "Episode Q0:          mean {q0:.3} vs true V*(s0) {v:.3} (mean |Q0 − V*| {:.3})",
            opt.q0_mean_abs_error.unwrap_or(f64::NAN)
        )?;
    }
    Ok(())
}

/// The stochastic optimum's tables for the starts (V* under `gamma` when given); `None` with
/// the reason when the task is too large for them.
fn reference(
    env: &PickPlace,
    starts: &[Start],
    horizon: u32,
    gamma: Option<f64>,
) -> Result<std::result::Result<Tables, SolveError>> {
    let solver = StochasticSolver::new(env.task, env.noise().clone(), env.reward)?;
    let states: Vec<_> = starts.iter().map(|s| s.state).collect();
    match solver.tables(&states, horizon, gamma) {
        Ok(t) => Ok(Ok(t)),
        Err(e @ SolveError::TooLarge { .. }) => Ok(Err(e)),
        Err(e) => Err(e.into()),
    }
}

/// Under noise: against the exact stochastic optimum.
fn eval_noisy(
    shown: &Shown,
    env: &mut PickPlace,
    agent: Option<&Agent>,
    starts: &[Start],
) -> Result<()> {
    let args = shown.args;
    let max_steps = shown.max_steps;
    let gamma = agent.map(|a| a.discount());
    if args.policy == Some(PolicyKind::Optimal) {
        // The optimal policy needs its tables: refuse a task too large for them up front.
        StochasticSolver::new(env.task, env.noise().clone(), env.reward)?.check_size(max_steps)?;
    }
    if args.policy == Some(PolicyKind::Optimal) && args.all_starts {
        let solver = StochasticSolver::new(env.task, env.noise().clone(), env.reward)?;
        let exact = solve_exact_figures(&solver, starts, max_steps, gamma)?;
        return print_exact(shown, env, &exact);
    }
    let tables = reference(env, starts, max_steps, gamma)?;
    let table_ref = tables.as_ref().ok();
    let mut replans = None;
    let (
        NoisyEvaluation {
            summary: s,
            optimum: opt,
            starts: reports,
        },
        timed_us,
    ) = match (agent, args.policy) {
        (Some(a), _) => {
            let critic = Critic {
                net: &a.net,
                mask_invalid: a.mask_invalid_actions(),
                discount: a.discount(),
            };
            let greedy = Greedy::new(&a.net, a.mask_invalid_actions());
            let (e, us, _) =
                timed_under_noise(env, greedy, starts, max_steps, table_ref, Some(critic));
            (e, us)
        }
        (None, Some(kind)) => {
            let solver = StochasticSolver::new(env.task, env.noise().clone(), env.reward)?;
            let mut policy = PlanningPolicy::new(kind, solver, max_steps)?;
            if let (PlanningPolicy::Optimal(p), Some(t)) = (&mut policy, table_ref) {
                p.adopt(t.clone());
            }
            let (e, us, policy) =
                timed_under_noise(env, policy, starts, max_steps, table_ref, None);
            replans = Some(policy.inner.planning().replans as f64 / starts.len() as f64);
            (e, us)
        }
        (None, None) => {
            let planner = Planner::new(env.task, env.reward);
            let policy = PlannerPolicy::new(planner, args.objective.unwrap_or_default());
            let (e, us, _) = timed_under_noise(env, policy, starts, max_steps, table_ref, None);
            (e, us)
        }
    };
    let mut out = std::io::stdout().lock();
    if args.json {
        let mut v = serde_json::to_value(&s)?;
        if let Some(o) = &opt {
            merge(&mut v, serde_json::to_value(o)?);
        }
        shown.json_head(&mut v);
        v["noise"] = env.noise().to_string().into();
        v["reference"] = match &tables {
            Ok(_) => "stochastic optimum".into(),
            Err(e) => format!("none: {e}").into(),
        };
        v["us_per_decision"] = timed_us.into();
        if let Some(r) = replans {
            v["replans_per_episode"] = r.into();
        }
        if args.per_start {
            v["starts"] = json!(reports);
        }
        writeln!(out, "{v}")?;
        return Ok(());
    }
    shown.head(&mut out, s.episodes)?;
    writeln!(out, "noise:               {}", env.noise())?;
    let bound = if env.noise().has_sensor() {
        ", fully observed: an upper bound under sensor noise"
    } else {
        ""
    };
    match &opt {
        Some(o) => {
            writeln!(
                out,
                "success rate:        {} % (optimum {} %{bound}; ratio {:.4})",
                percent2(s.success_rate),
                percent2(o.optimal_success_probability),
                o.success_ratio
            )?;
            writeln!(
                out,
                "mean return:         {:.3} (optimum's expected {:.3}; median {:.3}, min {:.3}, max {:.3})",
                s.mean_return, o.optimal_mean_return, s.median_return, s.min_return, s.max_return
            )?;
            writeln!(
                out,
                "mean steps:          {:.3} (successful: {:.3}; optimum's expected {:.3})",
                s.mean_steps, s.mean_steps_success, o.optimal_mean_steps
            )?;
            writeln!(
                out,
                "optimality gap:      {:.4} (mean steps, failures at {max_steps}, ÷ the optimum's expected steps)",
                o.optimality_gap
            )?;
        }
        None => {
            writeln!(out, "success rate:        {:.2} %", 100.0 * s.success_rate)?;
            writeln!(
                out,
                "mean return:         {:.3} (median {:.3}, min {:.3}, max {:.3})",
                s.mean_return, s.median_return, s.min_return, s.max_return
            )?;
            writeln!(
                out,
                "mean steps:          {:.3} (successful: {:.3})",
                s.mean_steps, s.mean_steps_success
            )?;
            if let Err(e) = &tables {
                writeln!(out, "optimum:             none ({e})")?;
            }
        }
    }
    writeln!(
        out,
        "invalid-action rate: {:.2} %",
        100.0 * s.invalid_action_rate
    )?;
    writeln!(out, "decision time:       {timed_us:.2} µs per decision")?;
    if let Some(r) = replans {
        writeln!(out, "replans:             {r:.3} per episode")?;
    }
    if let Some(o) = &opt
        && let (Some(q0), Some(v)) = (o.q0_mean, o.v_star_mean)
    {
        writeln!(
            out,
            "Episode Q0:          mean {q0:.3} vs true V*(s0) {v:.3} (mean |Q0 − V*| {:.3})",
            o.q0_mean_abs_error.unwrap_or(f64::NAN)
        )?;
    }
    Ok(())
}

/// A rate as a percentage with two decimals, rounded down (never 100.00 for less: the optimum
/// under noise often succeeds with 0.99999).
fn percent2(rate: f64) -> String {
    format!("{:.2}", (rate * 10_000.0 + 1e-9).floor() / 100.0)
}

/// `policy` from every start under `env`'s noise, timed: the evaluation, the µs per decision
/// and the policy afterwards (for its planning counts).
fn timed_under_noise<P: Policy<PickPlace>>(
    env: &mut PickPlace,
    policy: P,
    starts: &[Start],
    max_steps: u32,
    tables: Option<&Tables>,
    critic: Option<Critic<'_>>,
) -> (NoisyEvaluation, f64, Timed<P>) {
    let mut policy = Timed::new(policy);
    let e = evaluate_under_noise(env, &mut policy, starts, max_steps, tables, critic);
    let us = policy.us_per_decision();
    (e, us, policy)
}

/// The optimal policy's exact figures over every start.
fn print_exact(shown: &Shown, env: &PickPlace, exact: &ExactFigures) -> Result<()> {
    let args = shown.args;
    let mut out = std::io::stdout().lock();
    if args.json {
        let mut v = serde_json::to_value(exact)?;
        shown.json_head(&mut v);
        v["exact"] = true.into();
        v["noise"] = env.noise().to_string().into();
        v["optimality_gap"] = 1.0.into();
        if args.per_start {
            v["starts"] = json!(exact.starts);
        }
        writeln!(out, "{v}")?;
        return Ok(());
    }
    shown.head(&mut out, exact.episodes)?;
    writeln!(out, "noise:               {}", env.noise())?;
    let label = if exact.upper_bound {
        "exact for the fully observed task: an upper bound on the policy acting on noisy \
         observations (sample it with --episodes)"
    } else {
        "exact: every start's probabilities, no sampling"
    };
    writeln!(out, "figures:             {label}")?;
    writeln!(
        out,
        "success probability: {} %",
        percent2(exact.success_rate)
    )?;
    writeln!(out, "expected return:     {:.4}", exact.mean_return)?;
    writeln!(
        out,
        "expected steps:      {:.4} (failures at {})",
        exact.mean_steps, shown.max_steps
    )?;
    Ok(())
}

/// A bit-flip agent on held-out starts: success, steps and return, against the optimum (one
/// step per bit that differs from the goal).
fn eval_bit_flip(args: &EvalArgs, agent: &Agent) -> Result<()> {
    args.task.refuse("--agent")?;
    let n = agent.env_config().bits;
    if args.all_starts {
        bail!(
            "--all-starts: a bit-flip task of {n} bits has 4^{n} starts; sample them with \
             --episodes instead"
        );
    }
    let first = args.seed.unwrap_or(HOLDOUT_SEED_BASE);
    let seeds = holdout_seeds(Some(first), args.episodes as usize);
    let max_steps = args.max_steps.unwrap_or(agent.max_steps());
    let mut env = BitFlip::new(n).expect("validated when loaded");
    let optimal_mean_steps = seeds
        .iter()
        .map(|&s| {
            let start = env.reset(Some(s));
            (start.bits ^ start.goal).count_ones() as f64
        })
        .sum::<f64>()
        / seeds.len() as f64;
    let mut policy = Greedy::new(&agent.net, agent.mask_invalid_actions());
    let s = evaluate(&mut env, &mut policy, &seeds, max_steps);
    let gap = pickplace_rl::optimum::optimality_gap(s.mean_steps, optimal_mean_steps);
    let mut out = std::io::stdout().lock();
    if args.json {
        let mut v = serde_json::to_value(&s)?;
        v["optimal_mean_steps"] = optimal_mean_steps.into();
        v["optimality_gap"] = gap.into();
        v["max_steps"] = max_steps.into();
        v["first_seed"] = first.into();
        writeln!(out, "{v}")?;
        return Ok(());
    }
    let shown = args.agent.as_ref().expect("an agent").display();
    writeln!(
        out,
        "policy:              agent {shown} (episode {}), bit-flip with {n} bits",
        agent.meta.episode
    )?;
    writeln!(
        out,
        "starts:              {} held-out (reset seeds {first}..), at most {max_steps} steps",
        s.episodes
    )?;
    writeln!(out, "success rate:        {:.2} %", 100.0 * s.success_rate)?;
    writeln!(out, "mean return:         {:.3}", s.mean_return)?;
    writeln!(
        out,
        "mean steps:          {:.3} (successful: {:.3}; optimal {optimal_mean_steps:.3}: one per differing bit)",
        s.mean_steps, s.mean_steps_success
    )?;
    writeln!(
        out,
        "optimality gap:      {gap:.4} (mean steps, failures at the limit ÷ optimal mean steps)"
    )?;
    Ok(())
}
