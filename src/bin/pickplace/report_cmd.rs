//! cli › report: `pickplace plot` (training-progress figures from run folders) and
//! `pickplace render` (one environment frame, as the lesson's `plot(env)` draws it).

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;

use crate::common::{StartArgs, TaskArgs};
use pickplace_rl::report::{XAxis, draw_frame, plot_runs};

#[derive(Args)]
pub struct PlotArgs {
    /// Run folders (each with episodes.csv and evaluations.csv). Runs whose configs differ only
    /// in the seed are drawn as one mean line with a min–max band.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Output file, .png or .svg (default: training-progress.png in the first run folder when
    /// one run is given, else training-progress.png here).
    #[arg(long)]
    out: Option<PathBuf>,
    /// X axis: episodes or steps (environment steps).
    #[arg(long, default_value = "episodes")]
    x: String,
}

pub fn plot(args: PlotArgs) -> Result<()> {
    let x = match args.x.as_str() {
        "episodes" => XAxis::Episodes,
        "steps" => XAxis::Steps,
        other => bail!("--x {other:?}: expected \"episodes\" or \"steps\""),
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| match args.runs.as_slice() {
            [one] => one.join("training-progress.png"),
            _ => PathBuf::from("training-progress.png"),
        });
    plot_runs(&args.runs, &out, x)?;
    writeln!(std::io::stdout(), "wrote {}", out.display())?;
    Ok(())
}

#[derive(Args)]
pub struct RenderArgs {
    #[command(flatten)]
    task: TaskArgs,
    #[command(flatten)]
    start: StartArgs,
    /// Show "Current Reward: r" on the frame.
    #[arg(long, allow_negative_numbers = true)]
    reward: Option<f64>,
    /// Output file, .png or .svg.
    #[arg(long)]
    out: PathBuf,
}

pub fn render(args: RenderArgs) -> Result<()> {
    let task = args.task.task(None)?;
    let state = args.start.state(task)?;
    draw_frame(task, &state, args.reward, &args.out)?;
    writeln!(std::io::stdout(), "wrote {}", args.out.display())?;
    Ok(())
}
