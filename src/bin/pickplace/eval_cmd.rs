//! cli › eval: `pickplace eval`, greedy evaluation of a saved agent (or of a planner) on
//! held-out or all starts, measured against the optimum — the arguments, parsed into the
//! library's [`EvalSpec`], and the report printed (a table, or `--json`).

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;

use crate::common::{SolverArgs, TaskArgs, choice};
use pickplace_rl::env::{Noise, RewardKind};
use pickplace_rl::eval::EvalSummary;
use pickplace_rl::experiment::evaluation::{
    EvalBody, EvalReport, EvalSpec, ExactSplit, Who, evaluate,
};
use pickplace_rl::optimum::split::{ExactPoint, Gap, GapSplit};
use pickplace_rl::optimum::{BestReturnSearch, ExactFigures, NoisyOptimumSummary, OptimumSummary};
use pickplace_rl::plan::Objective;
use pickplace_rl::stochastic::{ActionSet, PolicyKind};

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
    /// policy under the noise, where one table fits --max-transitions: every task up to (3,8),
    /// (4,12) under push or grasp noise alone; with --all-starts its exact figures, no
    /// sampling).
    #[arg(long, value_parser = choice::<PolicyKind>())]
    policy: Option<PolicyKind>,
    /// Planners only (an agent brings its own task).
    #[command(flatten)]
    task: TaskArgs,
    /// --planner only: what it optimises [default: steps].
    #[arg(long, value_parser = choice::<Objective>(), conflicts_with_all = ["agent", "policy"])]
    objective: Option<Objective>,
    /// Planners only: reward function [default: shaped].
    #[arg(long, value_parser = choice::<RewardKind>(), conflicts_with = "agent")]
    reward: Option<RewardKind>,
    /// The uncertain world to evaluate in, e.g. grasp=0.1,slip=0.05,move=0.1,push=0.02
    /// (default: the agent's own noise; none for planners); "none" evaluates a noisy agent
    /// without noise. Under noise the reference is the exact stochastic optimum where one table
    /// fits --max-transitions (solved one target tuple at a time), else none.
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
    /// Agents: skip their exact figures and gap split (every state reachable from the starts
    /// evaluated, no sampling; computed wherever the noise is fully observed and the tables fit).
    #[arg(long)]
    no_exact: bool,
    /// Without noise: most states each start's best-return search may hold (A* for the largest
    /// return, beside the gap's shortest plans); a start whose search needs more has its best
    /// return reported missing, and the evaluation goes on [default: 5000000].
    #[arg(long, value_name = "N", value_parser = crate::common::count, allow_negative_numbers = true)]
    best_return_states: Option<u64>,
    /// Without noise: skip the best-return optimum (the gap, from shortest plans, is kept).
    #[arg(long, conflicts_with = "best_return_states")]
    no_best_return: bool,
    #[command(flatten)]
    solver: SolverArgs,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// With --json: also list every start (state, steps, optimum, Q0, V*).
    #[arg(long, requires = "json")]
    per_start: bool,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let who = match (&args.agent, args.policy) {
        (Some(path), _) => {
            if args.task.objects.is_some() != args.task.locations.is_some() {
                bail!("--objects and --locations go together with --agent (another task size)");
            }
            Who::Agent(path.clone())
        }
        (None, Some(kind)) => Who::Policy(kind),
        (None, None) => Who::Planner(args.objective.unwrap_or_default()),
    };
    let task = match (&who, args.task.objects, args.task.locations) {
        (_, Some(n), Some(m)) => Some((n, m)),
        _ => None,
    };
    let report = evaluate(&EvalSpec {
        who,
        task,
        reward: args.reward,
        noise: args.noise.clone(),
        episodes: args.episodes,
        seed: args.seed,
        all_starts: args.all_starts,
        state: args.state.clone(),
        max_steps: args.max_steps,
        split: !args.no_exact,
        best_return: match (args.no_best_return, args.best_return_states) {
            (true, _) => BestReturnSearch::Off,
            (false, Some(n)) => BestReturnSearch::Within(usize::try_from(n).unwrap_or(usize::MAX)),
            (false, None) => BestReturnSearch::DEFAULT,
        },
        solver_limits: args.solver.limits(),
    })?;
    let mut out = std::io::stdout().lock();
    if args.json {
        writeln!(out, "{}", report.json(args.per_start)?)?;
        return Ok(());
    }
    print(&mut out, &report)
}

