//! cli › sim: `pickplace sim`, the lesson's simulation loop in the terminal — episodes of a
//! random or trained policy with an ASCII frame and the reward of every step.

use std::io::{self, BufWriter, IsTerminal, Write};
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use crate::common::TaskArgs;
use pickplace_rl::config::EnvKind;
use pickplace_rl::env::{Action, BitFlip, Encoding, Noise, PickPlace, RewardKind, State, Task};
use pickplace_rl::eval::{EpisodeResult, StepInfo, run_episode};
use pickplace_rl::plan::{Objective, Planner, PlannerPolicy};
use pickplace_rl::policy::{Policy, Random};
use pickplace_rl::run::{Agent, write_atomic};
use pickplace_rl::seed;
use pickplace_rl::stochastic::{PlanningPolicy, PolicyKind, StochasticSolver};

#[derive(Args)]
pub struct SimArgs {
    /// A trained agent (a run folder, its agent/ folder, or agent.safetensors); without one the
    /// policy is random.
    #[arg(long)]
    agent: Option<PathBuf>,
    /// Run the optimal planner instead of a random policy.
    #[arg(long, conflicts_with = "agent")]
    planner: bool,
    /// Planner only: what it optimises [default: steps].
    #[arg(long, value_parser = crate::common::choice::<Objective>(), requires = "planner")]
    objective: Option<Objective>,
    /// Run a planning policy under the noise: open-loop (plan once with A*, execute blindly),
    /// replan (A* again whenever the observation departs from the plan) or optimal (the exact
    /// value-iteration policy of the noisy task, where one table fits --max-transitions).
    #[arg(long, value_parser = crate::common::choice::<PolicyKind>(), conflicts_with_all = ["agent", "planner"])]
    policy: Option<PolicyKind>,
    /// The task without an agent [default: 1 object, 3 locations]; an agent brings its own.
    #[command(flatten)]
    task: TaskArgs,
    /// Episode i (from 0) starts from reset seed SEED + i; a random policy is seeded by SEED.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of episodes (the lesson's sim loop runs 10).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    episodes: u64,
    /// Steps per episode before truncation [default: the agent's training limit; otherwise 15,
    /// the lesson's rlSimulationOptions(MaxSteps=15)].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    max_steps: Option<u32>,
    /// Reward function: shaped (the lesson's RewardFunc) or sparse (default: shaped, or the
    /// agent's).
    #[arg(long, value_parser = crate::common::choice::<RewardKind>())]
    reward: Option<RewardKind>,
    /// The uncertain world, e.g. grasp=0.1,slip=0.05,move=0.1,push=0.02,sensor=0.05 (default:
    /// none, or the agent's); "none" runs an agent trained with noise without it.
    #[arg(long)]
    noise: Option<Noise>,
    /// Random policy only: draw among the valid actions (default: among all M + 2 actions).
    #[arg(long, conflicts_with_all = ["agent", "planner", "policy"])]
    valid_only: bool,
    /// Also write every step as a JSON line to this file.
    #[arg(long)]
    trajectories: Option<PathBuf>,
    /// Also write the episodes as an animated GIF, one frame per state (the lesson's figure).
    #[arg(long)]
    gif: Option<PathBuf>,
    /// Frames per second of the GIF and of the terminal animation.
    #[arg(long, default_value_t = 2.0)]
    fps: f64,
    /// Print the frames one after another even on a terminal (no in-place animation).
    #[arg(long)]
    no_animation: bool,
    /// --policy optimal: the exact solver's cap.
    #[command(flatten)]
    solver: crate::common::SolverArgs,
}

