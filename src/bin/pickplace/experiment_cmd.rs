//! cli › experiment: `pickplace experiment`, the README's experiments as commands — the lesson's
//! DQN-vs-HER claim on (2,6) with learning curves, and the HER paper's bit-flip result.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;
use pickplace_rl::config::{TrainConfig, bit_flip, preset_names};
use pickplace_rl::env::{BitFlip, RewardKind};
use pickplace_rl::eval::{evaluate, holdout_seeds};
use pickplace_rl::policy::Greedy;
use pickplace_rl::replay::hindsight::HindsightConfig;
use pickplace_rl::run::write_atomic;
use pickplace_rl::session::{self, Observer, RunOptions};
use pickplace_rl::train::Event;

use crate::seeds_cmd::{self, SeedList, Variant};
use crate::train_cmd::load_config;

#[derive(Subcommand)]
pub enum ExperimentCommand {
    /// The lesson's claim on (2,6): the lesson's two-object run with a plain memory (DQN) and
    /// with HER, shaped and sparse reward, several training seeds; greedy success and mean steps
    /// on 1,000 held-out starts every CHECKPOINT environment steps.
    LessonClaim {
        /// Training seeds 0..SEEDS per variant.
        #[arg(long, default_value_t = 5)]
        seeds: u64,
        /// Environment steps between held-out evaluations.
        #[arg(long, default_value_t = 15_000)]
        checkpoint: u64,
        /// Override the episode count.
        #[arg(long)]
        episodes: Option<u64>,
        /// Whose settings: "lesson" (lesson-2obj-dqn / -her exactly) or "fast" (fast-2obj,
        /// with a plain memory and with HER: future, k = 4).
        #[arg(long, default_value = "lesson")]
        settings: String,
        /// Folder for the runs and results.md.
        #[arg(long, default_value = "runs/experiments/lesson-claim")]
        out: PathBuf,
    },
    /// One config over many training seeds: per-seed held-out success, mean steps, optimality
    /// gap, env steps and wall time, then the mean, the IQM with its 95 % bootstrap interval,
    /// the min and the max over the seeds (rliable's practice). Finished runs are read back.
    Seeds {
        #[command(flatten)]
        source: ConfigSource,
        /// Training seeds, e.g. 0-9 or 0,3,5-7.
        #[arg(long, default_value = "0-9")]
        seeds: SeedList,
        /// Override a config field, KEY=VALUE with a dotted key (repeatable), e.g.
        /// --set agent.optimizer.learn_rate=5e-4.
        #[arg(long = "set", value_parser = seeds_cmd::parse_override)]
        overrides: Vec<(String, String)>,
        /// Folder for the runs and results.md (default runs/experiments/seeds-NAME).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Variants of one config over the same training seeds, side by side: one row per variant
    /// with the IQM [95 % interval] and the worst seed of held-out success and optimality gap,
    /// and the median env steps and wall time.
    Ablation {
        #[command(flatten)]
        source: ConfigSource,
        /// Training seeds, e.g. 0-9.
        #[arg(long, default_value = "0-9")]
        seeds: SeedList,
        /// A variant, LABEL:KEY=VALUE;KEY=VALUE (repeatable; `base` alone: the config as is).
        #[arg(long = "variant", required = true)]
        variants: Vec<Variant>,
        /// Folder for the runs and results.md (default runs/experiments/ablation-NAME).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The HER paper's bit-flip result: greedy success on 1,000 random starts after training
    /// DQN and DQN + HER (future, k = 4) on n bits.
    BitFlip {
        /// Numbers of bits.
        #[arg(long, value_delimiter = ',', default_value = "5,10,15,20,30,40,50")]
        bits: Vec<u32>,
        /// Training seeds 0..SEEDS per variant.
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        /// Folder for the runs and results.md.
        #[arg(long, default_value = "runs/experiments/bit-flip")]
        out: PathBuf,
    },
    /// Robustness under noise (issue 11): each noise kind at several levels plus a mixed
    /// setting, on (2,6) and (1,3) — trained agents (on the noise and without), open-loop,
    /// replan and the exact optimal policy: success, steps, return, µs per decision, replans.
    Robustness(crate::robustness::RobustnessArgs),
    /// Success against the number of objects (issue 12): one preset per N (fast-1obj …
    /// fast-5obj), each over its seeds (finished runs read back), beside A*'s µs per plan and
    /// the agents' µs per decision on the same held-out starts; results.md and scale.png.
    Scale(crate::scale::ScaleArgs),
}

/// The config an experiment starts from.
#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["preset", "config"])))]
pub struct ConfigSource {
    /// A named preset.
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(preset_names()))]
    preset: Option<String>,
    /// A TOML config file.
    #[arg(long)]
    config: Option<PathBuf>,
}

