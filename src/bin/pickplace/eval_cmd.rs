//! cli › eval: `pickplace eval`, greedy evaluation of a saved agent (or of the optimal planner)
//! on held-out or all starts, measured against the optimum.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;

use crate::common::TaskArgs;
use pickplace_rl::config::EnvKind;
use pickplace_rl::env::{BitFlip, Encoding, Env, PickPlace, RewardKind};
use pickplace_rl::eval::{HOLDOUT_SEED_BASE, evaluate, holdout_seeds};
use pickplace_rl::optimum::{
    Critic, OptimumEvaluation, all_starts, evaluate_against_optimum, seeded_starts,
};
use pickplace_rl::plan::{Objective, Planner, PlannerPolicy};
use pickplace_rl::policy::Greedy;
use pickplace_rl::run::Agent;
use serde_json::json;

#[derive(Args)]
#[command(group(clap::ArgGroup::new("policy").required(true).args(["agent", "planner"])))]
pub struct EvalArgs {
    /// The agent: a run folder, its agent/ folder, or agent.safetensors.
    #[arg(long)]
    agent: Option<PathBuf>,
    /// Evaluate the optimal planner instead of an agent (needs --objects and --locations).
    #[arg(long)]
    planner: bool,
    /// Planner only (an agent brings its own task).
    #[command(flatten)]
    task: TaskArgs,
    /// Planner only: what it optimises [default: steps].
    #[arg(long, value_enum, conflicts_with = "agent")]
    objective: Option<Objective>,
    /// Planner only: reward function [default: shaped].
    #[arg(long, value_enum, conflicts_with = "agent")]
    reward: Option<RewardKind>,
    /// Number of held-out starts.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    episodes: u64,
    /// First reset seed; start i uses SEED + i (default 1000000000, never used in training).
    #[arg(long)]
    seed: Option<u64>,
    /// Run every start the reset can draw once, weighted by its probability: the exact
    /// success rate, with no sampling error ((1,3): 12 starts, (2,6): 2,520).
    #[arg(long, conflicts_with_all = ["episodes", "seed"])]
    all_starts: bool,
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
        return eval_bit_flip(&args, a);
    }
    // eval measures PickPlace agents against the planner.
    let mut env = match &agent {
        Some(a) => {
            args.task.refuse("--agent")?;
            if !a.env_config().noise.is_zero() {
                bail!(
                    "this agent was trained with noise ({}); eval measures agents against the \
                     noise-free optimum and does not take noise yet: `pickplace sim --agent ...` \
                     runs it under its noise, and its run's summary.json has its held-out figures",
                    a.env_config().noise
                );
            }
            a.pick_place()?
        }
        None => PickPlace::new(
            args.task.task(None)?,
            args.reward.unwrap_or_default(),
            Encoding::Raw,
        ),
    };
    let objective = args.objective.unwrap_or_default();
    let (task, reward) = (env.task, env.reward);
    let max_steps = args.max_steps.unwrap_or(match &agent {
        Some(a) => a.max_steps(),
        None => 10 * task.objects() as u32 + 10,
    });
    let planner = Planner::new(task, reward);
    let (starts, first_seed) = if args.all_starts {
        match all_starts(task, 200_000) {
            Some(s) => (s, None),
            None => bail!(
                "--all-starts: {} objects on {} locations have more than 200000 starts; sample \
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
    let OptimumEvaluation {
        summary: s,
        optimum: opt,
        starts: reports,
    } = match &agent {
        Some(a) => {
            let mut policy = Greedy::new(&a.net, a.mask_invalid_actions());
            let critic = Some(Critic {
                net: &a.net,
                mask_invalid: a.mask_invalid_actions(),
                discount: a.discount(),
            });
            evaluate_against_optimum(&mut env, &mut policy, &starts, max_steps, &planner, critic)?
        }
        None => {
            let mut policy = PlannerPolicy::new(planner.clone(), objective);
            evaluate_against_optimum(&mut env, &mut policy, &starts, max_steps, &planner, None)?
        }
    };
    let mut out = std::io::stdout().lock();
    if args.json {
        let mut v = serde_json::to_value(&s)?;
        let o = serde_json::to_value(&opt)?;
        for (k, x) in o.as_object().into_iter().flatten() {
            v[k] = x.clone();
        }
        v["max_steps"] = max_steps.into();
        v["all_starts"] = args.all_starts.into();
        v["first_seed"] = first_seed.map_or(serde_json::Value::Null, Into::into);
        if args.per_start {
            v["starts"] = json!(reports);
        }
        writeln!(out, "{v}")?;
        return Ok(());
    }
    let who = match &args.agent {
        Some(p) => format!(
            "agent {} (episode {})",
            p.display(),
            agent.as_ref().unwrap().meta.episode
        ),
        None => format!("optimal planner ({objective:?})"),
    };
    writeln!(
        out,
        "policy:              {who}, {} object(s) on {} locations",
        task.objects(),
        task.locations()
    )?;
    match first_seed {
        Some(first) => writeln!(
            out,
            "starts:              {} held-out (reset seeds {first}..), at most {max_steps} steps",
            s.episodes
        )?,
        None => writeln!(
            out,
            "starts:              all {} possible, weighted by reset probability, at most {max_steps} steps",
            s.episodes
        )?,
    }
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
