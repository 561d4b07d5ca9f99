//! cli › plan: `pickplace plan`, the exact optimal plan from a state, with its frames.

use std::io::Write as _;

use anyhow::{Context, Result};
use clap::Args;
use pickplace_rl::env::{Encoding, Env, PickPlace, RewardKind, Task};
use pickplace_rl::plan::{Objective, Planner};

#[derive(Args)]
pub struct PlanArgs {
    /// Number of objects N.
    #[arg(long)]
    objects: usize,
    /// Number of locations M.
    #[arg(long)]
    locations: usize,
    /// The start as the lesson's state vector, e.g. 1,0,2,3,3,2 for (2,6).
    #[arg(
        long,
        conflicts_with = "seed",
        required_unless_present = "seed",
        value_delimiter = ',',
        allow_negative_numbers = true
    )]
    state: Vec<i64>,
    /// Plan from the start this reset seed gives instead.
    #[arg(long)]
    seed: Option<u64>,
    /// What to optimise: steps (fewest) or return (largest undiscounted return).
    #[arg(long, default_value = "steps")]
    objective: Objective,
    /// Reward function the return is counted with (shaped or sparse).
    #[arg(long, default_value = "shaped")]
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
    let task = Task::new(args.objects, args.locations)?;
    let start = match args.seed {
        Some(seed) => PickPlace::new(task, args.reward, Encoding::Raw).reset(Some(seed)),
        None => task
            .state_from_slice(&args.state)
            .with_context(|| format!("--state {:?}", args.state))?,
    };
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