impl ConfigSource {
    fn load(&self) -> Result<TrainConfig> {
        load_config(self.preset.as_deref(), self.config.as_ref())
    }
}

/// Per seed, the (success rate, mean steps) at each checkpoint.
type Curves = Vec<Vec<(f64, f64)>>;

/// One run's final figures: held-out success, mean steps of successes, wall seconds, env steps.
type Final = (f64, f64, f64, f64);

/// Mean, min and max of `xs` as "m (min–max)".
fn spread(xs: &[f64], scale: f64, digits: usize) -> String {
    if xs.is_empty() {
        return "—".into();
    }
    let n = xs.len().max(1) as f64;
    let mean = xs.iter().sum::<f64>() / n * scale;
    let min = xs.iter().copied().fold(f64::INFINITY, f64::min) * scale;
    let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max) * scale;
    format!("{mean:.digits$} ({min:.digits$}–{max:.digits$})")
}

/// The command line that ran this experiment, every flag as given (for `results.md`).
pub(crate) fn command_line() -> String {
    let mut words = vec!["pickplace".to_string()];
    words.extend(std::env::args().skip(1).map(|a| {
        // Quoted for a POSIX shell where a character is not plainly safe (`;` in a variant).
        let plain = !a.is_empty()
            && a.chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_./=,:+@%".contains(c));
        if plain {
            a
        } else {
            format!("'{}'", a.replace('\'', "'\\''"))
        }
    }));
    words.join(" ")
}

pub fn run(cmd: ExperimentCommand) -> Result<()> {
    let text = match cmd {
        ExperimentCommand::LessonClaim {
            seeds,
            checkpoint,
            episodes,
            settings,
            out,
        } => lesson_claim(seeds, checkpoint, episodes, &settings, out.clone()).map(|t| (t, out))?,
        ExperimentCommand::Seeds {
            source,
            seeds,
            overrides,
            out,
        } => {
            let config = source.load()?.with_overrides(&overrides)?;
            let out = out.unwrap_or_else(|| seeds_cmd::default_out("seeds", &config));
            (
                seeds_cmd::seeds(&config, &seeds.0, &out, &command_line())?,
                out,
            )
        }
        ExperimentCommand::Ablation {
            source,
            seeds,
            variants,
            out,
        } => {
            let config = source.load()?;
            let out = out.unwrap_or_else(|| seeds_cmd::default_out("ablation", &config));
            let text = seeds_cmd::ablation(&config, &variants, &seeds.0, &out, &command_line())?;
            (text, out)
        }
        ExperimentCommand::BitFlip { bits, seeds, out } => {
            bit_flip_table(&bits, seeds, &out).map(|t| (t, out))?
        }
        ExperimentCommand::Robustness(args) => crate::robustness::run(args)?,
        ExperimentCommand::Scale(args) => crate::scale::run(args)?,
    };
    write_atomic(&text.1.join("results.md"), text.0.as_bytes())?;
    writeln!(std::io::stdout(), "{}", text.0)?;
    Ok(())
}

