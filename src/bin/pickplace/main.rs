//! cli: the last stage of the flow — `pickplace`'s argument parsing and wiring, nothing else.
//! Errors print as `error: ...` with their causes; bad input exits with code 2.

mod bench_cmd;
mod common;
mod env_cmd;
mod eval_cmd;
mod experiment_cmd;
mod export_cmd;
mod monitor_cmd;
mod plan_cmd;
mod progress;
mod report_cmd;
mod sim;
mod train_cmd;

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
    #[command(
        after_help = "Examples:\n  echo '{\"n\":1,\"m\":3,\"state\":[1,0,2,3],\"action\":4}' | pickplace env transition\n  pickplace env serve --objects 2 --locations 6 --max-steps 45"
    )]
    Env(env_cmd::EnvCommand),
    /// Train a DQN agent (MATLAB's train with rlTrainingOptions and rlEvaluator).
    #[command(
        after_help = "Examples:\n  pickplace train --preset fast-2obj\n  pickplace train --preset lesson-2obj-her --seed 3 --out runs/her-3 --monitor\n  pickplace train --preset fast-1obj --print-config > my.toml && pickplace train --config my.toml\n  pickplace train --resume runs/fast-2obj                   (after a crash or Ctrl-C)\n  pickplace train --resume runs/fast-2obj --episodes 20000  (train a finished run on)"
    )]
    Train(train_cmd::TrainArgs),
    /// Evaluate a trained agent (or the planner) on held-out or all starts against the optimum.
    #[command(
        after_help = "Examples:\n  pickplace eval --agent runs/fast-2obj\n  pickplace eval --agent runs/fast-2obj --all-starts --json\n  pickplace eval --planner --objects 2 --locations 6 --all-starts"
    )]
    Eval(eval_cmd::EvalArgs),
    /// The exact optimal plan from a state (fewest steps or best return).
    #[command(
        after_help = "Examples:\n  pickplace plan --objects 2 --locations 6 --state 1,0,2,3,3,2 --json\n  pickplace plan --objects 3 --locations 8 --seed 7 --objective return --gif plan.gif"
    )]
    Plan(plan_cmd::PlanArgs),
    /// Run a random or trained policy and print ASCII frames with each step's reward.
    #[command(
        after_help = "Examples:\n  pickplace sim --objects 2 --locations 6 --valid-only\n  pickplace sim --agent runs/fast-2obj --episodes 3 --gif episodes.gif\n  pickplace sim --planner --objects 2 --locations 6 --noise grasp=0.1,move=0.1"
    )]
    Sim(sim::SimArgs),
    /// Run the README's experiments (the lesson's DQN-vs-HER claim, the HER bit-flip result).
    #[command(subcommand)]
    #[command(
        after_help = "Examples:\n  pickplace experiment lesson-claim --settings fast --seeds 5\n  pickplace experiment bit-flip --bits 5,10 --seeds 3\n  pickplace experiment seeds --preset fast-3obj --seeds 0-4\n  pickplace experiment scale --presets fast-1obj,fast-2obj,fast-3obj --seeds 5,5,2"
    )]
    Experiment(experiment_cmd::ExperimentCommand),
    /// Write a trained agent's critic as ONNX (Q-values and the greedy action; for MATLAB and
    /// any ONNX runtime).
    #[command(
        after_help = "Examples:\n  pickplace export runs/fast-2obj --onnx fast-2obj.onnx\n  pickplace export runs/fast-2obj --onnx critic.onnx --state-vector --q-only   (for MATLAB's importNetworkFromONNX)\n  pickplace export runs/fast-2obj --onnx policy.onnx --state-vector          (state vector in, the agent's action out)"
    )]
    Export(export_cmd::ExportArgs),
    /// Draw training-progress figures from run folders (PNG or SVG).
    #[command(
        after_help = "Examples:\n  pickplace plot runs/fast-2obj\n  pickplace plot runs/a runs/b runs/c --x steps --out compare.svg"
    )]
    Plot(report_cmd::PlotArgs),
    /// Draw one environment frame as the lesson's plot(env) does (PNG or SVG).
    #[command(
        after_help = "Examples:\n  pickplace render --objects 2 --locations 6 --state 1,0,2,3,1,2 --out frame.png\n  pickplace render --objects 3 --locations 8 --seed 4 --out start.svg"
    )]
    Render(report_cmd::RenderArgs),
    /// Show finished runs in the training monitor's web page, side by side (127.0.0.1 only).
    #[command(
        after_help = "Examples:\n  pickplace monitor runs/fast-2obj\n  pickplace monitor runs/fast-2obj runs/fast-2obj-2 --port 8080"
    )]
    Monitor(monitor_cmd::MonitorArgs),
    /// Measure the hot path on this machine (env steps/s, update µs, greedy-action µs).
    #[command(after_help = "Examples:\n  pickplace bench\n  pickplace bench --simd avx2")]
    Bench(bench_cmd::BenchArgs),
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
        Command::Train(args) => train_cmd::run(args),
        Command::Eval(args) => eval_cmd::run(args),
        Command::Plan(args) => plan_cmd::run(args),
        Command::Sim(args) => sim::run(args),
        Command::Bench(args) => bench_cmd::run(args),
        Command::Export(args) => export_cmd::run(args),
        Command::Plot(args) => report_cmd::plot(args),
        Command::Render(args) => report_cmd::render(args),
        Command::Experiment(cmd) => experiment_cmd::run(cmd),
        Command::Monitor(args) => monitor_cmd::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => exit_for(&err),
    }
}

/// A run stopped by a signal: its files were saved, and the process exits with 130.
#[derive(Debug, thiserror::Error)]
#[error("interrupted: {saved}")]
pub struct Interrupted {
    /// What was saved, and where.
    pub saved: String,
}

/// A run that failed while running (e.g. training diverged): exit code 1.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Failed(pub String);

/// A failure to write a run's files exits with 1; a closed pipe (`pickplace sim | head`) is a
/// normal way to stop reading and exits with 0; everything else is bad input (a flag, a config,
/// a checkpoint, a value) and exits with 2.
fn exit_for(err: &anyhow::Error) -> ExitCode {
    let broken_pipe = err
        .chain()
        .filter_map(|e| e.downcast_ref::<std::io::Error>())
        .any(|io| io.kind() == std::io::ErrorKind::BrokenPipe);
    if broken_pipe {
        return ExitCode::SUCCESS;
    }
    if let Some(i) = err.downcast_ref::<Interrupted>() {
        eprintln!("{i}");
        return ExitCode::from(130);
    }
    eprintln!("error: {err:#}");
    // A run folder that cannot be created or locked (read-only, or under a file) is a file
    // that could not be written, as the exit-code table says.
    use pickplace_rl::run::{LockError, PrepareError};
    let unwritable_folder = |e: &(dyn std::error::Error + 'static)| {
        matches!(e.downcast_ref::<LockError>(), Some(LockError::Io { .. }))
            || matches!(
                e.downcast_ref::<PrepareError>(),
                Some(PrepareError::Lock(LockError::Io { .. }))
            )
    };
    if err.chain().any(|e| {
        e.is::<pickplace_rl::error::WriteError>() || e.is::<Failed>() || unwritable_folder(e)
    }) {
        ExitCode::from(1)
    } else {
        ExitCode::from(2)
    }
}
