//! cli: the last stage of the flow — `pickplace`'s argument parsing and wiring, nothing else.
//! Errors print as `error: ...` with their causes; bad input exits with code 2.

mod env_cmd;
mod sim;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Reinforcement-learning task planning for a pick-and-place arm (the MATLAB lesson, in Rust).
///
/// Positions and actions are 1-based as in the lesson: action 1 pick, 2 place, k >= 3 move to
/// location k-2; an object being carried has position 0.
#[derive(Parser)]
#[command(name = "pickplace", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Drive the environment over JSON lines on stdin/stdout.
    #[command(subcommand)]
    Env(env_cmd::EnvCommand),
    /// Run a policy in the environment and print ASCII frames with each step's reward.
    Sim(sim::SimArgs),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) => {
            let _ = err.print();
            return if err.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    let result = match cli.command {
        Command::Env(cmd) => env_cmd::run(cmd),
        Command::Sim(args) => sim::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => exit_for(&err),
    }
}

/// Bad input (a flag, a file, a value) exits with 2; a failing output stream with 1, except a
/// closed pipe (`pickplace sim | head`), which is a normal way to stop reading.
fn exit_for(err: &anyhow::Error) -> ExitCode {
    if let Some(io) = err.chain().find_map(|e| e.downcast_ref::<std::io::Error>()) {
        if io.kind() == std::io::ErrorKind::BrokenPipe {
            return ExitCode::SUCCESS;
        }
        eprintln!("error: {err:#}");
        return ExitCode::from(1);
    }
    eprintln!("error: {err:#}");
    ExitCode::from(2)
}
