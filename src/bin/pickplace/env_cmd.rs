//! cli › env: `pickplace env transition | serve`, the JSON-lines protocol over stdin/stdout.

use std::io::{self, BufWriter};

use anyhow::Result;
use clap::{Args, Subcommand};
use pickplace_rl::env::{RewardKind, Task};
use pickplace_rl::protocol::{self, Session};

#[derive(Subcommand)]
pub enum EnvCommand {
    /// Stateless: each line {"n":N,"m":M,"state":[...],"action":A} is answered with
    /// {"next_state":[...],"reward":R,"done":B}, as soon as it is read.
    Transition {
        /// Reward function: shaped (the lesson's RewardFunc) or sparse.
        #[arg(long, default_value = "shaped")]
        reward: RewardKind,
    },
    /// A session: {"cmd":"reset","seed":S}, {"cmd":"step","action":A}, {"cmd":"valid_actions"},
    /// {"cmd":"render"}, one JSON answer line each, as soon as it is read.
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
    #[arg(long, default_value = "shaped")]
    reward: RewardKind,
    /// Truncate episodes after this many steps (default: no limit).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    max_steps: Option<u32>,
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
            let mut session = Session::new(task, args.reward, args.max_steps);
            protocol::serve_lines(stdin, &mut stdout, |line| session.handle(line))?;
        }
    }
    Ok(())
}