/// The report as a table.
fn print(out: &mut impl std::io::Write, report: &EvalReport) -> Result<()> {
    let head = &report.head;
    let max_steps = head.max_steps;
    match (head.task, head.bits) {
        (Some((n, m)), _) => writeln!(
            out,
            "policy:              {}, {n} object(s) on {m} locations",
            head.who
        )?,
        (None, Some(bits)) => writeln!(
            out,
            "policy:              {}, bit-flip with {bits} bits",
            head.who
        )?,
        (None, None) => writeln!(out, "policy:              {}", head.who)?,
    }
    let episodes = report.episodes();
    match (head.first_seed, &head.state) {
        (Some(first), Some(state)) => writeln!(
            out,
            "starts:              {episodes} episodes from the state {state:?} (noise of reset seeds {first}..), at most {max_steps} steps",
        )?,
        (Some(first), None) => writeln!(
            out,
            "starts:              {episodes} held-out (reset seeds {first}..), at most {max_steps} steps",
        )?,
        (None, _) => writeln!(
            out,
            "starts:              all {episodes} possible, weighted by reset probability, at most {max_steps} steps",
        )?,
    }
    print_body(out, report)?;
    match &report.split {
        ExactSplit::NotAsked => Ok(()),
        ExactSplit::Split(s) => print_split(out, s),
        ExactSplit::Unavailable(why) => {
            writeln!(
                out,
                "exact figures:       none ({why}); the figures above are sampled"
            )?;
            Ok(())
        }
    }
}

/// The agent's exact figures and its gap to the task optimum split in three.
fn print_split(out: &mut impl std::io::Write, s: &GapSplit) -> Result<()> {
    let actions = match s.actions {
        ActionSet::All => "every action",
        ActionSet::Valid => "the valid actions",
        ActionSet::ValidAndWait => "the valid actions and a wait",
    };
    writeln!(
        out,
        "exact figures:       every state reachable from the {} starts, no sampling",
        s.starts
    )?;
    let row = |out: &mut dyn std::io::Write, name: &str, p: &ExactPoint| {
        writeln!(
            out,
            "  {name:<46} {:>7} % success, {:>7.3} expected steps",
            percent2(p.success_rate),
            p.mean_steps
        )
    };
    row(out, "agent", &s.agent)?;
    row(out, "its objective's optimum", &s.objective_optimum)?;
    row(
        out,
        &format!("task optimum over {actions}"),
        &s.optimum_over_actions,
    )?;
    row(out, "task optimum", &s.task_optimum)?;
    writeln!(out, "  objective: {}", s.objective)?;
    let gap = |out: &mut dyn std::io::Write, name: &str, g: &Gap| {
        writeln!(
            out,
            "  {name:<46} {:>+7.2} points, {:>+7.3} steps",
            g.success_points, g.steps
        )
    };
    gap(out, "mask gap (the action set)", &s.mask_gap)?;
    gap(out, "objective gap (reward, γ, horizon)", &s.objective_gap)?;
    gap(out, "learning gap (the rest)", &s.learning_gap)?;
    Ok(())
}

/// The report's figures.
fn print_body(out: &mut impl std::io::Write, report: &EvalReport) -> Result<()> {
    let max_steps = report.head.max_steps;
    let sampled = matches!(report.split, ExactSplit::Split(_));
    match &report.body {
        EvalBody::NoiseFree {
            summary, optimum, ..
        } => print_noise_free(out, report, summary, optimum, max_steps),
        EvalBody::Noisy {
            noise,
            summary: s,
            optimum,
            no_reference,
            us_per_decision,
            replans_per_episode,
            ..
        } => {
            print_noisy(
                out,
                noise,
                s,
                optimum.as_ref(),
                no_reference.as_deref(),
                max_steps,
            )?;
            if sampled {
                writeln!(
                    out,
                    "                     (one sampled episode per start; exact figures below)"
                )?;
            }
            writeln!(
                out,
                "invalid-action rate: {:.2} %",
                100.0 * s.invalid_action_rate
            )?;
            writeln!(
                out,
                "decision time:       {us_per_decision:.2} µs per decision"
            )?;
            if let Some(r) = replans_per_episode {
                writeln!(out, "replans:             {r:.3} per episode")?;
            }
            if let Some(o) = optimum {
                print_q0(out, o.q0_mean, o.v_star_mean, o.q0_mean_abs_error)?;
            }
            Ok(())
        }
        EvalBody::Exact { noise, exact } => print_exact(out, noise, exact, max_steps),
        EvalBody::BitFlip {
            summary: s,
            optimal_mean_steps,
            optimality_gap,
        } => {
            writeln!(out, "success rate:        {:.2} %", 100.0 * s.success_rate)?;
            writeln!(out, "mean return:         {:.3}", s.mean_return)?;
            writeln!(
                out,
                "mean steps:          {:.3} (successful: {:.3}; optimal {optimal_mean_steps:.3}: one per differing bit)",
                s.mean_steps, s.mean_steps_success
            )?;
            writeln!(
                out,
                "optimality gap:      {optimality_gap:.4} (mean steps, failures at the limit ÷ optimal mean steps)"
            )?;
            Ok(())
        }
    }
}

