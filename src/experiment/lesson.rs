//! experiment › lesson: the README's first two experiments — the lesson's DQN-vs-HER claim
//! on (2,6) with learning curves ([`lesson_claim`]), and the HER paper's bit-flip result
//! ([`bit_flip_table`]).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Result;

use super::{ExperimentReport, json_text};
use crate::config::{TrainConfig, bit_flip};
use crate::env::{BitFlip, PickPlace, RewardKind};
use crate::eval::{evaluate, holdout_seeds};
use crate::policy::Greedy;
use crate::replay::hindsight::HindsightConfig;
use crate::session::{self, Observer, RunOptions};
use crate::train::Event;

/// Per seed, the (success rate, mean steps) at each checkpoint.
type Curves = Vec<Vec<(f64, f64)>>;

/// One run's final figures.
struct Final {
    /// Held-out success rate.
    success_rate: f64,
    /// Mean steps of the successful held-out episodes.
    mean_steps_success: f64,
    /// Wall time of training.
    wall_seconds: f64,
    /// Environment steps of training.
    env_steps: f64,
}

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

/// What `pickplace experiment lesson-claim` runs.
#[derive(Clone, Debug, PartialEq)]
pub struct LessonClaimSpec {
    /// Training seeds 0..seeds per variant.
    pub seeds: u64,
    /// Environment steps between held-out evaluations.
    pub checkpoint: u64,
    /// Override the episode count.
    pub episodes: Option<u64>,
    /// Whose settings: "lesson" (lesson-2obj-dqn / -her exactly) or "fast" (fast-2obj, with a
    /// plain memory and with HER: future, k = 4).
    pub settings: String,
    /// Folder for the runs and results.md.
    pub out: PathBuf,
}

/// The lesson's claim on (2,6): the lesson's two-object run with a plain memory (DQN) and with
/// HER, shaped and sparse reward, several training seeds; greedy success and mean steps on
/// 1,000 held-out starts every `checkpoint` environment steps. `command` is the command line
/// `results.md` names.
pub fn lesson_claim(spec: &LessonClaimSpec, command: &str) -> Result<ExperimentReport> {
    let LessonClaimSpec {
        seeds,
        checkpoint,
        settings,
        out,
        ..
    } = spec;
    let (seeds, checkpoint) = (*seeds, *checkpoint);
    // (label, preset, hindsight on, reward)
    let base = match settings.as_str() {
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
    for (label, preset, hindsight, reward) in variants {
        // Per seed: (success, mean steps) at each checkpoint; final figures.
        let (mut curves, mut finals) = (Vec::new(), Vec::new());
        for seed in 0..seeds {
            let variant = LessonVariant {
                preset,
                hindsight,
                reward,
                seed,
            };
            let (points, last) = lesson_run(&variant, spec, &held_out)?;
            curves.push(points);
            finals.push(last);
        }
        curve_rows.push((label, curves));
        final_rows.push((label, finals));
    }
    Ok(ExperimentReport {
        out: out.clone(),
        markdown: lesson_markdown(&curve_rows, &final_rows, seeds, checkpoint, command),
        json: json_text(&lesson_json(&curve_rows, &final_rows, checkpoint))?,
    })
}

/// One run of the lesson claim: a preset with or without hindsight, under a reward, from a
/// seed.
struct LessonVariant {
    preset: &'static str,
    hindsight: bool,
    reward: RewardKind,
    seed: u64,
}

/// Trains `v` into `spec.out/<name>/seed-<s>/`, with the held-out curve every
/// `spec.checkpoint` env steps (a run that stopped early carries its last figures forward);
/// its points and final figures.
fn lesson_run(
    v: &LessonVariant,
    spec: &LessonClaimSpec,
    held_out: &[u64],
) -> Result<(Vec<(f64, f64)>, Final)> {
    let mut config = TrainConfig::preset(v.preset)?;
    config.agent.hindsight = v.hindsight.then(HindsightConfig::default);
    let tag = if v.hindsight { "her" } else { "dqn" };
    config.env.reward = v.reward;
    config.seed = v.seed;
    config.name = format!("{}-{tag}-{}", v.preset, v.reward);
    if let Some(e) = spec.episodes {
        config.training.max_episodes = e;
    }
    let root = spec.out.join(&config.name).join(format!("seed-{}", v.seed));
    let max_steps = config.training.max_steps_per_episode;
    let mut curve = Curve {
        every: spec.checkpoint,
        next: spec.checkpoint,
        env: PickPlace::new(config.task()?, v.reward, config.env.encoding),
        view: config.agent_view(),
        held_out,
        max_steps,
        points: Vec::new(),
    };
    let report = session::run(&config, &RunOptions::new(&root), &mut [&mut curve])?;
    let mut points = curve.points;
    let h = &report
        .summary
        .holdout
        .as_ref()
        .expect("held-out evaluation requested")
        .summary;
    let total = (config.training.max_episodes * max_steps as u64) / spec.checkpoint;
    while (points.len() as u64) < total {
        points.push((h.success_rate, h.mean_steps));
    }
    let last = Final {
        success_rate: h.success_rate,
        mean_steps_success: h.mean_steps_success,
        wall_seconds: report.outcome.wall.as_secs_f64(),
        env_steps: report.outcome.total_steps as f64,
    };
    Ok((points, last))
}

/// `results.md` of the lesson claim: the success and mean-steps curves, then the figures
/// after training.
fn lesson_markdown(
    curve_rows: &[(&str, Curves)],
    final_rows: &[(&str, Vec<Final>)],
    seeds: u64,
    checkpoint: u64,
    command: &str,
) -> String {
    let max_points = curve_rows
        .iter()
        .flat_map(|(_, curves)| curves.iter().map(Vec::len))
        .max()
        .unwrap_or(0);
    let mut t = String::new();
    let _ = writeln!(
        t,
        "Greedy success on 1,000 held-out (2,6) starts, mean (min–max) over {seeds} training seeds, against environment steps (`{command}`):\n"
    );
    curve_table(
        &mut t,
        curve_rows,
        max_points,
        checkpoint,
        |p| 100.0 * p.0,
        0,
        " %",
    );
    let _ = writeln!(t, "\nMean steps on the same starts (failures count 45):\n");
    curve_table(&mut t, curve_rows, max_points, checkpoint, |p| p.1, 1, "");
    let _ = writeln!(
        t,
        "\nAfter training (optimal mean steps: 8.16):\n\n| variant | held-out success | mean steps (successful) | env steps | wall time (s) |\n|---|---|---|---|---|"
    );
    for (label, finals) in final_rows {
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
            spread(&col(&|f| f.success_rate), 100.0, 1),
            spread(&col(&|f| f.mean_steps_success), 1.0, 2),
            spread(&col(&|f| f.env_steps), 1.0, 0),
            spread(&col(&|f| f.wall_seconds), 1.0, 1)
        );
    }
    t
}

