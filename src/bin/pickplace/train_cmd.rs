//! cli › train: `pickplace train`, MATLAB's `train(agent, env, trainOpts, Evaluator=...)` with a
//! run folder, a progress bar or MATLAB's verbose lines, and a held-out evaluation at the end.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use std::io::Write as _;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use pickplace_rl::config::{EnvKind, TrainConfig};
use pickplace_rl::env::BitFlip;
use pickplace_rl::eval::{EvalSummary, HOLDOUT_SEED_BASE, evaluate, holdout_seeds};
use pickplace_rl::policy::Greedy;
use pickplace_rl::run::{Agent, RunDir};
use pickplace_rl::train::{Event, StopReason, TrainOutcome, train};
use serde::Serialize;

#[derive(Args)]
pub struct TrainArgs {
    /// A named preset (lesson-1obj-dqn, fast-1obj).
    #[arg(long, conflicts_with = "config", required_unless_present = "config")]
    preset: Option<String>,
    /// A TOML config file (see configs/reference.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override the run seed (0..=9223372036854775807: it is written to config.toml).
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..=i64::MAX as u64))]
    seed: Option<u64>,
    /// Override training.max_episodes.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=i64::MAX as u64))]
    episodes: Option<u64>,
    /// Run folder (default: runs/<name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Held-out greedy evaluation episodes after training (0: none).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(0..=10_000_000))]
    holdout: u64,
    /// No progress bar or per-evaluation lines; only the final summary.
    #[arg(long)]
    quiet: bool,
    /// Print MATLAB's line for every episode (training.verbose = true).
    #[arg(long)]
    verbose: bool,
}

/// `summary.json`.
#[derive(Serialize)]
struct Summary<'a> {
    name: &'a str,
    seed: u64,
    episodes: u64,
    total_steps: u64,
    updates: u64,
    stop: &'a StopReason,
    wall_seconds: f64,
    update_seconds: f64,
    mean_update_us: f64,
    /// Environment steps per second of wall time, updates included.
    env_steps_per_second: f64,
    /// Wall time ÷ time inside updates: the overhead outside the network.
    wall_over_update_time: f64,
    last_evaluation: &'a Option<pickplace_rl::train::EvaluationRecord>,
    /// The best value the stop criterion could reach (return criteria only).
    stop_bound: &'a Option<pickplace_rl::optimum::StopBound>,
    /// The unreachable-goal warning, if the stop value is above that bound.
    warning: &'a Option<String>,
    holdout: Option<Holdout<'a>>,
}

#[derive(Serialize)]
struct Holdout<'a> {
    first_seed: u64,
    max_steps: u32,
    #[serde(flatten)]
    summary: &'a EvalSummary,
}

pub fn load_config(preset: Option<&str>, file: Option<&PathBuf>) -> Result<TrainConfig> {
    Ok(match (preset, file) {
        (Some(name), _) => TrainConfig::preset(name)?,
        (None, Some(path)) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read config {}", path.display()))?;
            TrainConfig::from_toml(&text)
                .with_context(|| format!("in config {}", path.display()))?
        }
        (None, None) => unreachable!("clap requires --preset or --config"),
    })
}

pub fn run(args: TrainArgs) -> Result<()> {
    let mut config = load_config(args.preset.as_deref(), args.config.as_ref())?;
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    if let Some(episodes) = args.episodes {
        config.training.max_episodes = episodes;
    }
    config.training.verbose |= args.verbose;
    config.validate()?;
    let root = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(&config.name));
    let report = run_config(
        &config,
        &root,
        args.quiet,
        args.holdout as usize,
        |_| Ok(()),
    )?;
    print_summary(&report)
}

/// What one training run produced.
pub struct RunReport {
    pub root: PathBuf,
    pub outcome: TrainOutcome,
    pub holdout: Option<EvalSummary>,
    pub mean_update_us: f64,
    pub env_steps_per_second: f64,
    pub wall_over_update_time: f64,
}

