//! cli › train: `pickplace train`, MATLAB's `train(agent, env, trainOpts, Evaluator=...)` with a
//! run folder, a progress bar or MATLAB's verbose lines, and a held-out evaluation at the end.

use std::fs;
use std::io::{IsTerminal as _, Write as _};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use pickplace_rl::aggregate::percent;
use pickplace_rl::config::{TrainConfig, preset_names};
use pickplace_rl::eval::HOLDOUT_SEED_BASE;
use pickplace_rl::experiment::load_config;
use pickplace_rl::monitor::{LiveRun, Monitor, MonitorOptions};
use pickplace_rl::report::RunPlots;
use pickplace_rl::run::{FolderContents, RunFolder};
use pickplace_rl::session::{self, Observer, RunOptions, RunReport};

use crate::progress::{Progress, ProgressMode};
use pickplace_rl::train::{StopFlag, StopReason};

#[derive(Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["preset", "config", "resume"])))]
pub struct TrainArgs {
    /// A named preset (configs/presets/NAME.toml, built in).
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(preset_names()))]
    preset: Option<String>,
    /// A TOML config file (configs/reference.toml documents every field); its runs are named
    /// after the file unless it sets `name`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the resolved config (after --seed and --episodes) as TOML and exit without training.
    #[arg(long)]
    print_config: bool,
    /// Continue the run in this folder from its training state (written every few seconds, at
    /// the end and on an interrupt), to the same results as had it never stopped. With
    /// --episodes N, train on to N episodes in all (N above those done). Its config is the
    /// folder's: --seed, --preset and --config are refused.
    #[arg(long, value_name = "RUN", conflicts_with_all = ["seed", "out", "force"])]
    resume: Option<PathBuf>,
    /// Override the run seed (0..=9223372036854775807: it is written to config.toml).
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..=i64::MAX as u64))]
    seed: Option<u64>,
    /// Override training.max_episodes (with --resume: the new total).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=i64::MAX as u64))]
    episodes: Option<u64>,
    /// Seconds between writes of the training state (`training-state.bin`, for --resume): it
    /// is written at the first episode end this long after the last write, never sooner than
    /// 10 × the time the last write took, and at the end and on an interrupt.
    #[arg(long, default_value_t = 2.0, value_name = "SECONDS", value_parser = parse_seconds)]
    state_every: f64,
    /// Also write the training state every K episodes (at the first episode end K episodes
    /// after the last write, with the same throttle).
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    state_every_episodes: Option<u64>,
    /// Run folder [default: runs/NAME, or runs/NAME-2, -3, … when that exists]. A folder
    /// that already holds a run is refused unless --force.
    #[arg(long)]
    out: Option<PathBuf>,
    /// With --out: clear the run already in that folder (saved/ included) and train anew.
    #[arg(long, requires = "out")]
    force: bool,
    /// Held-out greedy evaluation episodes after training (0: none).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(0..=10_000_000))]
    holdout: u64,
    /// No progress bar or per-evaluation lines; only the final summary.
    #[arg(long)]
    quiet: bool,
    /// Print MATLAB's line for every episode (training.verbose = true).
    #[arg(long)]
    verbose: bool,
    /// Watch training live in a local web page (127.0.0.1 only; its URL, with a token, is
    /// printed), with a Stop training button that ends the run as an interrupt.
    #[arg(long)]
    monitor: bool,
    /// The monitor's port (0: a free one).
    #[arg(long, requires = "monitor", default_value_t = 0)]
    port: u16,
    /// After training, keep serving the finished run's page until Ctrl-C [default: when stdin
    /// and stderr are terminals, as MATLAB's Training Monitor stays open].
    #[arg(long, requires = "monitor", overrides_with = "no_monitor_keep")]
    monitor_keep: bool,
    /// Close the monitor as soon as training ends, even at a terminal.
    #[arg(long, requires = "monitor", overrides_with = "monitor_keep")]
    no_monitor_keep: bool,
}

/// How long the monitor waits after training for an open page to fetch the run's end (it
/// polls every 500 ms), when the page is not kept open.
const MONITOR_LINGER: Duration = Duration::from_secs(1);

/// A number of seconds: finite, 0 to one day.
fn parse_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if (0.0..=86_400.0).contains(&s) => Ok(s),
        _ => Err(format!(
            "{text:?} is not a number of seconds from 0 to 86400"
        )),
    }
}