/// Greedy success and mean steps on held-out starts every `every` environment steps: the
/// learning curve of one run.
struct Curve<'a> {
    every: u64,
    next: u64,
    env: PickPlace,
    view: crate::policy::AgentView,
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
                &mut Greedy::with_view(agent, self.view),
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

/// What `pickplace experiment bit-flip` runs.
#[derive(Clone, Debug, PartialEq)]
pub struct BitFlipSpec {
    /// Numbers of bits.
    pub bits: Vec<u32>,
    /// Training seeds 0..seeds per variant.
    pub seeds: u64,
    /// Folder for the runs and results.md.
    pub out: PathBuf,
}

/// The HER paper's bit-flip result: greedy success on 1,000 random starts after training DQN
/// and DQN + HER (future, k = 4) on n bits. `command` is the command line `results.md` names.
pub fn bit_flip_table(spec: &BitFlipSpec, command: &str) -> Result<ExperimentReport> {
    let (bits, seeds, out) = (&spec.bits, spec.seeds, &spec.out);
    let held_out = holdout_seeds(None, 1000);
    let mut t = String::new();
    let _ = writeln!(
        t,
        "Greedy success on 1,000 random bit-flip starts after 100·n episodes of n steps, mean (min–max) over {seeds} training seeds (`{command}`):\n\n| bits n | DQN | DQN + HER (future, k = 4) | wall time per run, DQN / HER (s) |\n|---|---|---|---|"
    );
    let mut rows = Vec::new();
    for &n in bits {
        let mut cells = Vec::new();
        let mut walls = Vec::new();
        let mut row = serde_json::json!({ "bits": n });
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
            let tag = if hindsight { "her" } else { "dqn" };
            row[tag] = serde_json::json!({ "success_rates": success, "mean_wall_seconds": wall });
        }
        rows.push(row);
        let _ = writeln!(
            t,
            "| {n} | {} | {} | {} |",
            cells[0],
            cells[1],
            walls.join(" / ")
        );
    }
    Ok(ExperimentReport {
        out: out.clone(),
        markdown: t,
        json: json_text(&serde_json::json!({ "table": rows }))?,
    })
}

/// `results.json` of the lesson claim: per variant, every seed's (success, mean steps) at each
/// checkpoint and its final figures.
fn lesson_json(
    curves: &[(&str, Curves)],
    finals: &[(&str, Vec<Final>)],
    checkpoint: u64,
) -> serde_json::Value {
    let variants: Vec<serde_json::Value> = curves
        .iter()
        .zip(finals)
        .map(|((label, curves), (_, finals))| {
            serde_json::json!({
                "variant": label,
                "curves": curves,
                "final": finals.iter().map(|f| serde_json::json!({
                    "success_rate": f.success_rate, "mean_steps_success": f.mean_steps_success,
                    "wall_seconds": f.wall_seconds, "env_steps": f.env_steps,
                })).collect::<Vec<_>>(),
            })
        })
        .collect();
    serde_json::json!({ "checkpoint_steps": checkpoint, "variants": variants })
}
