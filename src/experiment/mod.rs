//! experiment: the project's experiments, above the session — one config over many seeds and
//! variants of it side by side ([`seeds`]), robustness under noise ([`robustness`]), success
//! against the number of objects ([`scale`]), the lesson's DQN-vs-HER claim and the HER
//! paper's bit-flip result ([`lesson`]), and the evaluation protocol of `pickplace eval`
//! ([`evaluation`]). Each takes typed arguments and returns an [`ExperimentReport`] (the
//! markdown of `results.md` and the JSON of `results.json`), so the CLI, `sweep.py` and the
//! tests call one API; what an experiment says while it runs goes to a [`Log`]. Runs already
//! finished are read back, not trained again, and killed ones resumed, so a long grid
//! completes across sessions.

pub mod evaluation;
pub mod lesson;
pub mod robustness;
pub mod scale;
pub mod seeds;

use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::{Context as _, Result};

use crate::config::TrainConfig;
use crate::run::write_atomic;

/// Where an experiment's progress lines go (the CLI: stderr).
pub type Log<'a> = &'a mut dyn FnMut(&str);

/// What an experiment reports: `results.md` and `results.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct ExperimentReport {
    /// The folder the results belong in.
    pub out: PathBuf,
    /// `results.md`.
    pub markdown: String,
    /// `results.json`.
    pub json: String,
}

impl ExperimentReport {
    /// Writes `results.md` and `results.json` into [`ExperimentReport::out`].
    pub fn write(&self) -> Result<()> {
        write_atomic(&self.out.join("results.json"), self.json.as_bytes())?;
        write_atomic(&self.out.join("results.md"), self.markdown.as_bytes())?;
        Ok(())
    }
}

/// `value` as `results.json` writes it: pretty JSON.
fn json_text(value: &impl serde::Serialize) -> Result<String> {
    Ok(serde_json::to_string_pretty(value)?)
}

/// The config a preset names, or the TOML config file at `file` — named after the file unless
/// it sets `name` itself, so runs of `my.toml` go to `runs/my`.
pub fn load_config(preset: Option<&str>, file: Option<&Path>) -> Result<TrainConfig> {
    Ok(match (preset, file) {
        (Some(name), _) => TrainConfig::preset(name)?,
        (None, Some(path)) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read config {}", path.display()))?;
            let mut config = TrainConfig::from_toml(&text)
                .with_context(|| format!("in config {}", path.display()))?;
            let names_itself = text
                .parse::<toml::Table>()
                .is_ok_and(|t| t.contains_key("name"));
            if let (false, Some(stem)) = (names_itself, path.file_stem()) {
                config.name = stem.to_string_lossy().into_owned();
                config.validate()?;
            }
            config
        }
        (None, None) => anyhow::bail!("a config is needed: a preset or a TOML file"),
    })
}

/// A preset name, or a path ending in `.toml`.
pub fn load_preset_or_file(source: &str) -> Result<TrainConfig> {
    if source.ends_with(".toml") {
        load_config(None, Some(Path::new(source)))
    } else {
        load_config(Some(source), None)
    }
}

/// Training seeds as a list of ranges: `0-9`, `100-109`, `0,3,5-7` (sorted, each once; at
/// most 10,000 per range).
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

impl SeedList {
    /// `0–9` for a contiguous list, else the list.
    pub fn text(&self) -> String {
        let seeds = &self.0;
        match (seeds.first(), seeds.last()) {
            (Some(a), Some(b)) if (b - a) as usize + 1 == seeds.len() && a != b => {
                format!("{a}–{b}")
            }
            _ => seeds
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(", "),
        }
    }
}

/// A dotted-key override `key=value` (`agent.optimizer.learn_rate=5e-4`); the value is checked
/// when it is applied ([`TrainConfig::with_overrides`]: one value on one line).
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
    /// Its label in the table and its folder's name (under the experiment's folder).
    pub label: String,
    /// Its overrides.
    pub overrides: Vec<(String, String)>,
}

impl FromStr for Variant {
    type Err = String;
    fn from_str(text: &str) -> Result<Variant, String> {
        let (label, rest) = text.split_once(':').unwrap_or((text, ""));
        let label = label.trim();
        // The label names a folder inside the experiment's: letters, digits, - _ . +, and not
        // `.` or `..` (which would be the folder itself, or its parent).
        let plain = !label.is_empty()
            && label
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '+'))
            && !label.chars().all(|c| c == '.');
        if !plain {
            return Err(format!(
                "{text:?}: expected LABEL:key=value;key=value with a plain label (letters, \
                 digits, - _ . +; not . or ..)"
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

/// The default folder of an experiment of `kind` over `config`:
/// `runs/experiments/<kind>-<name>`.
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
        // `.` would be the experiment's folder itself, `..` its parent.
        for label in [".", "..", "...", ".:a=1", "..:seed=1"] {
            assert!(label.parse::<Variant>().is_err(), "{label}");
        }
        assert_eq!("v1.5:a=1".parse::<Variant>().unwrap().label, "v1.5");
    }

    #[test]
    fn seed_text_names_ranges() {
        let text = |s: &[u64]| SeedList(s.to_vec()).text();
        assert_eq!(text(&[0, 1, 2]), "0–2");
        assert_eq!(text(&[0, 2]), "0, 2");
        assert_eq!(text(&[4]), "4");
    }
}
