//! python › training: the Rust trainer in-process — a config from a preset or a nested dict
//! (checked by the crate's own validation), one run through `session::run` into the same run
//! folder as `pickplace train`, with the GIL released while it trains. A Python callback sees
//! every evaluation; it, or Ctrl-C, stops the run at the next episode boundary through the
//! run's `StopFlag`, so the folder is always complete.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict};

use pickplace_rl::aggregate::SeedTable;
use pickplace_rl::config::{TrainConfig, preset_names};
use pickplace_rl::experiment::SeedList;
use pickplace_rl::report::RunPlots;
use pickplace_rl::run::{FolderContents, PrepareError, RunFolder, RunSummary};
use pickplace_rl::session::{self, Note, Observer, RunOptions};
use pickplace_rl::train::{Event, StopFlag};

use crate::convert::{from_json, from_toml, run_error, table, value_error};

/// How often Python's signal handlers run while training (Ctrl-C raises `KeyboardInterrupt`
/// in them): at the first episode end this long after the last check.
const SIGNAL_CHECK: Duration = Duration::from_millis(100);

/// The largest held-out evaluation, as the CLI's `--holdout`.
const MAX_HOLDOUT: i64 = 10_000_000;

/// The config of a preset or of a nested dict (`config`, the TOML file's structure), then its
/// dotted-key `overrides` (`TrainConfig::with_overrides`, values read as TOML as `--set` reads
/// them), then the seed and episode count when given; validated.
pub fn resolve(
    preset: Option<&str>,
    config: Option<&Bound<'_, PyDict>>,
    overrides: &[(String, String)],
    seed: Option<i64>,
    episodes: Option<i64>,
) -> PyResult<TrainConfig> {
    let base = match (preset, config) {
        (Some(_), Some(_)) => {
            return Err(value_error(
                "give preset or config, not both (a preset's resolved config is \
                 pickplace_rl.resolve_config(preset=...), a dict to edit and pass as config)",
            ));
        }
        (None, None) => {
            return Err(value_error(format!(
                "give preset (one of {}) or config (a dict of the TOML file's structure)",
                preset_names().join(", ")
            )));
        }
        (Some(name), None) => TrainConfig::preset(name).map_err(value_error)?,
        (None, Some(dict)) => TrainConfig::from_table(table(dict, "")?).map_err(value_error)?,
    };
    let seed = match seed {
        Some(s) if s < 0 => {
            return Err(value_error(format!(
                "seed = {s} is invalid: expected 0..={}",
                i64::MAX
            )));
        }
        other => other.map(|s| s as u64),
    };
    let episodes = match episodes {
        Some(e) if e < 1 => {
            return Err(value_error(format!(
                "episodes = {e} is invalid: expected a positive count"
            )));
        }
        other => other.map(|e| e as u64),
    };
    base.resolved(overrides, seed, episodes)
        .map_err(value_error)
}

/// The resolved config as the nested dict of its TOML file.
pub fn to_dict<'py>(py: Python<'py>, config: &TrainConfig) -> PyResult<Bound<'py, PyAny>> {
    let value = toml::Value::try_from(config).map_err(value_error)?;
    from_toml(py, &value)
}

/// The resolved config of a preset or a dict, as a nested dict (every field, defaults
/// included).
#[pyfunction]
#[pyo3(signature = (preset=None, config=None, overrides=Vec::new(), seed=None, episodes=None))]
pub fn resolve_config<'py>(
    py: Python<'py>,
    preset: Option<&str>,
    config: Option<&Bound<'py, PyDict>>,
    overrides: Vec<(String, String)>,
    seed: Option<i64>,
    episodes: Option<i64>,
) -> PyResult<Bound<'py, PyAny>> {
    to_dict(py, &resolve(preset, config, &overrides, seed, episodes)?)
}

