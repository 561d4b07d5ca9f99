//! cli › report: `pickplace plot` (training-progress figures from run folders) and
//! `pickplace render` (one environment frame, as the lesson's `plot(env)` draws it).

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;

use crate::common::{StartArgs, TaskArgs, existing_folder};
use pickplace_rl::env::{Encoding, Env, Noise, PickPlace, RewardKind};
use pickplace_rl::report::{XAxis, draw_frame, plot_runs};

#[derive(Args)]
pub struct PlotArgs {
    /// Run folders (each with episodes.csv and evaluations.csv). Runs whose configs differ only
    /// in the seed are drawn as one mean line with a min–max band.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Output file, .png or .svg, in an existing folder (default: training-progress.png in the
    /// first run folder when one run is given, else training-progress.png here).
    #[arg(long)]
    out: Option<PathBuf>,
    /// X axis: episodes or steps (environment steps).
    #[arg(long, value_parser = crate::common::choice::<XAxis>(), default_value = "episodes")]
    x: XAxis,
}

pub fn plot(args: PlotArgs) -> Result<()> {
    let x = args.x;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| match args.runs.as_slice() {
            [one] => one.join("training-progress.png"),
            _ => PathBuf::from("training-progress.png"),
        });
    if let Some(out) = &args.out {
        existing_folder("--out", out)?;
    }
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
    /// Output file, .png or .svg, in an existing folder.
    #[arg(long)]
    out: PathBuf,
    /// With --observed: the noise whose sensor reading is drawn, e.g. sensor=0.2 (only sensor
    /// noise changes what one frame shows).
    #[arg(long, requires = "observed")]
    noise: Option<Noise>,
    /// Draw the observation a reset with --seed gives under --noise (what a policy sees),
    /// instead of the true start.
    #[arg(long, requires = "noise")]
    observed: bool,
}

pub fn render(args: RenderArgs) -> Result<()> {
    let task = args.task.task(None)?;
    let mut state = args.start.state(task)?;
    if args.observed {
        let noise = args.noise.clone().expect("clap requires --noise");
        let Some(seed) = args.start.seed else {
            bail!("--observed draws the observation of a reset: give --seed instead of --state");
        };
        if !noise.has_sensor() {
            bail!(
                "--observed with --noise {noise}: without sensor noise the observation is the \
                 state; give sensor=p"
            );
        }
        let mut env = PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise)?;
        state = env.reset(Some(seed));
    }
    existing_folder("--out", &args.out)?;
    draw_frame(task, &state, args.reward, &args.out)?;
    writeln!(std::io::stdout(), "wrote {}", args.out.display())?;
    Ok(())
}
