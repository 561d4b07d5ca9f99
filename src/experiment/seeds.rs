//! experiment › seeds: one config over many training seeds, as the field's reporting practice
//! asks (rliable's IQM, min and bootstrap interval, from `aggregate`), and several variants of
//! it side by side. Runs already finished are read back, not re-run, and killed ones resumed,
//! so a long grid completes across sessions.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context as _, Result, bail};
use serde_json::Value;

use super::{ExperimentReport, Log, SeedList, Variant, json_text};
use crate::aggregate::{RunRow, SeedTable};
use crate::config::TrainConfig;
use crate::run::{FolderContents, RunFolder, RunSummary};
use crate::session::{self, RunOptions};

/// Held-out starts of every run of an experiment (`RunOptions::new`'s).
pub const HOLDOUT: usize = 1000;

/// The summary of seed `seed` of `config` in `root`: read back when `root` holds that run
/// finished (same config, not interrupted, [`HOLDOUT`] held-out starts), resumed from its
/// training state when it holds it unfinished, else trained (clearing a run of another config
/// or an unfinished one without a state; anything that is not a run is refused, never
/// cleared).
pub fn seed_run(config: &TrainConfig, root: &Path, log: Log<'_>) -> Result<RunSummary> {
    let seed = config.seed;
    if let FolderContents::Run(run) = RunFolder::inspect(root)? {
        if let Some(summary) = run.finished_run_of(config, HOLDOUT)? {
            log(&format!("{}: finished before, read back", root.display()));
            return Ok(summary);
        }
        if run.is_run_of(config) && run.has_state() {
            // Killed or interrupted: continue it from its training state, to the same records
            // as a run never stopped.
            let from = session::Resume::open(root, None)?;
            log(&format!(
                "{}: resuming seed {seed} from episode {}",
                root.display(),
                from.done
            ));
            return Ok(session::resume(from, &RunOptions::new(root), &mut [])?.summary);
        }
    }
    log(&format!(
        "{}: training seed {seed} ({})",
        root.display(),
        config.name
    ));
    Ok(session::run(config, &RunOptions::new(root), &mut [])?.summary)
}

/// Trains `config` once per seed into `out/seed-<s>/` (see [`seed_run`]) and returns the
/// table of their summaries.
pub fn seed_runs(
    config: &TrainConfig,
    seeds: &[u64],
    out: &Path,
    log: Log<'_>,
) -> Result<SeedTable> {
    let mut summaries = Vec::new();
    for &seed in seeds {
        let config = TrainConfig {
            seed,
            ..config.clone()
        };
        summaries.push(seed_run(&config, &out.join(format!("seed-{seed}")), log)?);
    }
    Ok(SeedTable::from_summaries(&summaries))
}

/// `pickplace experiment seeds`: `config` over `seeds` into `out`; `command` is the command
/// line `results.md` names.
pub fn seeds(
    config: &TrainConfig,
    seeds: &SeedList,
    out: &Path,
    command: &str,
    log: Log<'_>,
) -> Result<ExperimentReport> {
    let table = seed_runs(config, &seeds.0, out, log)?;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "`{}` over training seeds {} (`{command}`); held-out success and mean steps on 1,000 held-out starts, failures counted at the step limit:\n",
        config.name,
        seeds.text()
    );
    t.push_str(&table.markdown());
    Ok(ExperimentReport {
        out: out.to_path_buf(),
        markdown: t,
        json: json_text(&table)?,
    })
}

/// `pickplace experiment ablation`: each variant of the base config over the same seeds, one
/// row per variant: the IQM and its interval, the worst seed, the median env steps and wall.
/// Labels must differ (each names its variant's folder).
pub fn ablation(
    base: &TrainConfig,
    variants: &[Variant],
    seeds: &SeedList,
    out: &Path,
    command: &str,
    log: Log<'_>,
) -> Result<ExperimentReport> {
    if variants.is_empty() {
        bail!(
            "--variant: give at least one, e.g. --variant base --variant 'lr:agent.optimizer.learn_rate=5e-4'"
        );
    }
    for (k, v) in variants.iter().enumerate() {
        if variants[..k].iter().any(|w| w.label == v.label) {
            bail!(
                "--variant {}: two variants are labelled {:?}; expected one label per variant \
                 (each names its folder and its row)",
                v.label,
                v.label
            );
        }
    }
    let mut t = String::new();
    let _ = writeln!(
        t,
        "Ablation of `{}` over training seeds {} (`{command}`); each cell: IQM [95 % bootstrap interval] over the seeds, min (or max) the worst seed:\n\n| variant | held-out success (%) | worst success (%) | optimality gap | worst gap | env steps (median) | wall time (s, median) |\n|---|---|---|---|---|---|---|",
        base.name,
        seeds.text()
    );
    let mut tables = Vec::new();
    for v in variants {
        let config = base
            .with_overrides(&v.overrides)
            .with_context(|| format!("variant {}", v.label))?;
        let table = seed_runs(&config, &seeds.0, &out.join(&v.label), log)?;
        let [success, worst_success] = iqm_cells(&table, "held-out success (%)", Worst::Min);
        let [gap, worst_gap] = iqm_cells(&table, "optimality gap", Worst::Max);
        let _ = writeln!(
            t,
            "| {} | {success} | {worst_success} | {gap} | {worst_gap} | {:.0} | {:.1} |",
            v.label,
            median_of(&table, |r| r.env_steps as f64),
            median_of(&table, |r| r.wall_seconds),
        );
        tables.push((v.label.clone(), table));
    }
    for (label, table) in &tables {
        let _ = write!(t, "\n### {label}\n\n{}", table.markdown());
    }
    let json: serde_json::Map<String, Value> = tables
        .iter()
        .map(|(l, t)| Ok((l.clone(), serde_json::to_value(t)?)))
        .collect::<Result<_, serde_json::Error>>()?;
    Ok(ExperimentReport {
        out: out.to_path_buf(),
        markdown: t,
        json: json_text(&json)?,
    })
}