/// Trains `config` into the run folder `root` — progress bar or lines unless `quiet`, CSVs,
/// checkpoints, training-progress plots, summary — then evaluates on `holdout` held-out
/// starts. `extra` sees every event too (the experiments measure learning curves with it).
pub fn run_config(
    config: &TrainConfig,
    root: &Path,
    quiet: bool,
    holdout_n: usize,
    mut extra: impl FnMut(&Event<'_>) -> Result<()>,
) -> Result<RunReport> {
    let bound = pickplace_rl::optimum::stop_bound(config)?;
    let warning = bound
        .as_ref()
        .and_then(|b| pickplace_rl::optimum::unreachable_warning(config, b));
    if let Some(w) = &warning {
        eprintln!("warning: {w}");
    }
    let mut dir = RunDir::create(root, config)?;
    let verbose = config.training.verbose && !quiet;
    let bar = (!quiet && !verbose && std::io::stderr().is_terminal()).then(|| {
        let bar = ProgressBar::new(config.training.max_episodes);
        bar.set_style(
            ProgressStyle::with_template(
                "{bar:30} {pos}/{len} episodes [{elapsed_precise} < {eta_precise}] {msg}",
            )
            .expect("a valid template"),
        );
        bar
    });
    let max = config.training.max_episodes;
    let mut last_eval = String::new();
    let (mut evaluations, mut refreshes) = (0u64, 0u64);
    let mut last_refresh = Instant::now();
    let expected_evaluations = config.evaluator.as_ref().map_or(0, |ev| {
        config.training.max_episodes / ev.evaluation_frequency
    });
    let outcome: TrainOutcome = train::<anyhow::Error>(config, |event| {
        extra(&event)?;
        match event {
            Event::Episode { record: r, .. } => {
                dir.record_episode(r);
                if verbose {
                    writeln!(
                        std::io::stdout(),
                        "Episode: {:>3}/{max} | Episode reward: {:>7.2} | Episode steps: {:>4} | Average reward: {:>7.2} | Step Count: {:>6} | Episode Q0: {:>7.2}",
                        r.episode,
                        r.reward,
                        r.steps,
                        r.average_reward,
                        r.total_steps,
                        r.q0
                    )?;
                }
                if let Some(bar) = &bar {
                    bar.set_position(r.episode);
                    bar.set_message(format!(
                        "avg reward {:.2} | eps {:.3}{last_eval}",
                        r.average_reward, r.epsilon
                    ));
                }
                if r.episode % 100 == 0 {
                    dir.flush()?;
                }
            }
            Event::Evaluation { record: r, agent } => {
                dir.record_evaluation(r);
                evaluations += 1;
                // The last good checkpoint and the CSVs, refreshed at an evaluation once two
                // seconds have passed since the last refresh (fsync'd writes cost milliseconds;
                // a run with an evaluation every few episodes would spend its time on them),
                // and the pictures at every fourth refresh, so a user can open them mid-run.
                if last_refresh.elapsed() >= Duration::from_secs(2) {
                    last_refresh = Instant::now();
                    dir.flush()?;
                    Agent::new(config, agent.clone(), r.episode).save(&dir.root.join("agent"))?;
                    refreshes += 1;
                    if refreshes % 4 == 1 {
                        plots(&dir.root);
                    }
                }
                last_eval = format!(" | eval success {:.0} %", 100.0 * r.success_rate);
                // About twenty evaluation lines per run (the summary repeats the last).
                let every = (expected_evaluations / 20).max(1);
                if evaluations % every == 0 {
                    let line = format!(
                        "Evaluation after episode {}: statistic {:.3}, success {:.0} %, mean steps {:.2}",
                        r.episode,
                        r.statistic,
                        100.0 * r.success_rate,
                        r.mean_steps
                    );
                    match &bar {
                        Some(bar) => bar.println(line),
                        None if !quiet => eprintln!("{line}"),
                        None => {}
                    }
                }
            }
            Event::SaveAgent { episode, agent } => {
                Agent::new(config, agent.clone(), episode)
                    .save(&dir.root.join("saved").join(format!("episode-{episode:06}")))?;
            }
        }
        Ok(())
    })?;
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    dir.flush()?;
    plots(&dir.root);
    let agent = Agent::new(config, outcome.agent.clone(), outcome.episodes);
    agent.save(&dir.root.join("agent"))?;

    let holdout = (holdout_n > 0).then(|| {
        let seeds = holdout_seeds(None, holdout_n);
        let max_steps = config.training.max_steps_per_episode;
        let mut policy = Greedy::new(&agent.net, agent.meta.mask_invalid_actions);
        match config.env.kind {
            EnvKind::PickPlace => evaluate(&mut agent.env(), &mut policy, &seeds, max_steps),
            EnvKind::BitFlip => {
                let mut env = BitFlip::new(config.env.bits).expect("validated bit count");
                evaluate(&mut env, &mut policy, &seeds, max_steps)
            }
        }
    });
    let update_s = outcome.update_time.as_secs_f64();
    let summary = Summary {
        name: &config.name,
        seed: config.seed,
        episodes: outcome.episodes,
        total_steps: outcome.total_steps,
        updates: outcome.updates,
        stop: &outcome.stop,
        wall_seconds: outcome.wall.as_secs_f64(),
        update_seconds: update_s,
        mean_update_us: 1e6 * update_s / outcome.updates.max(1) as f64,
        env_steps_per_second: outcome.total_steps as f64 / outcome.wall.as_secs_f64().max(1e-12),
        wall_over_update_time: outcome.wall.as_secs_f64() / update_s.max(1e-12),
        last_evaluation: &outcome.last_evaluation,
        stop_bound: &bound,
        warning: &warning,
        holdout: holdout.as_ref().map(|summary| Holdout {
            first_seed: HOLDOUT_SEED_BASE,
            max_steps: config.training.max_steps_per_episode,
            summary,
        }),
    };
    dir.write_summary(&summary)?;
    let (mean_update_us, env_steps_per_second, wall_over_update_time) = (
        summary.mean_update_us,
        summary.env_steps_per_second,
        summary.wall_over_update_time,
    );
    Ok(RunReport {
        root: dir.root.clone(),
        outcome,
        holdout,
        mean_update_us,
        env_steps_per_second,
        wall_over_update_time,
    })
}

/// Writes the run's training-progress plots; a failure is a warning, never the end of a run.
fn plots(root: &Path) {
    if let Err(e) = pickplace_rl::report::write_run_plots(root) {
        eprintln!("warning: training-progress plot not written: {e}");
    }
}

fn print_summary(report: &RunReport) -> Result<()> {
    let RunReport {
        root,
        outcome,
        holdout,
        ..
    } = report;
    let stop = match &outcome.stop {
        StopReason::MaxEpisodes => "max_episodes reached".to_string(),
        StopReason::Criterion { criterion, value } => format!("{criterion:?} reached {value:.3}"),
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
        report.mean_update_us,
        report.env_steps_per_second
    )?;
    writeln!(
        std::io::stdout(),
        "wall time:    {:.2} s ({:.2} × the time inside updates)",
        outcome.wall.as_secs_f64(),
        report.wall_over_update_time
    )?;
    if let Some(e) = &outcome.last_evaluation {
        writeln!(
            std::io::stdout(),
            "last eval:    statistic {:.3}, success {:.0} % (after episode {})",
            e.statistic,
            100.0 * e.success_rate,
            e.episode
        )?;
    }
    if let Some(h) = &holdout {
        writeln!(
            std::io::stdout(),
            "held-out:     success {:.1} %, mean return {:.3}, mean steps {:.2} ({} starts, seeds {HOLDOUT_SEED_BASE}..)",
            100.0 * h.success_rate,
            h.mean_return,
            h.mean_steps,
            h.episodes
        )?;
    }
    Ok(())
}
