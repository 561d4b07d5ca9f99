//! cli › plan: `pickplace plan`, the exact optimal plan from a state, with its frames; under
//! noise the exact optimal policy's first action and what it achieves.

use std::io::Write as _;

use anyhow::{Context, Result, bail};
use clap::Args;

use crate::common::{StartArgs, TaskArgs};
use pickplace_rl::config::TrainConfig;
use pickplace_rl::env::{Noise, RewardKind, State, Task};
use pickplace_rl::plan::{Objective, Planner};
use pickplace_rl::stochastic::StochasticSolver;

#[derive(Args)]
pub struct PlanArgs {
    #[command(flatten)]
    task: TaskArgs,
    #[command(flatten)]
    start: StartArgs,
    /// What to optimise: steps (fewest) or return (largest undiscounted return) [default:
    /// steps]. Not with --noise, whose optimum maximises the success probability within
    /// --max-steps, then minimises the expected steps.
    #[arg(long, value_parser = crate::common::choice::<Objective>())]
    objective: Option<Objective>,
    /// The uncertain world, e.g. grasp=0.1,slip=0.05,move=0.1,push=0.02: the exact optimal
    /// policy by value iteration (tasks up to (3,8) under any noise; larger ones when their
    /// table fits --max-transitions, else exit 2) — its first action, success probability
    /// within --max-steps, expected steps and return, and V* under --discount.
    #[arg(long)]
    noise: Option<Noise>,
    /// With --noise: the step limit T [default: 10·N + 10, as eval's].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    max_steps: Option<u32>,
    /// With --noise: the discount factor of V* [default: 0.99, the training default].
    #[arg(long)]
    discount: Option<f64>,
    /// With --noise: the exact solver's cap.
    #[command(flatten)]
    solver: crate::common::SolverArgs,
    /// Reward function the return is counted with.
    #[arg(long, value_parser = crate::common::choice::<RewardKind>(), default_value = "shaped")]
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
    if let Some(gif) = &args.gif {
        crate::common::existing_folder("--gif", gif)?;
    }
    let task = args.task.task(None)?;
    let start = args.start.state(task)?;
    if let Some(noise) = args.noise.clone().filter(|n| !n.is_zero()) {
        return plan_noisy(&args, task, &start, noise);
    }
    for (flag, given) in [
        ("--max-steps", args.max_steps.is_some()),
        ("--discount", args.discount.is_some()),
        ("--max-transitions", args.solver.max_transitions.is_some()),
    ] {
        if given {
            bail!(
                "{flag} applies with --noise only (a noise-free plan is A*'s: it has no step \
                 limit, discount or exact solver)"
            );
        }
    }
    let objective = args.objective.unwrap_or_default();
    let planner = Planner {
        max_states: args.max_states,
        ..Planner::new(task, args.reward)
    };
    let plan = planner.plan(&start, objective)?;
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
        objective,
        plan.steps(),
        plan.total_return()
    )?;
    Ok(())
}

/// Under noise: the value-iteration optimum from `start`.
fn plan_noisy(args: &PlanArgs, task: Task, start: &State, noise: Noise) -> Result<()> {
    for (flag, given) in [
        ("--objective", args.objective.is_some()),
        ("--gif", args.gif.is_some()),
    ] {
        if given {
            bail!(
                "{flag} does not apply with --noise: the optimum under noise is a policy, not a \
                 plan (`pickplace sim --policy optimal --noise ... --gif` draws its episodes)"
            );
        }
    }
    let horizon = args.max_steps.unwrap_or(10 * task.objects() as u32 + 10);
    let gamma = args
        .discount
        .unwrap_or(TrainConfig::default().agent.discount_factor);
    let solver =
        StochasticSolver::new(task, noise.clone(), args.reward)?.with_limits(args.solver.limits());
    let tables = solver.tables(std::slice::from_ref(start), horizon, Some(gamma))?;
    let solution = tables.get(start).expect("the start is on its table");
    let value = solution.value(start).expect("the start is on its table");
    let v_star = solution
        .optimal_value(start)
        .expect("solved with a discount");
    let first = solution.action(start, 0);
    let mut out = std::io::stdout().lock();
    if args.json {
        let reply = serde_json::json!({
            "first_action": first.map(|a| a.number()),
            "success_probability": value.success_probability,
            "expected_steps": value.expected_steps,
            "expected_return": value.expected_return,
            "optimal_value": v_star,
            "discount": gamma,
            "max_steps": horizon,
            "states": solution.states,
            "upper_bound": solution.upper_bound,
            "noise": noise.to_string(),
        });
        writeln!(out, "{reply}")?;
        return Ok(());
    }
    writeln!(
        out,
        "start {:?}\n{}",
        task.state_vec(start),
        task.render(start)
    )?;
    writeln!(out, "noise:               {noise}")?;
    writeln!(
        out,
        "optimal policy:      value iteration over {} reachable states, at most {horizon} steps{}",
        solution.states,
        if solution.upper_bound {
            " (fully observed: an upper bound under sensor noise)"
        } else {
            ""
        }
    )?;
    match first {
        Some(a) => writeln!(out, "first action:        {} ({a})", a.number())?,
        None => writeln!(out, "first action:        none (the start is solved)")?,
    }
    writeln!(out, "success probability: {:.6}", value.success_probability)?;
    writeln!(out, "expected steps:      {:.4}", value.expected_steps)?;
    writeln!(out, "expected return:     {:.4}", value.expected_return)?;
    writeln!(out, "{:<21}{v_star:.4}", format!("V*(s0), γ = {gamma}:"))?;
    Ok(())
}