/// Without noise: beside the planner's optimum.
fn print_noise_free(
    out: &mut impl std::io::Write,
    report: &EvalReport,
    s: &EvalSummary,
    opt: &OptimumSummary,
    max_steps: u32,
) -> Result<()> {
    writeln!(out, "success rate:        {:.2} %", 100.0 * s.success_rate)?;
    let spread = format!(
        "median {:.3}, min {:.3}, max {:.3}",
        s.median_return, s.min_return, s.max_return
    );
    match opt.optimal_mean_return {
        Some(best) => writeln!(
            out,
            "mean return:         {:.3} (best-return optimum {best:.3}; {spread})",
            s.mean_return
        )?,
        None => writeln!(out, "mean return:         {:.3} ({spread})", s.mean_return)?,
    }
    match (opt.optimal_return_missing, report.head.best_return) {
        (Some(k), BestReturnSearch::Within(bound)) if k > 0 => writeln!(
            out,
            "best-return optimum: missing for {k} of {} starts, whose searches needed more than \
             {bound} states (raise --best-return-states); the gap uses shortest plans",
            s.episodes
        )?,
        (None, _) => writeln!(
            out,
            "best-return optimum: not computed (--no-best-return); the gap uses shortest plans"
        )?,
        _ => {}
    }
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
    print_q0(out, opt.q0_mean, opt.v_star_mean, opt.q0_mean_abs_error)
}

/// Episode Q0 against V*, when both are known (agents).
fn print_q0(
    out: &mut impl std::io::Write,
    q0: Option<f64>,
    v_star: Option<f64>,
    error: Option<f64>,
) -> Result<()> {
    if let (Some(q0), Some(v)) = (q0, v_star) {
        writeln!(
            out,
            "Episode Q0:          mean {q0:.3} vs true V*(s0) {v:.3} (mean |Q0 − V*| {:.3})",
            error.unwrap_or(f64::NAN)
        )?;
    }
    Ok(())
}

/// The optimal policy's exact figures.
fn print_exact(
    out: &mut impl std::io::Write,
    noise: &Noise,
    exact: &ExactFigures,
    max_steps: u32,
) -> Result<()> {
    writeln!(out, "noise:               {noise}")?;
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
        "expected steps:      {:.4} (failures at {max_steps})",
        exact.mean_steps
    )?;
    Ok(())
}

/// Success, return and steps of a noisy evaluation, beside the stochastic optimum's.
fn print_noisy(
    out: &mut impl std::io::Write,
    noise: &Noise,
    s: &EvalSummary,
    optimum: Option<&NoisyOptimumSummary>,
    no_reference: Option<&str>,
    max_steps: u32,
) -> Result<()> {
    writeln!(out, "noise:               {noise}")?;
    let bound = if noise.has_sensor() {
        ", fully observed: an upper bound under sensor noise"
    } else {
        ""
    };
    match optimum {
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
            if let Some(e) = no_reference {
                writeln!(out, "optimum:             none ({e})")?;
            }
        }
    }
    Ok(())
}

/// A rate as a percentage with two decimals, rounded down (never 100.00 for less: the optimum
/// under noise often succeeds with 0.99999).
fn percent2(rate: f64) -> String {
    format!("{:.2}", (rate * 10_000.0 + 1e-9).floor() / 100.0)
}