fn lesson_claim(
    seeds: u64,
    checkpoint: u64,
    episodes: Option<u64>,
    settings: &str,
    out: PathBuf,
) -> Result<String> {
    // (label, preset, hindsight on, reward)
    let base = match settings {
        "lesson" => ["lesson-2obj-dqn", "lesson-2obj-her"],
        "fast" => ["fast-2obj", "fast-2obj"],
        other => anyhow::bail!("--settings {other:?}: expected \"lesson\" or \"fast\""),
    };
    let variants = [
        ("DQN, shaped", base[0], false, RewardKind::Shaped),
        ("DQN + HER, shaped", base[1], true, RewardKind::Shaped),
        ("DQN, sparse", base[0], false, RewardKind::Sparse),
        ("DQN + HER, sparse", base[1], true, RewardKind::Sparse),
    ];
    let held_out = holdout_seeds(None, 1000);
    let mut curve_rows = Vec::new();
    let mut final_rows = Vec::new();
    let mut max_points = 0;
    for (label, preset, hindsight, reward) in variants {
        // Per seed: (success, mean steps) at each checkpoint; final figures.
        let (mut curves, mut finals) = (Vec::new(), Vec::new());
        for seed in 0..seeds {
            let mut config = TrainConfig::preset(preset)?;
            config.agent.hindsight = hindsight.then(HindsightConfig::default);
            let tag = if hindsight { "her" } else { "dqn" };
            config.env.reward = reward;
            config.seed = seed;
            config.name = format!("{preset}-{tag}-{reward}");
            if let Some(e) = episodes {
                config.training.max_episodes = e;
            }
            let root = out.join(&config.name).join(format!("seed-{seed}"));
            let max_steps = config.training.max_steps_per_episode;
            let mut curve = Curve {
                every: checkpoint,
                next: checkpoint,
                env: pickplace_rl::env::PickPlace::new(config.task()?, reward, config.env.encoding),
                mask: config.agent.mask_invalid_actions,
                held_out: &held_out,
                max_steps,
                points: Vec::new(),
            };
            let options = RunOptions::new(&root);
            let report = session::run(&config, &options, &mut [&mut curve])?;
            let mut points = curve.points;
            let h = &report
                .summary
                .holdout
                .as_ref()
                .expect("held-out evaluation requested")
                .summary;
            // A run that stopped early keeps its last agent: carry its figures forward.
            let last = (h.success_rate, h.mean_steps);
            let total = (config.training.max_episodes * max_steps as u64) / checkpoint;
            while (points.len() as u64) < total {
                points.push(last);
            }
            max_points = max_points.max(points.len());
            curves.push(points);
            finals.push((
                h.success_rate,
                h.mean_steps_success,
                report.outcome.wall.as_secs_f64(),
                report.outcome.total_steps as f64,
            ));
        }
        curve_rows.push((label, curves));
        final_rows.push((label, finals));
    }
    let mut t = String::new();
    let command = command_line();
    let _ = writeln!(
        t,
        "Greedy success on 1,000 held-out (2,6) starts, mean (min–max) over {seeds} training seeds, against environment steps (`{command}`):\n"
    );
    curve_table(
        &mut t,
        &curve_rows,
        max_points,
        checkpoint,
        |p| 100.0 * p.0,
        0,
        " %",
    );
    let _ = writeln!(t, "\nMean steps on the same starts (failures count 45):\n");
    curve_table(&mut t, &curve_rows, max_points, checkpoint, |p| p.1, 1, "");
    let _ = writeln!(
        t,
        "\nAfter training (optimal mean steps: 8.16):\n\n| variant | held-out success | mean steps (successful) | env steps | wall time (s) |\n|---|---|---|---|---|"
    );
    for (label, finals) in &final_rows {
        let col = |f: &dyn Fn(&Final) -> f64| {
            finals
                .iter()
                .map(f)
                .filter(|x| x.is_finite())
                .collect::<Vec<_>>()
        };
        let _ = writeln!(
            t,
            "| {label} | {} % | {} | {} | {} |",
            spread(&col(&|f| f.0), 100.0, 1),
            spread(&col(&|f| f.1), 1.0, 2),
            spread(&col(&|f| f.3), 1.0, 0),
            spread(&col(&|f| f.2), 1.0, 1)
        );
    }
    Ok(t)
}

