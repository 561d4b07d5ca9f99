//! cli › plan: `pickplace plan`, the exact optimal plan from a state, with its frames.

use std::io::Write as _;

use anyhow::{Context, Result};
use clap::Args;

use crate::common::{StartArgs, TaskArgs};
use pickplace_rl::env::RewardKind;
use pickplace_rl::plan::{Objective, Planner};

#[derive(Args)]
pub struct PlanArgs {
    #[command(flatten)]
    task: TaskArgs,
    #[command(flatten)]
    start: StartArgs,
    /// What to optimise: steps (fewest) or return (largest undiscounted return).
    #[arg(long, value_enum, default_value_t = Objective::Steps)]
    objective: Objective,
    /// Reward function the return is counted with.
    #[arg(long, value_enum, default_value_t = RewardKind::Shaped)]
    reward: RewardKind,
    /// Most states the search may hold.
    #[arg(long, default_value_t = 5_000_000)]
    max_states: usize,
    /// Print one JSON object {"actions":[...],"steps":k,"return":r}.
    #[arg(long)]
    json: bool,
    /// Also write the plan as an animated GIF, one frame per state.
    #[arg(long)]
    gif: Option<std::path::PathBuf>,
    /// Frames per second of the GIF.
    #[arg(long, default_value_t = 2.0)]
    fps: f64,
}

pub fn run(args: PlanArgs) -> Result<()> {
    let task = args.task.task(None)?;
    let start = args.start.state(task)?;
    let planner = Planner {
        max_states: args.max_states,
        ..Planner::new(task, args.reward)
    };
    let plan = planner.plan(&start, args.objective)?;
    if let Some(path) = &args.gif {
        let frames: Vec<_> = plan
            .states
            .iter()
            .enumerate()
            .map(|(k, s)| (*s, k.checked_sub(1).map(|i| plan.rewards[i])))
            .collect();
        pickplace_rl::report::write_episode_gif(task, &frames, args.fps, path)
            .with_context(|| format!("writing the GIF {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    let mut out = std::io::stdout().lock();
    let numbers: Vec<usize> = plan.actions.iter().map(|a| a.number()).collect();
    if args.json {
        #[derive(serde::Serialize)]
        struct Reply<'a> {
            actions: &'a [usize],
            steps: usize,
            #[serde(rename = "return")]
            total: f64,
        }
        let reply = Reply {
            actions: &numbers,
            steps: plan.steps(),
            total: plan.total_return(),
        };
        writeln!(out, "{}", serde_json::to_string(&reply)?)?;
        return Ok(());
    }
    writeln!(
        out,
        "start {:?}\n{}",
        task.state_vec(&start),
        task.render(&start)
    )?;
    for (k, a) in plan.actions.iter().enumerate() {
        writeln!(
            out,
            "step {}: action {} ({a}) | reward {}",
            k + 1,
            a.number(),
            plan.rewards[k]
        )?;
        write!(out, "{}", task.render(&plan.states[k + 1]))?;
    }
    writeln!(
        out,
        "\n{:?}-optimal plan: {} steps, return {}, actions {numbers:?}",
        args.objective,
        plan.steps(),
        plan.total_return()
    )?;
    Ok(())
}
