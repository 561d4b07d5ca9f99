//! cli › export: `pickplace export RUN --onnx FILE` — a trained agent's critic as an ONNX
//! file (`pickplace_rl::export`), its inputs and outputs printed.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use crate::common::existing_folder;
use pickplace_rl::export::{ExportError, OnnxOptions, write_onnx};
use pickplace_rl::run::Agent;

#[derive(Args)]
pub struct ExportArgs {
    /// The agent: a run folder (its agent/), agent/, agent-final/, saved/episode-K/ or an
    /// agent.safetensors file.
    run: PathBuf,
    /// The ONNX file to write, in an existing folder (replaced atomically if it exists).
    #[arg(long, value_name = "FILE")]
    onnx: PathBuf,
    /// Read the lesson's state vector (`state`, 2 + 2N values) and encode it in the graph,
    /// instead of the agent's encoded observation; a time-aware agent's graph also reads
    /// `steps_taken` (the 0-based step index). Without --mask, `action` then follows the
    /// agent's own mask, computed from the state.
    #[arg(long)]
    state_vector: bool,
    /// Add the input `mask` ([batch, actions], 1 allowed / 0 not) that `action` picks among.
    #[arg(long)]
    mask: bool,
    /// Only the `q_values` output (no `action`): one input, one output, the critic MATLAB's
    /// rlVectorQValueFunction takes.
    #[arg(long)]
    q_only: bool,
}

pub fn run(args: ExportArgs) -> Result<()> {
    existing_folder("--onnx", &args.onnx)?;
    if args.onnx.is_dir() {
        bail!(
            "--onnx {}: a folder, expected a file to write (e.g. {})",
            args.onnx.display(),
            args.onnx.join("agent.onnx").display()
        );
    }
    let agent =
        Agent::load(&args.run).with_context(|| format!("loading {}", args.run.display()))?;
    let options = OnnxOptions {
        state_vector: args.state_vector,
        mask: args.mask,
        q_only: args.q_only,
    };
    let model = match write_onnx(&agent, &options, &args.onnx) {
        Ok(model) => model,
        // A file that could not be written exits 1 (the exit-code table): keep its type.
        Err(ExportError::Write(e)) => return Err(e.into()),
        Err(e) => return Err(e.into()),
    };
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "wrote {} ({} bytes, ONNX opset {})",
        args.onnx.display(),
        model.bytes.len(),
        model.opset
    )?;
    for (what, ports) in [("input ", &model.inputs), ("output", &model.outputs)] {
        for port in ports {
            writeln!(out, "  {what} {port}: {}", port.doc)?;
        }
    }
    Ok(())
}