pub fn run(args: SimArgs) -> Result<()> {
    for (flag, out) in [("--gif", &args.gif), ("--trajectories", &args.trajectories)] {
        if let Some(path) = out {
            crate::common::existing_folder(flag, path)?;
        }
    }
    let agent = args.agent.as_deref().map(Agent::load).transpose()?;
    if let Some(a) = agent
        .as_ref()
        .filter(|a| a.env_config().kind == EnvKind::BitFlip)
    {
        return sim_bit_flip(&args, a);
    }
    let env = match &agent {
        Some(agent) => {
            args.task.refuse("--agent")?;
            let mut env = agent.pick_place()?;
            env.reward = args.reward.unwrap_or(env.reward);
            match &args.noise {
                Some(noise) => {
                    PickPlace::with_noise(env.task, env.reward, env.encoding, noise.clone())?
                }
                None => env,
            }
        }
        None => {
            let task = args.task.task(Some((1, 3)))?;
            let noise = args.noise.clone().unwrap_or_default();
            PickPlace::with_noise(task, args.reward.unwrap_or_default(), Encoding::Raw, noise)?
        }
    };
    let max_steps = max_steps_or_lesson(&args);
    let policy_name = match (&agent, args.planner, args.policy, args.valid_only) {
        (Some(_), ..) => format!("greedy agent {}", args.agent.as_ref().unwrap().display()),
        (None, true, ..) => format!("optimal planner ({:?})", args.objective.unwrap_or_default()),
        (None, false, Some(kind), _) => format!("{} policy", kind.name()),
        (None, false, None, true) => "random valid actions".into(),
        (None, false, None, false) => "random actions".into(),
    };
    match &agent {
        Some(agent) => {
            let mut policy = agent.reading_policy(&env);
            let max_steps = args.max_steps.unwrap_or(agent.max_steps());
            simulate(&args, env, &mut policy, &policy_name, max_steps)
        }
        None if args.planner => {
            let planner = Planner::new(env.task, env.reward);
            let mut policy = PlannerPolicy::new(planner, args.objective.unwrap_or_default());
            simulate(&args, env, &mut policy, &policy_name, max_steps)
        }
        None if args.policy.is_some() => {
            let solver = StochasticSolver::new(env.task, env.noise().clone(), env.reward)?
                .with_limits(args.solver.limits());
            let kind = args.policy.expect("checked");
            let mut policy = PlanningPolicy::new(kind, solver, max_steps)?;
            simulate(&args, env, &mut policy, &policy_name, max_steps)
        }
        None => {
            let mut policy = Random::new(
                seed::stream(args.seed, seed::Stream::Policy),
                args.valid_only,
            );
            simulate(&args, env, &mut policy, &policy_name, max_steps)
        }
    }
}

/// Runs the episodes of `policy` (named `name` in the header), printing each one's frames and
/// result and a closing summary, then writes the GIF and trajectories asked for.
fn simulate(
    args: &SimArgs,
    mut env: PickPlace,
    policy: &mut impl Policy<PickPlace>,
    name: &str,
    max_steps: u32,
) -> Result<()> {
    let task = env.task;
    if !(args.fps > 0.0 && args.fps <= 50.0) {
        bail!(
            "--fps {}: expected a number of frames per second above 0 and at most 50",
            args.fps
        );
    }
    let animate = !args.no_animation && io::stdout().is_terminal();
    let mut out = BufWriter::new(io::stdout().lock());
    let mut recording = Recording::default();
    writeln!(
        out,
        "{} object(s) on {} locations, {name}, reward {}, at most {} steps\n",
        task.objects(),
        task.locations(),
        env.reward,
        max_steps
    )?;
    let (mut solved, mut total_return, mut total_steps) = (0u64, 0.0f64, 0u64);
    for i in 0..args.episodes {
        let episode = EpisodeId {
            number: i + 1,
            of: args.episodes,
            reset_seed: args.seed.wrapping_add(i),
        };
        writeln!(out, "{}", episode.heading())?;
        let recorded = record_episode(args, &mut env, policy, max_steps, &episode, &mut recording);
        print_frames(&mut out, args.fps, &episode, &recorded.frames, animate)?;
        let result = recorded.result;
        let end = if result.success {
            "solved"
        } else {
            "truncated"
        };
        writeln!(
            out,
            "-> {end} after {} steps, return {}\n",
            result.steps,
            round(result.reward)
        )?;
        solved += result.success as u64;
        total_return += result.reward;
        total_steps += result.steps as u64;
    }
    let n = args.episodes as f64;
    writeln!(
        out,
        "{} episode(s): {solved} solved ({:.0} %), mean return {:.3}, mean steps {:.2}",
        args.episodes,
        100.0 * solved as f64 / n,
        total_return / n,
        total_steps as f64 / n
    )?;
    out.flush()?;
    write_recording(args, task, &recording)
}