/// The resolved config as the TOML text of a run folder's `config.toml`.
#[pyfunction]
#[pyo3(signature = (preset=None, config=None, overrides=Vec::new(), seed=None, episodes=None))]
pub fn config_toml(
    preset: Option<&str>,
    config: Option<&Bound<'_, PyDict>>,
    overrides: Vec<(String, String)>,
    seed: Option<i64>,
    episodes: Option<i64>,
) -> PyResult<String> {
    Ok(resolve(preset, config, &overrides, seed, episodes)?.to_toml())
}

/// The names of the built-in presets.
#[pyfunction]
pub fn presets() -> Vec<&'static str> {
    preset_names()
}

/// Watches a run for Python: the callback at every evaluation, Python's signal handlers every
/// [`SIGNAL_CHECK`]; each under a re-acquired GIL. The first exception raised (by the callback
/// or a handler) raises the stop flag and is kept to be raised again once the run has ended.
struct PythonWatch {
    callback: Option<Py<PyAny>>,
    stop: StopFlag,
    error: Option<PyErr>,
    last_check: Instant,
}

impl PythonWatch {
    fn fail(&mut self, e: PyErr) {
        self.error.get_or_insert(e);
        self.stop.request();
    }
}

impl Observer for PythonWatch {
    fn on_event(&mut self, event: &Event<'_>) -> anyhow::Result<()> {
        if self.error.is_some() {
            return Ok(());
        }
        let evaluation = match event {
            Event::Evaluation { record, .. } if self.callback.is_some() => Some(*record),
            _ if self.last_check.elapsed() >= SIGNAL_CHECK => None,
            _ => return Ok(()),
        };
        self.last_check = Instant::now();
        let outcome = Python::attach(|py| -> PyResult<bool> {
            py.check_signals()?;
            let (Some(record), Some(callback)) = (evaluation, &self.callback) else {
                return Ok(true);
            };
            let value = serde_json::to_value(record).map_err(value_error)?;
            let answer = callback.call1(py, (from_json(py, &value)?,))?;
            // `False` (exactly) asks to stop, as a Stable-Baselines3 callback does.
            Ok(!answer.bind(py).cast::<PyBool>().is_ok_and(|b| !b.is_true()))
        });
        match outcome {
            Ok(true) => {}
            Ok(false) => self.stop.request(),
            Err(e) => self.fail(e),
        }
        Ok(())
    }

    /// The session's notes and warnings go to stderr, as `pickplace train` prints them.
    fn on_note(&mut self, note: &Note) {
        eprintln!("{note}");
    }
}

