//! cli › experiment seeds / ablation: one config over many training seeds, as the field's
//! reporting practice asks (rliable's IQM, min and bootstrap interval, from `aggregate`), and
//! several variants of it side by side. Runs already finished are read back, not re-run, so a
//! long grid completes across sessions.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::{Context as _, Result, bail};
use pickplace_rl::aggregate::{RunRow, SeedTable};
use pickplace_rl::config::TrainConfig;
use pickplace_rl::run::STATE_FILE;
use pickplace_rl::session::{self, RunOptions};
use serde_json::Value;

/// Training seeds as a list of ranges: `0-9`, `100-109`, `0,3,5-7`.
#[derive(Clone, Debug, PartialEq)]
pub struct SeedList(pub Vec<u64>);

impl FromStr for SeedList {
    type Err = String;
    fn from_str(text: &str) -> Result<SeedList, String> {
        let bad = || format!("{text:?}: expected seeds such as 0-9 or 0,3,5-7");
        let mut seeds = Vec::new();
        for part in text.split(',') {
            let (lo, hi) = match part.split_once('-') {
                Some((a, b)) => (a.trim().parse(), b.trim().parse()),
                None => (part.trim().parse(), part.trim().parse()),
            };
            let (lo, hi): (u64, u64) = (lo.map_err(|_| bad())?, hi.map_err(|_| bad())?);
            if hi < lo || hi - lo >= 10_000 {
                return Err(bad());
            }
            seeds.extend(lo..=hi);
        }
        seeds.sort_unstable();
        seeds.dedup();
        Ok(SeedList(seeds))
    }
}

/// A dotted-key override `key=value` (`agent.optimizer.learn_rate=5e-4`).
pub fn parse_override(text: &str) -> Result<(String, String), String> {
    match text.split_once('=') {
        Some((k, v)) if !k.trim().is_empty() => Ok((k.trim().into(), v.trim().into())),
        _ => Err(format!(
            "{text:?}: expected key=value, e.g. agent.optimizer.learn_rate=5e-4"
        )),
    }
}

/// A variant of an ablation: `LABEL:key=value;key=value` (no overrides: the base config).
#[derive(Clone, Debug, PartialEq)]
pub struct Variant {
    /// Its label in the table and its folder's name.
    pub label: String,
    /// Its overrides.
    pub overrides: Vec<(String, String)>,
}

impl FromStr for Variant {
    type Err = String;
    fn from_str(text: &str) -> Result<Variant, String> {
        let (label, rest) = text.split_once(':').unwrap_or((text, ""));
        let label = label.trim();
        let plain = !label.is_empty()
            && label
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '+'));
        if !plain {
            return Err(format!(
                "{text:?}: expected LABEL:key=value;key=value with a plain label (letters, digits, - _ . +)"
            ));
        }
        let overrides = rest
            .split(';')
            .filter(|s| !s.trim().is_empty())
            .map(parse_override)
            .collect::<Result<_, _>>()?;
        Ok(Variant {
            label: label.into(),
            overrides,
        })
    }
}

/// Trains `config` once per seed into `out/seed-<s>/` (a run already finished there with the
/// same config is read back instead) and returns the table of their summaries.
pub fn seed_runs(config: &TrainConfig, seeds: &[u64], out: &Path) -> Result<SeedTable> {
    let mut summaries = Vec::new();
    for &seed in seeds {
        let config = TrainConfig {
            seed,
            ..config.clone()
        };
        let root = out.join(format!("seed-{seed}"));
        let summary = match finished(&root, &config)? {
            Some(summary) => {
                eprintln!("{}: finished before, read back", root.display());
                summary
            }
            None if same_config(&root, &config) && root.join(STATE_FILE).is_file() => {
                // Killed or interrupted: continue it from its training state, to the same
                // records as a run never stopped.
                let from = session::Resume::open(&root, None)?;
                eprintln!(
                    "{}: resuming seed {seed} from episode {}",
                    root.display(),
                    from.done
                );
                let report = session::resume(from, &RunOptions::new(&root), &mut [])?;
                serde_json::to_value(&report.summary)?
            }
            None => {
                eprintln!("{}: training seed {seed}", root.display());
                let report = session::run(&config, &RunOptions::new(&root), &mut [])?;
                serde_json::to_value(&report.summary)?
            }
        };
        summaries.push(summary);
    }
    SeedTable::from_summaries(&summaries).map_err(anyhow::Error::msg)
}

/// Whether `root` holds a run of exactly `config`.
pub fn same_config(root: &Path, config: &TrainConfig) -> bool {
    std::fs::read_to_string(root.join("config.toml"))
        .ok()
        .and_then(|t| TrainConfig::from_toml(&t).ok())
        .is_some_and(|c| &c == config)
}