/// Which episode of a simulation this is.
struct EpisodeId {
    /// 1-based.
    number: u64,
    /// Episodes in all.
    of: u64,
    reset_seed: u64,
}

impl EpisodeId {
    /// "== Episode 1/10 (reset seed 0) ==".
    fn heading(&self) -> String {
        format!(
            "== Episode {}/{} (reset seed {}) ==",
            self.number, self.of, self.reset_seed
        )
    }
}

/// What a simulation keeps of every episode for the files it writes: the GIF's frames (each
/// true state and the reward that led to it) and the trajectories' JSON lines.
#[derive(Default)]
struct Recording {
    gif_frames: Vec<(State, Option<f64>)>,
    lines: String,
}

/// One episode as played: its (caption, frame) per state, the start first, and its result.
struct RecordedEpisode {
    frames: Vec<(String, String)>,
    result: EpisodeResult,
}

/// Plays `episode` with `policy`, captioning a frame of every state and adding its GIF frames
/// and (with `--trajectories`) its JSON lines to `recording`.
fn record_episode(
    args: &SimArgs,
    env: &mut PickPlace,
    policy: &mut impl Policy<PickPlace>,
    max_steps: u32,
    episode: &EpisodeId,
    recording: &mut Recording,
) -> RecordedEpisode {
    let task = env.task;
    let sensor = env.noise().has_sensor();
    let mut episode_return = 0.0;
    let mut frames: Vec<(String, String)> = Vec::new();
    // Under sensor noise a frame shows the observation, then the true state if it differs.
    let frame = |obs: &State, truth: &State| {
        let mut f = task.render(obs);
        if obs != truth {
            f.push_str(&format!(
                "true state (not observed):\n{}",
                task.render(truth)
            ));
        }
        f
    };
    let on_step = |info: StepInfo<'_, _>| {
        if info.t == 1 {
            frames.push(("start".into(), frame(info.state, &info.true_state)));
            recording.gif_frames.push((info.true_state, None));
        }
        episode_return += info.step.reward;
        let action = Action::from_index(info.action);
        let caption = format!(
            "step {}: action {} ({action}) | reward {} | return {}",
            info.t,
            action.number(),
            info.step.reward,
            round(episode_return)
        );
        frames.push((caption, frame(&info.step.state, &info.true_next)));
        recording
            .gif_frames
            .push((info.true_next, Some(info.step.reward)));
        if args.trajectories.is_some() {
            let line = trajectory_line(task, sensor, episode, &info);
            recording.lines.push_str(&line.to_string());
            recording.lines.push('\n');
        }
    };
    let result = run_episode(env, policy, episode.reset_seed, max_steps, on_step);
    RecordedEpisode { frames, result }
}

/// The JSON line of one step for `--trajectories`; under sensor noise with the true states.
fn trajectory_line(
    task: Task,
    sensor: bool,
    episode: &EpisodeId,
    info: &StepInfo<'_, State>,
) -> serde_json::Value {
    let action = Action::from_index(info.action);
    let line = serde_json::json!({
        "episode": episode.number, "seed": episode.reset_seed, "t": info.t,
        "state": task.state_vec(info.state), "action": action.number(),
        "reward": info.step.reward, "next_state": task.state_vec(&info.step.state),
        "terminated": info.step.terminated, "truncated": info.step.truncated,
    });
    let mut line = line;
    if sensor {
        line["true_state"] = task.state_vec(&info.true_state).into();
        line["true_next_state"] = task.state_vec(&info.true_next).into();
    }
    line
}

/// Prints an episode's (caption, frame) pairs: one after another, or when `animate` redrawn
/// in place under the episode's heading, `fps` a second.
fn print_frames(
    out: &mut impl Write,
    fps: f64,
    episode: &EpisodeId,
    frames: &[(String, String)],
    animate: bool,
) -> Result<()> {
    for (k, (caption, frame)) in frames.iter().enumerate() {
        if animate {
            // Redraw in place: cursor home, clear the screen.
            writeln!(out, "\x1b[H\x1b[2J{}", episode.heading())?;
        } else if k > 0 {
            writeln!(out)?;
        }
        write!(out, "{caption}\n{frame}")?;
        if animate {
            out.flush()?;
            std::thread::sleep(std::time::Duration::from_secs_f64(1.0 / fps));
        }
    }
    Ok(())
}