/// The progress display the flags ask for.
fn progress_mode(args: &TrainArgs, config: &TrainConfig) -> ProgressMode {
    if args.quiet {
        ProgressMode::Quiet
    } else if config.training.verbose || args.verbose {
        ProgressMode::Verbose
    } else {
        ProgressMode::Bar
    }
}

pub fn run(args: TrainArgs) -> Result<()> {
    pickplace_rl::eval::set_threads(eval_threads(std::env::var("PICKPLACE_THREADS").ok())?);
    if let Some(root) = &args.resume {
        return resume(root, &args);
    }
    let mut config = load_config(args.preset.as_deref(), args.config.as_deref())?.resolved(
        &[],
        args.seed,
        args.episodes,
    )?;
    config.training.verbose |= args.verbose;
    if args.print_config {
        write!(std::io::stdout(), "{}", config.to_toml())?;
        return Ok(());
    }
    let root = match &args.out {
        Some(out) => prepare_out(out, args.force, args.config.as_deref())?,
        None => fresh_sibling(&PathBuf::from("runs").join(&config.name)),
    };
    let options = run_options(&args, root);
    observed(&args, &config, &options, |observers| {
        session::run(&config, &options, observers)
    })
}

/// The threads a training run's greedy evaluations (the evaluator's and the held-out
/// starts') are spread over: `PICKPLACE_THREADS` when set (1 to 256), else the cores this
/// process may use. The results are the same for any count; experiments, Python and the tests
/// use 1.
fn eval_threads(var: Option<String>) -> Result<usize> {
    match var {
        Some(text) => match text.trim().parse::<usize>() {
            Ok(n) if (1..=256).contains(&n) => Ok(n),
            _ => anyhow::bail!(
                "PICKPLACE_THREADS = {text:?} is invalid: expected a whole number of threads \
                 from 1 to 256"
            ),
        },
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
}

/// Runs `go` (a run or a resume) with the progress display, the training-progress plots and,
/// with `--monitor`, the live monitor as its observers, after installing the signal handlers
/// that raise its stop flag; then prints the summary and closes the monitor (or keeps its
/// page open until Ctrl-C: [`close_monitor`]).
fn observed(
    args: &TrainArgs,
    config: &TrainConfig,
    options: &RunOptions,
    go: impl FnOnce(&mut [&mut dyn Observer]) -> Result<RunReport>,
) -> Result<()> {
    stop_on_signals(&options.stop)?;
    let mut progress = Progress::new(config, progress_mode(args, config));
    let mut plots = RunPlots::for_run(config);
    let monitor = if args.monitor {
        let monitor = Monitor::start(MonitorOptions {
            port: args.port,
            stop: options.stop.clone(),
            ..Default::default()
        })?;
        eprintln!("monitor: {}", monitor.url());
        Some(monitor)
    } else {
        None
    };
    let report = match &monitor {
        Some(monitor) => {
            let mut live = LiveRun::new(monitor, config, &options.root);
            go(&mut [&mut progress, &mut plots, &mut live])
        }
        None => go(&mut [&mut progress, &mut plots]),
    };
    for warning in plots.take_warnings() {
        eprintln!("warning: {warning}");
    }
    let ended = report.is_ok();
    let result = report.and_then(|report| finish(&report));
    if let Some(monitor) = monitor {
        close_monitor(monitor, ended && keep_monitor(args), &result);
    }
    result
}

/// Whether the finished run's page is kept open: `--monitor-keep` / `--no-monitor-keep`, else
/// when the command runs at a terminal (stdin and stderr both terminals).
fn keep_monitor(args: &TrainArgs) -> bool {
    if args.monitor_keep || args.no_monitor_keep {
        return args.monitor_keep;
    }
    std::io::stdin().is_terminal() && std::io::stderr().is_terminal()
}

/// Closes the monitor once training has ended and its summary is printed. When `keep` (and
/// no signal has come), the page goes on serving the finished run — saying so there and on the
/// terminal — until Ctrl-C (or SIGTERM), then closes at once; otherwise it waits up to
/// [`MONITOR_LINGER`] for an open page to fetch the run's end. Either way the process keeps the
/// run's exit code (`result`'s).
fn close_monitor(monitor: Monitor, keep: bool, result: &Result<()>) {
    let signals = SIGNALS.load(Ordering::SeqCst);
    if !keep || signals > 0 {
        monitor.close(MONITOR_LINGER);
        return;
    }
    KEPT_CODE.store(exit_code(result), Ordering::SeqCst);
    KEEPING.store(true, Ordering::SeqCst);
    monitor.set_notice(Some(
        "Training has ended: this page is kept open until Ctrl-C in the terminal that runs \
         pickplace train."
            .into(),
    ));
    eprintln!(
        "monitor: training has ended; its page stays open at {} until Ctrl-C",
        monitor.url()
    );
    // A signal that came between the check above and KEEPING also counts.
    while SIGNALS.load(Ordering::SeqCst) == signals {
        std::thread::sleep(Duration::from_millis(50));
    }
    monitor.close(Duration::ZERO);
}

/// The exit code `main` gives `result` (`exit_for`'s), which a second Ctrl-C must keep.
fn exit_code(result: &Result<()>) -> i32 {
    match result {
        Ok(()) => 0,
        Err(e) if e.downcast_ref::<crate::Interrupted>().is_some() => 130,
        Err(e)
            if e.chain()
                .any(|e| e.is::<pickplace_rl::error::WriteError>() || e.is::<crate::Failed>()) =>
        {
            1
        }
        Err(_) => 2,
    }
}

/// The run options the flags ask for, into `root`.
fn run_options(args: &TrainArgs, root: PathBuf) -> RunOptions {
    RunOptions {
        holdout: args.holdout as usize,
        state_every: Duration::from_secs_f64(args.state_every),
        state_every_episodes: args.state_every_episodes,
        keep_state: true,
        replace: args.force,
        ..RunOptions::new(root)
    }
}

/// `train --resume RUN [--episodes N]`.
fn resume(root: &Path, args: &TrainArgs) -> Result<()> {
    if args.print_config {
        bail!(
            "--print-config does not apply with --resume: the run's config is {}/config.toml",
            root.display()
        );
    }
    let from = session::Resume::open(root, args.episodes)?;
    let config = from.config.clone();
    eprintln!(
        "resumed {} from episode {} (training on to episode {})",
        root.display(),
        from.done,
        config.training.max_episodes
    );
    let options = run_options(args, root.to_path_buf());
    observed(args, &config, &options, |observers| {
        session::resume(from, &options, observers)
    })
}

/// Prints the summary; a run that diverged or was interrupted is an error of its kind.
fn finish(report: &RunReport) -> Result<()> {
    print_summary(report)?;
    if let StopReason::Diverged {
        episode,
        step,
        detail,
    } = &report.outcome.stop
    {
        return Err(crate::Failed(format!(
            "training diverged in episode {episode}{}: {detail}; the last finite agent (after \
             episode {}) and the CSVs are in {}",
            if *step > 0 {
                format!(", step {step}")
            } else {
                String::new()
            },
            report.outcome.episodes,
            report.root.display()
        ))
        .into());
    }
    if report.outcome.stop == StopReason::Interrupted {
        return Err(crate::Interrupted {
            saved: format!(
                "the agent after episode {} and the run's CSVs, summary and training state are \
                 in {}; continue with `pickplace train --resume {}`",
                report.outcome.episodes,
                report.root.display(),
                report.root.display()
            ),
        }
        .into());
    }
    Ok(())
}

/// `base`, or the first of `base-2`, `base-3`, … that does not exist yet (as SB3 numbers its
/// log folders), so the same command can be run twice.
fn fresh_sibling(base: &Path) -> PathBuf {
    if !base.exists() {
        return base.to_path_buf();
    }
    let name = base.file_name().unwrap_or_default().to_string_lossy();
    (2u64..)
        .map(|k| base.with_file_name(format!("{name}-{k}")))
        .find(|p| !p.exists())
        .expect("some number is free")
}

/// Checks an explicit `--out`: a new or empty folder is used as it is; one that holds a run is
/// refused unless `force`, which clears it (never a folder that is not a run, nor a run of an
/// older build, nor one holding the config file being trained from). The session checks again
/// under the folder's lock, and clears it there.
fn prepare_out(out: &Path, force: bool, config: Option<&Path>) -> Result<PathBuf> {
    let shown = out.display();
    match RunFolder::inspect(out)? {
        FolderContents::Missing | FolderContents::Empty => {}
        FolderContents::Other(what) => {
            bail!("--out {shown} holds {what}; give a new or empty folder")
        }
        FolderContents::Run(run) if run.format() == 0 => bail!(
            "--out {shown} holds a run folder of an older build (no run.json), which is never \
             cleared; give another folder"
        ),
        FolderContents::Run(_) if !force => bail!(
            "--out {shown} already holds a run; give another folder, or --force to clear it and \
             train anew"
        ),
        FolderContents::Run(_) => {
            if let Some(config) = config {
                let (config, out_abs) = (fs::canonicalize(config)?, fs::canonicalize(out)?);
                if config.starts_with(&out_abs) {
                    bail!(
                        "--force would delete the config file {} being trained from: copy it \
                         elsewhere first",
                        config.display()
                    );
                }
            }
        }
    }
    Ok(out.to_path_buf())
}

/// Signals (Ctrl-C, SIGTERM) received so far.
static SIGNALS: AtomicU64 = AtomicU64::new(0);
/// Raised while the finished run's page is kept open ([`close_monitor`]).
static KEEPING: AtomicBool = AtomicBool::new(false);
/// A signal has come while the page was kept open.
static LEAVING: AtomicBool = AtomicBool::new(false);
/// The exit code of the run whose page is kept open.
static KEPT_CODE: AtomicI32 = AtomicI32::new(0);

/// Ctrl-C or SIGTERM once: finish the episode under way, save, exit with 130. Twice: exit at
/// once (the last checkpoint written stays intact: every file is replaced atomically). While
/// the finished run's page is kept open: close it and exit with the run's code (at once, on a
/// second signal).
fn stop_on_signals(stop: &StopFlag) -> Result<()> {
    let stop = stop.clone();
    ctrlc::set_handler(move || {
        SIGNALS.fetch_add(1, Ordering::SeqCst);
        if KEEPING.load(Ordering::SeqCst) {
            if LEAVING.swap(true, Ordering::SeqCst) {
                std::process::exit(KEPT_CODE.load(Ordering::SeqCst));
            }
            eprintln!("monitor: closed");
            return;
        }
        if stop.is_requested() {
            eprintln!("interrupted again: exiting now");
            std::process::exit(130);
        }
        eprintln!(
            "interrupt: finishing the current episode, then saving the agent, CSVs and summary \
             (interrupt again to exit at once)"
        );
        stop.request();
    })
    .context("cannot install the interrupt handler")
}

fn print_summary(report: &RunReport) -> Result<()> {
    let RunReport {
        root,
        outcome,
        summary,
    } = report;
    let stop = match &outcome.stop {
        StopReason::MaxEpisodes => "max_episodes reached".to_string(),
        StopReason::Interrupted => "interrupted".to_string(),
        StopReason::Diverged { episode, .. } => format!("diverged in episode {episode}"),
        StopReason::Criterion { criterion, value } => format!("{criterion} reached {value:.3}"),
    };
    writeln!(std::io::stdout(), "run folder:   {}", root.display())?;
    writeln!(
        std::io::stdout(),
        "episodes:     {} ({stop})",
        outcome.episodes
    )?;
    writeln!(
        std::io::stdout(),
        "steps:        {} ({} updates, {:.1} µs each; {:.0} env steps/s with training)",
        outcome.total_steps,
        outcome.updates,
        summary.mean_update_us,
        summary.env_steps_per_second
    )?;
    writeln!(
        std::io::stdout(),
        "wall time:    {:.2} s ({:.2} × the time inside updates)",
        outcome.wall.as_secs_f64(),
        summary.wall_over_update_time
    )?;
    if let Some(e) = &outcome.last_evaluation {
        writeln!(
            std::io::stdout(),
            "last eval:    statistic {:.3}, success {} % (after episode {})",
            e.statistic,
            percent(e.success_rate),
            e.episode
        )?;
    }
    if let Some(h) = summary.holdout.as_ref().map(|h| &h.summary) {
        writeln!(
            std::io::stdout(),
            "held-out:     success {} %, mean return {:.3}, mean steps {:.2} ({} starts, seeds {HOLDOUT_SEED_BASE}..)",
            percent(h.success_rate),
            h.mean_return,
            h.mean_steps,
            h.episodes
        )?;
    }
    if let Some(x) = summary.holdout.as_ref().and_then(|h| h.exact.as_ref()) {
        writeln!(
            std::io::stdout(),
            "exact:        success {:.2} %, expected steps {:.3} (task optimum {:.2} %, {:.3}); \
             gap in steps: mask {:+.3}, objective {:+.3}, learning {:+.3} (`eval --agent` splits it)",
            100.0 * x.agent.success_rate,
            x.agent.mean_steps,
            100.0 * x.task_optimum.success_rate,
            x.task_optimum.mean_steps,
            x.mask_gap.steps,
            x.objective_gap.steps,
            x.learning_gap.steps
        )?;
    }
    Ok(())
}
