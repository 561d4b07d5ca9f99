//! cli › env: `pickplace env transition | serve`, the JSON-lines protocol over stdin/stdout.

use std::io::{self, BufWriter};

use anyhow::Result;
use clap::{Args, Subcommand};
use pickplace_rl::env::{Noise, RewardKind, Task};
use pickplace_rl::protocol::{self, Session};

#[derive(Subcommand)]
pub enum EnvCommand {
    /// Stateless: each line {"n":N,"m":M,"state":[...],"action":A} is answered with
    /// {"next_state":[...],"reward":R,"done":B}, as soon as it is read.
    Transition {
        /// Reward function: shaped (the lesson's RewardFunc) or sparse.
        #[arg(long, value_parser = crate::common::choice::<RewardKind>(), default_value = "shaped")]
        reward: RewardKind,
    },
    /// A session: {"cmd":"reset","seed":S}, {"cmd":"step","action":A}, {"cmd":"valid_actions"},
    /// {"cmd":"render"}, and for the noise model {"cmd":"true_state"},
    /// {"cmd":"outcomes","action":A[,"state":[...]]}, {"cmd":"observations"[,"state":[...]]};
    /// one JSON answer line each, as soon as it is read.
    Serve(ServeArgs),
}

#[derive(Args)]
pub struct ServeArgs {
    /// Number of objects N (>= 1).
    #[arg(long)]
    objects: usize,
    /// Number of locations M (>= N + 1).
    #[arg(long)]
    locations: usize,
    /// Reward function: shaped (the lesson's RewardFunc) or sparse.
    #[arg(long, value_parser = crate::common::choice::<RewardKind>(), default_value = "shaped")]
    reward: RewardKind,
    /// Truncate episodes after this many steps (default: no limit).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    max_steps: Option<u32>,
    /// The uncertain world, e.g. grasp=0.1,slip=0.05,move=0.1,push=0.02,sensor=0.05: reset and
    /// step answer observations; true_state, outcomes and observations expose the model.
    #[arg(long)]
    noise: Option<Noise>,
}

pub fn run(cmd: EnvCommand) -> Result<()> {
    let stdin = io::stdin().lock();
    // Answers are flushed whenever the protocol waits for input (see `serve_lines`); the buffer
    // only batches the answers to a piped batch.
    let mut stdout = BufWriter::with_capacity(64 * 1024, io::stdout().lock());
    match cmd {
        EnvCommand::Transition { reward } => {
            protocol::serve_lines(stdin, &mut stdout, |line| {
                protocol::transition_line(line, reward)
            })?;
        }
        EnvCommand::Serve(args) => {
            let task = Task::new(args.objects, args.locations)?;
            let noise = args.noise.unwrap_or_default();
            let mut session = Session::with_noise(task, args.reward, args.max_steps, noise)?;
            protocol::serve_lines(stdin, &mut stdout, |line| session.handle(line))?;
        }
    }
    Ok(())
}