/// Which seed is the worst of a figure: the lowest (success) or the highest (gap).
#[derive(Clone, Copy, Debug)]
pub enum Worst {
    /// The lowest value.
    Min,
    /// The highest value.
    Max,
}

/// The cells of `metric` as the seed tables show them: "IQM [95 % interval]" and the worst
/// seed; dashes when the table has no such figure.
pub fn iqm_cells(table: &SeedTable, metric: &str, worst: Worst) -> [String; 2] {
    table.aggregates.iter().find(|m| m.metric == metric).map_or(
        ["—".to_string(), "—".to_string()],
        |m| {
            let a = &m.aggregate;
            [
                format!(
                    "{} [{}, {}]",
                    m.show(a.iqm),
                    m.show(a.iqm_interval.low),
                    m.show(a.iqm_interval.high)
                ),
                m.show(match worst {
                    Worst::Min => a.min,
                    Worst::Max => a.max,
                }),
            ]
        },
    )
}

/// The median over the table's runs of `f`.
pub fn median_of(table: &SeedTable, f: fn(&RunRow) -> f64) -> f64 {
    let mut xs: Vec<f64> = table.rows.iter().map(f).collect();
    xs.sort_by(f64::total_cmp);
    crate::stats::quantile_sorted(&xs, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("pickplace-seeds-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn quiet() -> impl FnMut(&str) {
        |_: &str| {}
    }

    /// A seed's run is trained once, then read back (not trained again) while its config is
    /// the same; a different config trains anew over it. A folder that is not a run is never
    /// cleared: it is refused, naming what is in it.
    #[test]
    fn seed_runs_are_read_back_and_foreign_folders_refused() {
        let out = tmp("readback");
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.training.max_episodes = 15;
        let mut lines = Vec::new();
        let mut log = |l: &str| lines.push(l.to_string());
        let first = seed_runs(&config, &[3], &out, &mut log).unwrap();
        let again = seed_runs(&config, &[3], &out, &mut log).unwrap();
        assert_eq!(first.rows, again.rows);
        assert!(
            lines[0].ends_with("training seed 3 (fast-1obj)"),
            "{lines:?}"
        );
        assert!(
            lines[1].ends_with("finished before, read back"),
            "{lines:?}"
        );
        config.training.max_episodes = 16;
        seed_runs(&config, &[3], &out, &mut quiet()).unwrap();
        assert_eq!(
            RunFolder::open(&out.join("seed-3"))
                .unwrap()
                .summary()
                .unwrap()
                .unwrap()
                .episodes,
            16
        );
        let foreign = out.join("seed-4");
        std::fs::create_dir_all(&foreign).unwrap();
        std::fs::write(foreign.join("notes.txt"), "mine").unwrap();
        let e = format!(
            "{:#}",
            seed_runs(&config, &[4], &out, &mut quiet()).unwrap_err()
        );
        assert!(e.contains("notes.txt") && e.contains("not a run"), "{e}");
        assert_eq!(
            std::fs::read_to_string(foreign.join("notes.txt")).unwrap(),
            "mine"
        );
        std::fs::remove_dir_all(out).unwrap();
    }

    /// Two variants of one label would train into one folder and give two rows no one can
    /// tell apart: refused before anything is trained.
    #[test]
    fn an_ablation_refuses_two_variants_of_one_label() {
        let out = tmp("labels");
        let config = TrainConfig::preset("fast-1obj").unwrap();
        let variants: Vec<Variant> = ["a:seed=1", "a:seed=2"]
            .iter()
            .map(|v| v.parse().unwrap())
            .collect();
        let seeds: SeedList = "0".parse().unwrap();
        let e = ablation(&config, &variants, &seeds, &out, "", &mut quiet())
            .unwrap_err()
            .to_string();
        assert!(e.contains("two variants are labelled \"a\""), "{e}");
        assert!(!out.exists());
    }
}