/// Trains the resolved config into the run folder `out` — a new or empty folder as it is, one
/// holding a run only with `force` (which clears it), anything else refused
/// (`RunFolder::prepare`) — with `holdout` held-out starts after training, calling `callback(record)` after every
/// evaluation. Returns `summary.json` as a dict. An exception of the callback (or a
/// `KeyboardInterrupt`) stops the run at the next episode boundary and is raised again once the
/// run folder is complete.
#[pyfunction]
#[pyo3(signature = (out, preset=None, config=None, overrides=Vec::new(), seed=None, episodes=None, holdout=1000, callback=None, force=false, threads=1))]
#[allow(clippy::too_many_arguments)]
pub fn train<'py>(
    py: Python<'py>,
    out: PathBuf,
    preset: Option<&str>,
    config: Option<&Bound<'py, PyDict>>,
    overrides: Vec<(String, String)>,
    seed: Option<i64>,
    episodes: Option<i64>,
    holdout: i64,
    callback: Option<Py<PyAny>>,
    force: bool,
    threads: i64,
) -> PyResult<Bound<'py, PyAny>> {
    let config = resolve(preset, config, &overrides, seed, episodes)?;
    if !(1..=256).contains(&threads) {
        return Err(value_error(format!(
            "threads = {threads} is invalid: expected 1..=256 threads for the greedy evaluations"
        )));
    }
    if !(0..=MAX_HOLDOUT).contains(&holdout) {
        return Err(value_error(format!(
            "holdout = {holdout} is invalid: expected 0..={MAX_HOLDOUT} held-out episodes"
        )));
    }
    if let Some(cb) = &callback
        && !cb.bind(py).is_callable()
    {
        return Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "callback must be callable (a function of one evaluation record), got {}",
            cb.bind(py).repr()?
        )));
    }
    // As `pickplace train`: the training state stays, so `pickplace train --resume` can
    // continue the run.
    let options = RunOptions {
        holdout: holdout as usize,
        keep_state: true,
        replace: force,
        ..RunOptions::new(&out)
    };
    let mut watch = PythonWatch {
        callback,
        stop: options.stop.clone(),
        error: None,
        last_check: Instant::now(),
    };
    // The run folder gets its training-progress plots, as `pickplace train`'s does.
    let mut plots = RunPlots::new();
    // The evaluation threads are the process's setting: set for this run, then put back.
    let before = pickplace_rl::eval::threads();
    pickplace_rl::eval::set_threads(threads as usize);
    let report = py.detach(|| session::run(&config, &options, &mut [&mut watch, &mut plots]));
    pickplace_rl::eval::set_threads(before);
    for warning in plots.take_warnings() {
        eprintln!("warning: {warning}");
    }
    if let Some(e) = watch.error {
        return Err(e);
    }
    let report = report.map_err(|e| match e.downcast_ref::<PrepareError>() {
        Some(PrepareError::HoldsRun(_)) => value_error(format!(
            "out = {:?} already holds a run; give another folder, or force=True to clear it and \
             train anew",
            out.display().to_string()
        )),
        Some(PrepareError::Refused { what, .. }) => value_error(format!(
            "out = {:?}: the folder is not empty and holds no run ({what}); give a new or empty \
             folder",
            out.display().to_string()
        )),
        _ => run_error(e),
    })?;
    let summary = serde_json::to_value(&report.summary).map_err(value_error)?;
    from_json(py, &summary)
}

/// The table `pickplace experiment seeds` ends with, from the runs' `summary.json` texts: its
/// markdown (`SeedTable::markdown`) and the table as JSON (`results.json`: rows and aggregates).
#[pyfunction]
pub fn seed_table(summaries: Vec<String>) -> PyResult<(String, String)> {
    let summaries = summaries
        .iter()
        .enumerate()
        .map(|(i, text)| {
            serde_json::from_str::<RunSummary>(text)
                .map_err(|e| value_error(format!("summary {i} is not a run summary: {e}")))
        })
        .collect::<PyResult<Vec<RunSummary>>>()?;
    let table = SeedTable::from_summaries(&summaries);
    let json = serde_json::to_string_pretty(&table).map_err(value_error)?;
    Ok((table.markdown(), json))
}

/// Training seeds as `pickplace experiment seeds --seeds` reads them (`0-9`, `0,3,5-7`:
/// sorted, each once), or a `ValueError` saying what is expected.
#[pyfunction]
pub fn parse_seeds(text: &str) -> PyResult<Vec<u64>> {
    text.parse::<SeedList>().map(|s| s.0).map_err(value_error)
}

/// `summary.json` of the run folder `root` as a dict when it holds a finished run of exactly
/// the config `config` (a dict of the TOML file's structure) whose held-out evaluation covered
/// `holdout` starts — the run `pickplace experiment` reads back rather than trains again
/// (`RunFolder::finished_run_of`); `None` otherwise, or when there is no run there.
#[pyfunction]
pub fn finished_run<'py>(
    py: Python<'py>,
    root: PathBuf,
    config: &Bound<'py, PyDict>,
    holdout: i64,
) -> PyResult<Option<Bound<'py, PyAny>>> {
    let config = TrainConfig::from_table(table(config, "")?).map_err(value_error)?;
    let Ok(FolderContents::Run(run)) = RunFolder::inspect(&root) else {
        return Ok(None);
    };
    let holdout = usize::try_from(holdout).map_err(value_error)?;
    match run.finished_run_of(&config, holdout) {
        Ok(Some(summary)) => {
            let value = serde_json::to_value(&summary).map_err(value_error)?;
            Ok(Some(from_json(py, &value)?))
        }
        Ok(None) | Err(_) => Ok(None),
    }
}