/// Greedy success and mean steps on held-out starts every `every` environment steps: the
/// learning curve of one run.
struct Curve<'a> {
    every: u64,
    next: u64,
    env: pickplace_rl::env::PickPlace,
    mask: bool,
    held_out: &'a [u64],
    max_steps: u32,
    points: Vec<(f64, f64)>,
}

impl Observer for Curve<'_> {
    fn on_event(&mut self, event: &Event<'_>) -> Result<()> {
        if let Event::Episode { record, agent } = *event
            && record.total_steps >= self.next
        {
            self.next += self.every;
            let s = evaluate(
                &mut self.env,
                &mut Greedy::new(agent, self.mask),
                self.held_out,
                self.max_steps,
            );
            self.points.push((s.success_rate, s.mean_steps));
        }
        Ok(())
    }
}

/// A markdown table: one row per variant, one column per checkpoint, each cell the spread over
/// seeds of `pick` of the (success, mean steps) point.
fn curve_table(
    t: &mut String,
    rows: &[(&str, Curves)],
    points: usize,
    checkpoint: u64,
    pick: fn(&(f64, f64)) -> f64,
    digits: usize,
    unit: &str,
) {
    let _ = write!(t, "| variant |");
    for k in 1..=points {
        let _ = write!(t, " {}k steps |", k as u64 * checkpoint / 1000);
    }
    let _ = writeln!(t, "\n|---|{}", "---|".repeat(points));
    for (label, curves) in rows {
        let _ = write!(t, "| {label} |");
        for k in 0..points {
            let xs: Vec<f64> = curves.iter().filter_map(|c| c.get(k).map(pick)).collect();
            let _ = write!(t, " {}{unit} |", spread(&xs, 1.0, digits));
        }
        t.push('\n');
    }
}

fn bit_flip_table(bits: &[u32], seeds: u64, out: &std::path::Path) -> Result<String> {
    let held_out = holdout_seeds(None, 1000);
    let mut t = String::new();
    let command = command_line();
    let _ = writeln!(
        t,
        "Greedy success on 1,000 random bit-flip starts after 100·n episodes of n steps, mean (min–max) over {seeds} training seeds (`{command}`):\n\n| bits n | DQN | DQN + HER (future, k = 4) | wall time per run, DQN / HER (s) |\n|---|---|---|---|"
    );
    for &n in bits {
        let mut cells = Vec::new();
        let mut walls = Vec::new();
        for hindsight in [false, true] {
            let mut success = Vec::new();
            let mut wall = 0.0;
            for seed in 0..seeds {
                let mut config = bit_flip(n, hindsight)?;
                config.seed = seed;
                let root = out.join(&config.name).join(format!("seed-{seed}"));
                let options = RunOptions {
                    holdout: 0,
                    ..RunOptions::new(&root)
                };
                let report = session::run(&config, &options, &mut [])?;
                let mut env = BitFlip::new(n).expect("1..=64 bits");
                let mut policy = Greedy::new(&report.outcome.agent, false);
                success.push(evaluate(&mut env, &mut policy, &held_out, n).success_rate);
                wall += report.outcome.wall.as_secs_f64() / seeds as f64;
            }
            cells.push(format!("{} %", spread(&success, 100.0, 1)));
            walls.push(format!("{wall:.1}"));
        }
        let _ = writeln!(
            t,
            "| {n} | {} | {} | {} |",
            cells[0],
            cells[1],
            walls.join(" / ")
        );
    }
    Ok(t)
}
