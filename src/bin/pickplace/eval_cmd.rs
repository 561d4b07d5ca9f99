//! cli › eval: `pickplace eval`, greedy evaluation of a saved agent on held-out starts.

use std::path::PathBuf;

use std::io::Write as _;

use anyhow::Result;
use clap::Args;
use pickplace_rl::eval::{HOLDOUT_SEED_BASE, evaluate, holdout_seeds};
use pickplace_rl::policy::Greedy;
use pickplace_rl::run::Agent;

#[derive(Args)]
pub struct EvalArgs {
    /// The agent: a run folder, its agent/ folder, or agent.safetensors.
    #[arg(long)]
    agent: PathBuf,
    /// Number of held-out starts.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..))]
    episodes: u64,
    /// First reset seed; start i uses SEED + i (default 1000000000, never used in training).
    #[arg(long)]
    seed: Option<u64>,
    /// Step limit per episode (default: the agent's max_steps_per_episode).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    max_steps: Option<u32>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let agent = Agent::load(&args.agent)?;
    let max_steps = args.max_steps.unwrap_or(agent.meta.max_steps_per_episode);
    let mut env = agent.env();
    let mut policy = Greedy::new(&agent.net, agent.meta.mask_invalid_actions);
    let seeds = holdout_seeds(args.seed, args.episodes as usize);
    let s = evaluate(&mut env, &mut policy, &seeds, max_steps);
    if args.json {
        let mut v = serde_json::to_value(&s)?;
        v["first_seed"] = args.seed.unwrap_or(HOLDOUT_SEED_BASE).into();
        v["max_steps"] = max_steps.into();
        writeln!(std::io::stdout(), "{v}")?;
    } else {
        let task = agent.task();
        writeln!(
            std::io::stdout(),
            "agent:               {} ({} object(s), {} locations, episode {})",
            args.agent.display(),
            task.objects(),
            task.locations(),
            agent.meta.episode
        )?;
        writeln!(
            std::io::stdout(),
            "held-out starts:     {} (reset seeds {}..), at most {max_steps} steps",
            s.episodes,
            seeds[0]
        )?;
        writeln!(
            std::io::stdout(),
            "success rate:        {:.1} %",
            100.0 * s.success_rate
        )?;
        writeln!(
            std::io::stdout(),
            "mean return:         {:.3} (median {:.3}, min {:.3}, max {:.3})",
            s.mean_return,
            s.median_return,
            s.min_return,
            s.max_return
        )?;
        writeln!(
            std::io::stdout(),
            "mean steps:          {:.2} (successful episodes: {:.2})",
            s.mean_steps,
            s.mean_steps_success
        )?;
        writeln!(
            std::io::stdout(),
            "invalid-action rate: {:.2} %",
            100.0 * s.invalid_action_rate
        )?;
    }
    Ok(())
}