/// Writes the GIF (`--gif`) and the trajectories (`--trajectories`) of the simulation.
fn write_recording(args: &SimArgs, task: Task, recording: &Recording) -> Result<()> {
    if let Some(path) = &args.gif {
        pickplace_rl::report::write_episode_gif(task, &recording.gif_frames, args.fps, path)
            .with_context(|| format!("writing the GIF {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(path) = &args.trajectories {
        write_atomic(path, recording.lines.as_bytes()).context("writing the trajectories")?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// The step limit without an agent: `--max-steps`, or the lesson's 15.
fn max_steps_or_lesson(args: &SimArgs) -> u32 {
    args.max_steps.unwrap_or(15)
}

/// A return shown to 6 decimals without trailing zeros (sums of −0.01 terms pick up f64 noise).
pub fn round(x: f64) -> String {
    let s = format!("{x:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

/// A bit-flip agent's episodes, one line per step: the flipped bit, the bits, the goal.
fn sim_bit_flip(args: &SimArgs, agent: &Agent) -> Result<()> {
    args.task.refuse("--agent")?;
    for (flag, given) in [
        ("--gif", args.gif.is_some()),
        ("--noise", args.noise.is_some()),
        ("--reward", args.reward.is_some()),
    ] {
        if given {
            bail!("{flag} does not apply to a bit-flip agent");
        }
    }
    let n = agent.env_config().bits;
    let mut env = BitFlip::new(n).expect("validated when loaded");
    let max_steps = args.max_steps.unwrap_or(agent.max_steps());
    let show = |x: u64| -> String {
        (0..n)
            .map(|i| if x >> i & 1 == 1 { '1' } else { '0' })
            .collect()
    };
    let mut out = BufWriter::new(io::stdout().lock());
    let mut policy = agent.policy();
    let (mut solved, mut lines) = (0u64, String::new());
    writeln!(
        out,
        "bit-flip with {n} bits, greedy agent {}, at most {max_steps} steps (bit i is character i)\n",
        args.agent.as_ref().expect("an agent").display()
    )?;
    for i in 0..args.episodes {
        let reset_seed = args.seed.wrapping_add(i);
        writeln!(
            out,
            "== Episode {}/{} (reset seed {reset_seed}) ==",
            i + 1,
            args.episodes
        )?;
        let mut text = String::new();
        let result = run_episode(&mut env, &mut policy, reset_seed, max_steps, |info| {
            if info.t == 1 {
                text.push_str(&format!(
                    "start:    bits {} | goal {}\n",
                    show(info.state.bits),
                    show(info.state.goal)
                ));
            }
            text.push_str(&format!(
                "step {:>3}: flip {:>2} | bits {} | reward {}\n",
                info.t,
                info.action,
                show(info.step.state.bits),
                info.step.reward
            ));
            if args.trajectories.is_some() {
                let line = serde_json::json!({
                    "episode": i + 1, "seed": reset_seed, "t": info.t,
                    "bits": show(info.state.bits), "goal": show(info.state.goal),
                    "action": info.action, "reward": info.step.reward,
                    "next_bits": show(info.step.state.bits),
                    "terminated": info.step.terminated, "truncated": info.step.truncated,
                });
                lines.push_str(&line.to_string());
                lines.push('\n');
            }
        });
        let end = if result.success {
            "solved"
        } else {
            "truncated"
        };
        writeln!(out, "{text}-> {end} after {} steps\n", result.steps)?;
        solved += result.success as u64;
    }
    writeln!(
        out,
        "{} episode(s): {solved} solved ({:.0} %)",
        args.episodes,
        100.0 * solved as f64 / args.episodes as f64
    )?;
    out.flush()?;
    if let Some(path) = &args.trajectories {
        write_atomic(path, lines.as_bytes()).context("writing the trajectories")?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