/// The summary of a finished run of exactly `config` in `root`, if there is one: training
/// ended on its own (not interrupted) and the held-out evaluation covered the experiment's
/// [`HOLDOUT`] starts.
fn finished(root: &Path, config: &TrainConfig) -> Result<Option<Value>> {
    let path = root.join("summary.json");
    if !path.is_file() || !same_config(root, config) {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let summary: Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let complete = summary["stop"]["kind"] != "interrupted"
        && summary["holdout"]["episodes"].as_u64() == Some(HOLDOUT as u64);
    Ok(complete.then_some(summary))
}

/// Held-out starts of every run of an experiment (`RunOptions::new`'s).
const HOLDOUT: usize = 1000;

/// `pickplace experiment seeds`: the config over `seeds`, as a markdown report.
pub fn seeds(config: &TrainConfig, seeds: &[u64], out: &Path, command: &str) -> Result<String> {
    let table = seed_runs(config, seeds, out)?;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "`{}` over training seeds {} (`{command}`); held-out success and mean steps on 1,000 held-out starts, failures counted at the step limit:\n",
        config.name,
        seed_text(seeds)
    );
    t.push_str(&table.markdown());
    write_json(out, &table)?;
    Ok(t)
}

/// `pickplace experiment ablation`: each variant of the base config over the same seeds, one
/// row per variant: the IQM and its interval, the worst seed, the median env steps and wall.
pub fn ablation(
    base: &TrainConfig,
    variants: &[Variant],
    seeds: &[u64],
    out: &Path,
    command: &str,
) -> Result<String> {
    if variants.is_empty() {
        bail!(
            "--variant: give at least one, e.g. --variant base --variant 'lr:agent.optimizer.learn_rate=5e-4'"
        );
    }
    let mut t = String::new();
    let _ = writeln!(
        t,
        "Ablation of `{}` over training seeds {} (`{command}`); each cell: IQM [95 % bootstrap interval] over the seeds, min (or max) the worst seed:\n\n| variant | held-out success (%) | worst success (%) | optimality gap | worst gap | env steps (median) | wall time (s, median) |\n|---|---|---|---|---|---|---|",
        base.name,
        seed_text(seeds)
    );
    let mut tables = Vec::new();
    for v in variants {
        let config = base
            .with_overrides(&v.overrides)
            .with_context(|| format!("variant {}", v.label))?;
        let table = seed_runs(&config, seeds, &out.join(&v.label))?;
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
    write_json(out, &json)?;
    Ok(t)
}

/// Which seed is the worst of a figure: the lowest (success) or the highest (gap).
#[derive(Clone, Copy)]
pub enum Worst {
    Min,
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
    pickplace_rl::stats::quantile_sorted(&xs, 0.5)
}

fn write_json(out: &Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    pickplace_rl::run::write_atomic(&out.join("results.json"), text.as_bytes())?;
    Ok(())
}

/// `0–9` for a contiguous list, else the list.
fn seed_text(seeds: &[u64]) -> String {
    match (seeds.first(), seeds.last()) {
        (Some(a), Some(b)) if (b - a) as usize + 1 == seeds.len() && a != b => format!("{a}–{b}"),
        _ => seeds
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(", "),
    }
}

/// The default folder of an experiment over `config`.
pub fn default_out(kind: &str, config: &TrainConfig) -> PathBuf {
    PathBuf::from("runs/experiments").join(format!("{kind}-{}", config.name))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_lists_parse_ranges_and_refuse_nonsense() {
        let p = |s: &str| s.parse::<SeedList>().map(|l| l.0);
        assert_eq!(p("0-3").unwrap(), [0, 1, 2, 3]);
        assert_eq!(p("5,1-2,2").unwrap(), [1, 2, 5]);
        assert_eq!(p("100-109").unwrap().len(), 10);
        for bad in ["", "3-1", "a", "1-", "0-99999"] {
            assert!(p(bad).unwrap_err().contains("expected seeds"), "{bad}");
        }
    }

    #[test]
    fn variants_parse_a_label_and_overrides() {
        let v: Variant = "n3:agent.n_step=3; agent.optimizer.learn_rate=1e-3"
            .parse()
            .unwrap();
        assert_eq!(v.label, "n3");
        assert_eq!(
            v.overrides,
            [
                ("agent.n_step".into(), "3".into()),
                ("agent.optimizer.learn_rate".into(), "1e-3".into())
            ]
        );
        assert_eq!("base".parse::<Variant>().unwrap().overrides, []);
        assert!("../x:a=1".parse::<Variant>().is_err());
        assert!("x:novalue".parse::<Variant>().is_err());
    }

    #[test]
    fn seed_text_names_ranges() {
        assert_eq!(seed_text(&[0, 1, 2]), "0–2");
        assert_eq!(seed_text(&[0, 2]), "0, 2");
        assert_eq!(seed_text(&[4]), "4");
    }
}
