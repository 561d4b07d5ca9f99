//! cli › sim: `pickplace sim`, the lesson's simulation loop in the terminal — episodes of a
//! policy with an ASCII frame and the reward of every step.

use std::io::{self, BufWriter, Write};

use anyhow::Result;
use clap::Args;
use pickplace_rl::env::{Encoding, Env, PickPlace, RewardKind, Task, TimeLimit};
use pickplace_rl::seed;
use rand::Rng as _;

#[derive(Args)]
pub struct SimArgs {
    /// Number of objects N (>= 1).
    #[arg(long, default_value_t = 1)]
    objects: usize,
    /// Number of locations M (>= N + 1).
    #[arg(long, default_value_t = 3)]
    locations: usize,
    /// Episode i (from 0) starts from reset seed SEED + i; the random policy is seeded by SEED.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of episodes (the lesson's sim loop runs 10).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    episodes: u64,
    /// Steps per episode before truncation (the lesson's rlSimulationOptions(MaxSteps=15)).
    #[arg(long, default_value_t = 15, value_parser = clap::value_parser!(u32).range(1..))]
    max_steps: u32,
    /// Reward function: shaped (the lesson's RewardFunc) or sparse.
    #[arg(long, default_value = "shaped")]
    reward: RewardKind,
    /// Draw random actions among the valid ones only (default: among all M + 2 actions).
    #[arg(long)]
    valid_only: bool,
}

pub fn run(args: SimArgs) -> Result<()> {
    let task = Task::new(args.objects, args.locations)?;
    let base = PickPlace::new(task, args.reward, Encoding::Raw);
    let mut env = TimeLimit::new(base, args.max_steps);
    let mut policy_rng = seed::stream(args.seed, seed::Stream::Policy);
    let mut out = BufWriter::new(io::stdout().lock());
    let policy = if args.valid_only {
        "random valid actions"
    } else {
        "random actions"
    };
    writeln!(
        out,
        "{} object(s) on {} locations, {policy}, reward {}, at most {} steps\n",
        task.objects(),
        task.locations(),
        args.reward,
        args.max_steps
    )?;

    let (mut solved, mut total_return, mut total_steps) = (0u64, 0.0f64, 0u64);
    for i in 0..args.episodes {
        let reset_seed = args.seed.wrapping_add(i);
        let start = env.reset(Some(reset_seed));
        writeln!(
            out,
            "== Episode {}/{} (reset seed {reset_seed}) ==",
            i + 1,
            args.episodes
        )?;
        write!(out, "{}", task.render(&start))?;
        let mut episode_return = 0.0;
        loop {
            let action = if args.valid_only {
                let k = policy_rng.random_range(0..env.env.valid_action_count());
                env.env.nth_valid_action(k)
            } else {
                pickplace_rl::env::Action::from_index(
                    policy_rng.random_range(0..task.num_actions()),
                )
            };
            let step = env.step(action.index());
            episode_return += step.reward;
            writeln!(
                out,
                "\nstep {}: action {} ({action}) | reward {} | return {}",
                env.elapsed(),
                action.number(),
                step.reward,
                round(episode_return)
            )?;
            write!(out, "{}", task.render(&step.state))?;
            if step.terminated || step.truncated {
                let end = if step.terminated {
                    "solved"
                } else {
                    "truncated"
                };
                writeln!(
                    out,
                    "-> {end} after {} steps, return {}\n",
                    env.elapsed(),
                    round(episode_return)
                )?;
                solved += step.terminated as u64;
                break;
            }
        }
        total_return += episode_return;
        total_steps += env.elapsed() as u64;
    }
    let n = args.episodes as f64;
    writeln!(
        out,
        "{} episodes: {solved} solved ({:.0} %), mean return {:.3}, mean steps {:.2}",
        args.episodes,
        100.0 * solved as f64 / n,
        total_return / n,
        total_steps as f64 / n
    )?;
    out.flush()?;
    Ok(())
}

/// A return shown to 6 decimals without trailing zeros (sums of −0.01 terms pick up f64 noise).
fn round(x: f64) -> String {
    let s = format!("{x:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}
