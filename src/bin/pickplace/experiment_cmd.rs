//! cli › experiment: `pickplace experiment`, the guide's experiments as commands — their
//! arguments, parsed into the library's specs (`pickplace_rl::experiment`), the results written
//! (`results.md`, `results.json`) and printed.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use pickplace_rl::config::{TrainConfig, preset_names};
use pickplace_rl::experiment::lesson::{
    BitFlipSpec, LessonClaimSpec, bit_flip_table, lesson_claim,
};
use pickplace_rl::experiment::robustness::{self, NoiseKind, RobustnessSpec};
use pickplace_rl::experiment::scale::{self, ScaleSpec};
use pickplace_rl::experiment::{
    self, ExperimentReport, SeedList, Variant, default_out, load_config, parse_override,
};

use crate::common::choice;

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
        #[arg(long = "set", value_parser = parse_override)]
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
    Robustness(RobustnessArgs),
    /// Success against the number of objects (issue 12): one preset per N (fast-1obj …
    /// fast-5obj), each over its seeds (finished runs read back), beside A*'s µs per plan and
    /// the agents' µs per decision on the same held-out starts; results.md and scale.png.
    Scale(ScaleArgs),
}

/// The config an experiment starts from.
#[derive(Args)]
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
        load_config(self.preset.as_deref(), self.config.as_deref())
    }
}

#[derive(Args)]
pub struct RobustnessArgs {
    /// Training seeds 0..SEEDS per noise setting.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=100))]
    seeds: u64,
    /// Tasks as N,M: 2,6 (agents with noisy-2obj's learner) and/or 1,3 (noisy-1obj's).
    #[arg(long, num_args = 1.., default_values = ["2,6", "1,3"], value_parser = parse_task)]
    tasks: Vec<(usize, usize)>,
    /// Noise kinds, each at every level.
    #[arg(
        long,
        value_parser = choice::<NoiseKind>(),
        value_delimiter = ',',
        default_value = "grasp,slip,move,push,sensor"
    )]
    kinds: Vec<NoiseKind>,
    /// Noise levels (probabilities; 0 is the noise-free task, always included).
    #[arg(long, value_delimiter = ',', default_value = "0,0.05,0.1,0.2,0.3")]
    levels: Vec<f64>,
    /// Held-out starts per sampled evaluation (reset seeds 10⁹ + i).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    episodes: u64,
    /// Folder for the runs, results.md, results.json and the figures.
    #[arg(long, default_value = "runs/experiments/robustness")]
    out: PathBuf,
    /// A preset whose learner trains the agents of its task in every row (each row replaces
    /// its noise), instead of noisy-2obj's / noisy-1obj's; e.g. pushy-2obj.
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(preset_names()))]
    learner: Option<String>,
}

/// `N,M`.
fn parse_task(text: &str) -> Result<(usize, usize), String> {
    let bad = || format!("{text:?}: expected N,M such as 2,6");
    let (n, m) = text.trim().split_once(',').ok_or_else(bad)?;
    Ok((
        n.trim().parse().map_err(|_| bad())?,
        m.trim().parse().map_err(|_| bad())?,
    ))
}

#[derive(Args)]
pub struct ScaleArgs {
    /// Presets (or TOML config files), one per row of the table (one per number of objects).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "fast-1obj,fast-2obj,fast-3obj,fast-4obj,fast-5obj"
    )]
    presets: Vec<String>,
    /// Training seeds per preset (seeds 0..K), in the same order as --presets.
    #[arg(long, value_delimiter = ',', default_value = "10,10,5,3,1")]
    seeds: Vec<u64>,
    /// Held-out starts the planner and the agents are timed on (reset seeds 10⁹ + i).
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    timing_starts: u64,
    /// Folder for the runs, results.md, results.json and scale.png.
    #[arg(long, default_value = "runs/experiments/scale")]
    out: PathBuf,
}

/// The command line that ran this experiment, every flag as given (for `results.md`).
fn command_line() -> String {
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
    let command = command_line();
    let mut log = |line: &str| eprintln!("{line}");
    let report: ExperimentReport = match cmd {
        ExperimentCommand::LessonClaim {
            seeds,
            checkpoint,
            episodes,
            settings,
            out,
        } => lesson_claim(
            &LessonClaimSpec {
                seeds,
                checkpoint,
                episodes,
                settings,
                out,
            },
            &command,
        )?,
        ExperimentCommand::Seeds {
            source,
            seeds,
            overrides,
            out,
        } => {
            let config = source.load()?.with_overrides(&overrides)?;
            let out = out.unwrap_or_else(|| default_out("seeds", &config));
            experiment::seeds::seeds(&config, &seeds, &out, &command, &mut log)?
        }
        ExperimentCommand::Ablation {
            source,
            seeds,
            variants,
            out,
        } => {
            let config = source.load()?;
            let out = out.unwrap_or_else(|| default_out("ablation", &config));
            experiment::seeds::ablation(&config, &variants, &seeds, &out, &command, &mut log)?
        }
        ExperimentCommand::BitFlip { bits, seeds, out } => {
            bit_flip_table(&BitFlipSpec { bits, seeds, out }, &command)?
        }
        ExperimentCommand::Robustness(a) => robustness::run(
            &RobustnessSpec {
                seeds: a.seeds,
                tasks: a.tasks,
                kinds: a.kinds,
                levels: a.levels,
                episodes: a.episodes,
                out: a.out,
                learner: a.learner,
            },
            &command,
            &mut log,
        )?,
        ExperimentCommand::Scale(a) => scale::run(
            &ScaleSpec {
                presets: a.presets,
                seeds: a.seeds,
                timing_starts: a.timing_starts,
                out: a.out,
            },
            &command,
            &mut log,
        )?,
    };
    report.write()?;
    writeln!(std::io::stdout(), "{}", report.markdown)?;
    Ok(())
}
