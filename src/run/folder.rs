//! run › folder: the one definition of a run folder, and its writers. A folder is a run when
//! its `run.json` names a format this build knows (1), or — written before the format was
//! versioned — when it holds `episodes.csv` without `run.json` (format 0: read by the
//! monitor, plots and resume, never cleared). [`RunFolder`] opens one and reads
//! its files, each a regular file inside the folder under a stated bound; [`RunFolder::prepare`]
//! makes a folder ready for a new run under its lock, clearing only a run of format 1 or later;
//! [`RunDir`] writes the records of a run being trained.

use std::fs;
use std::io::Read as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::atomic::write_atomic;
use super::lock::{LOCK_FILE, LockError, RunLock};
use super::state::STATE_FILE;
use super::summary::RunSummary;
use crate::config::TrainConfig;
use crate::error::WriteError;
use crate::records::{Record, RecordError, RecordWriter};
use crate::train::{EpisodeRecord, EvaluationRecord, StopReason};

/// The run folder format this build writes (`run.json`), versioned apart from the crate. A
/// folder without `run.json` was written before the format was versioned (format 0: the same
/// layout, with `agent-final/` from a2ae65b on) and still reads; a newer format is refused.
pub const RUN_FORMAT: u32 = 1;

/// `run.json`: what wrote a run folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunFormat {
    /// [`RUN_FORMAT`] when written by this build.
    pub format: u32,
    /// The pickplace-rl version that wrote it (for information).
    pub crate_version: String,
}

/// Most bytes read of `config.toml`, `summary.json` and `run.json`.
pub const MAX_SMALL_FILE: u64 = 1 << 20;
/// Most bytes of a CSV of a run folder whose config is unknown (a folder of CSVs only).
pub const MAX_RECORDS_BYTES: u64 = 1 << 30;
/// Most bytes a CSV row of a run folder can take (an episode row is eleven numbers of at most
/// 24 characters each); a CSV is read only up to `(max_episodes + 1)` such rows.
const MAX_ROW_BYTES: u64 = 512;

/// A run folder could not be opened or read: what, and why.
#[derive(Debug, thiserror::Error)]
pub enum RunFolderError {
    /// No run there.
    #[error("{path} is not a run folder: {detail}")]
    NotARun { path: String, detail: String },
    /// A run of a format this build does not read.
    #[error(
        "{path} is a run folder of format {format} (written by pickplace-rl {crate_version}); \
         this build reads formats up to {RUN_FORMAT}: use a newer build"
    )]
    Newer {
        path: String,
        format: u32,
        crate_version: String,
    },
    /// One of its files is not what a run folder holds.
    #[error("{path}: {detail}")]
    File { path: String, detail: String },
    /// A CSV that does not read as its records.
    #[error(transparent)]
    Records(#[from] RecordError),
}

/// What a path holds, for a command about to start a run there.
#[derive(Debug)]
pub enum FolderContents {
    /// Nothing: it does not exist.
    Missing,
    /// A folder holding nothing, or only a lock file and the temporary files of interrupted
    /// writes.
    Empty,
    /// A run folder.
    Run(RunFolder),
    /// Something else (described): never cleared.
    Other(String),
}

/// An existing run folder, opened (see the module doc for what counts as one).
#[derive(Clone, Debug)]
pub struct RunFolder {
    root: PathBuf,
    format: u32,
}

impl RunFolder {
    /// What `root` holds.
    pub fn inspect(root: &Path) -> Result<FolderContents, RunFolderError> {
        let stat = match fs::metadata(root) {
            Ok(stat) => stat,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Ok(FolderContents::Missing);
            }
            Err(e) => return Err(file_error(root, format!("cannot read: {e}"))),
        };
        if !stat.is_dir() {
            return Ok(FolderContents::Other("a file, not a folder".into()));
        }
        let entries =
            fs::read_dir(root).map_err(|e| file_error(root, format!("cannot list: {e}")))?;
        let mut names: Vec<String> = entries
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n != LOCK_FILE && !is_leftover(n))
            .collect();
        if names.is_empty() {
            return Ok(FolderContents::Empty);
        }
        match RunFolder::open(root) {
            Ok(run) => Ok(FolderContents::Run(run)),
            Err(RunFolderError::NotARun { .. }) => {
                names.sort();
                let shown = names.iter().take(5).cloned().collect::<Vec<_>>().join(", ");
                let more = if names.len() > 5 { ", …" } else { "" };
                Ok(FolderContents::Other(format!(
                    "a folder that is not a run (it holds {shown}{more}, and no run.json)"
                )))
            }
            Err(e) => Err(e),
        }
    }

    /// Opens the run folder `root`: an error when it is not a folder, not a run, or a run of a
    /// newer format (or its `run.json` does not read).
    pub fn open(root: &Path) -> Result<RunFolder, RunFolderError> {
        let not_a_run = |detail: &str| RunFolderError::NotARun {
            path: root.display().to_string(),
            detail: detail.into(),
        };
        if !root.is_dir() {
            return Err(not_a_run("not a folder"));
        }
        let format = match read_small(root, "run.json")? {
            Some(text) => {
                let marker: RunFormat = serde_json::from_str(&text).map_err(|e| {
                    file_error(
                        &root.join("run.json"),
                        format!("not a run format marker: {e}"),
                    )
                })?;
                if marker.format > RUN_FORMAT {
                    return Err(RunFolderError::Newer {
                        path: root.display().to_string(),
                        format: marker.format,
                        crate_version: marker.crate_version,
                    });
                }
                marker.format
            }
            None if is_regular(&root.join("episodes.csv")) => 0,
            None => {
                return Err(not_a_run(
                    "no run.json, and no episodes.csv of an older run",
                ));
            }
        };
        Ok(RunFolder {
            root: root.to_path_buf(),
            format,
        })
    }

    /// Makes `root` ready for a new run and takes its lock: a missing or empty folder is used as
    /// it is; a run of format 1 or later is cleared when `replace` (everything but the lock
    /// file goes, `saved/` included) and refused otherwise; an older run (format 0) and anything
    /// that is not a run are refused, naming what is there. What interrupted writes left is
    /// removed (returned, for a note).
    pub fn prepare(root: &Path, replace: bool) -> Result<(RunLock, Vec<PathBuf>), PrepareError> {
        let lock = RunLock::acquire(root)?;
        match RunFolder::inspect(root)? {
            FolderContents::Missing | FolderContents::Empty => {}
            FolderContents::Run(run) if run.format >= 1 && replace => run.clear_under(&lock)?,
            FolderContents::Run(run) if run.format >= 1 => {
                return Err(PrepareError::HoldsRun(root.display().to_string()));
            }
            FolderContents::Run(_) => {
                return Err(PrepareError::Refused {
                    path: root.display().to_string(),
                    what: "a run folder of an older build (no run.json): it is read, never \
                           cleared"
                        .into(),
                });
            }
            FolderContents::Other(what) => {
                return Err(PrepareError::Refused {
                    path: root.display().to_string(),
                    what,
                });
            }
        }
        let removed = clean_leftovers(root)?;
        Ok((lock, removed))
    }

    /// Removes everything in the folder but its lock file, which `lock` holds (the file stays,
    /// so no other process can lock a new one meanwhile).
    pub(crate) fn clear_under(&self, lock: &RunLock) -> Result<(), WriteError> {
        let err = |path: &Path, source| WriteError {
            path: path.display().to_string(),
            source,
        };
        let entries = fs::read_dir(&self.root).map_err(|e| err(&self.root, e))?;
        for entry in entries {
            let entry = entry.map_err(|e| err(&self.root, e))?;
            let path = entry.path();
            if path == lock.path() {
                continue;
            }
            let dir = entry.file_type().is_ok_and(|t| t.is_dir());
            let removed = if dir {
                fs::remove_dir_all(&path)
            } else {
                fs::remove_file(&path)
            };
            removed.map_err(|e| err(&path, e))?;
        }
        Ok(())
    }

    /// The folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Its format: [`RUN_FORMAT`] or older (0: no `run.json`).
    pub fn format(&self) -> u32 {
        self.format
    }

    /// `config.toml` as written.
    pub fn config_text(&self) -> Result<String, RunFolderError> {
        read_small(&self.root, "config.toml")?
            .ok_or_else(|| file_error(&self.root.join("config.toml"), "missing"))
    }

    /// The run's resolved config.
    pub fn config(&self) -> Result<TrainConfig, RunFolderError> {
        TrainConfig::from_toml(&self.config_text()?)
            .map_err(|e| file_error(&self.root.join("config.toml"), format!("{e:#}")))
    }

    /// Whether the folder holds a run of exactly `config`.
    pub fn is_run_of(&self, config: &TrainConfig) -> bool {
        self.config().is_ok_and(|c| &c == config)
    }

    /// `summary.json`, `None` while the run has none (still going, or killed).
    pub fn summary(&self) -> Result<Option<RunSummary>, RunFolderError> {
        let Some(text) = read_small(&self.root, "summary.json")? else {
            return Ok(None);
        };
        serde_json::from_str(&text).map(Some).map_err(|e| {
            file_error(
                &self.root.join("summary.json"),
                format!("not a run summary: {e}"),
            )
        })
    }

    /// The summary of a finished run of exactly `config` with `holdout` held-out starts:
    /// training ended on its own (not interrupted) and its held-out evaluation covered those
    /// starts. `None` for an unfinished run, or a run of another config.
    pub fn finished_run_of(
        &self,
        config: &TrainConfig,
        holdout: usize,
    ) -> Result<Option<RunSummary>, RunFolderError> {
        if !self.is_run_of(config) {
            return Ok(None);
        }
        Ok(self.summary()?.filter(|s| {
            s.stop != StopReason::Interrupted
                && s.holdout
                    .as_ref()
                    .map_or(holdout == 0, |h| h.summary.episodes == holdout)
        }))
    }

    /// Whether the folder holds a training state to resume from.
    pub fn has_state(&self) -> bool {
        is_regular(&self.root.join(STATE_FILE))
    }

    /// `episodes.csv`, read up to the rows `config` (the run's) can have written — or, for a
    /// folder whose config is unknown, up to [`MAX_RECORDS_BYTES`].
    pub fn episodes(
        &self,
        config: Option<&TrainConfig>,
    ) -> Result<Vec<EpisodeRecord>, RunFolderError> {
        self.records("episodes.csv", config)
    }

    /// `evaluations.csv`, read as [`RunFolder::episodes`] reads `episodes.csv`.
    pub fn evaluations(
        &self,
        config: Option<&TrainConfig>,
    ) -> Result<Vec<EvaluationRecord>, RunFolderError> {
        self.records("evaluations.csv", config)
    }

    fn records<R: Record>(
        &self,
        name: &str,
        config: Option<&TrainConfig>,
    ) -> Result<Vec<R>, RunFolderError> {
        let bound = config.map_or(MAX_RECORDS_BYTES, |c| {
            (c.training.max_episodes.saturating_add(1)).saturating_mul(MAX_ROW_BYTES)
        });
        let path = self.root.join(name);
        let bytes =
            read_inside(&self.root, name, bound)?.ok_or_else(|| file_error(&path, "missing"))?;
        Ok(crate::records::read_from(
            &bytes[..],
            &path.display().to_string(),
        )?)
    }
}

/// Why a folder could not be made ready for a run.
#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    /// Its lock is held, or could not be taken.
    #[error(transparent)]
    Lock(#[from] LockError),
    /// It holds a run, and replacing it was not asked for.
    #[error("{0} already holds a run")]
    HoldsRun(String),
    /// It holds something that is never cleared.
    #[error("{path} holds {what}: give a new or empty folder")]
    Refused { path: String, what: String },
    /// It could not be read.
    #[error(transparent)]
    Folder(#[from] RunFolderError),
    /// It could not be cleared.
    #[error(transparent)]
    Write(#[from] WriteError),
}

fn file_error(path: &Path, detail: impl Into<String>) -> RunFolderError {
    RunFolderError::File {
        path: path.display().to_string(),
        detail: detail.into(),
    }
}

/// Whether `path` is a regular file itself (not a link to one).
fn is_regular(path: &Path) -> bool {
    fs::symlink_metadata(path).is_ok_and(|m| m.is_file())
}

/// The temporary files and folders interrupted atomic writes leave: `.<name>.<random>.tmp`.
fn is_leftover(name: &str) -> bool {
    name.starts_with('.') && name.ends_with(".tmp") && name.len() > 5
}

/// The file `name` of the run folder `root` as text, `None` when missing, read only when it is
/// a regular file inside the folder (a link, a device or a FIFO is refused: nothing in a run
/// folder leads out of it) of at most [`MAX_SMALL_FILE`] bytes.
fn read_small(root: &Path, name: &str) -> Result<Option<String>, RunFolderError> {
    read_inside(root, name, MAX_SMALL_FILE)?
        .map(|bytes| {
            String::from_utf8(bytes).map_err(|_| file_error(&root.join(name), "not UTF-8 text"))
        })
        .transpose()
}

/// The bytes of `root/name`, `None` when missing; a regular file (not a link) of at most
/// `bound` bytes, else an error naming it.
fn read_inside(root: &Path, name: &str, bound: u64) -> Result<Option<Vec<u8>>, RunFolderError> {
    let path = root.join(name);
    let stat = match fs::symlink_metadata(&path) {
        Ok(stat) => stat,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(file_error(&path, format!("cannot read: {e}"))),
    };
    if !stat.is_file() {
        return Err(file_error(
            &path,
            "not a regular file (a link, a device or a FIFO): a run folder's files are read only \
             when they lie inside it",
        ));
    }
    if stat.len() > bound {
        return Err(file_error(
            &path,
            format!(
                "{} bytes, more than this run's file can be ({bound} at most)",
                stat.len()
            ),
        ));
    }
    let file = fs::File::open(&path).map_err(|e| file_error(&path, format!("cannot read: {e}")))?;
    let mut bytes = Vec::new();
    file.take(bound + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| file_error(&path, format!("cannot read: {e}")))?;
    if bytes.len() as u64 > bound {
        return Err(file_error(
            &path,
            format!("grew past {bound} bytes while read"),
        ));
    }
    Ok(Some(bytes))
}

/// The writers of a run folder being trained: `run.json` and `config.toml` when it is created,
/// the CSVs (rows kept in memory and rewritten whole, atomically, at each flush) and
/// `summary.json`. The checkpoints and the training state are written beside it by the
/// session.
pub struct RunDir {
    /// The folder.
    pub root: PathBuf,
    episodes: RecordWriter<EpisodeRecord>,
    evaluations: RecordWriter<EvaluationRecord>,
    /// The first row that could not be written (its file and why), reported by every later
    /// [`RunDir::flush`].
    failed: Option<(&'static str, String)>,
}

impl RunDir {
    /// Creates the folder and writes the resolved config into it.
    pub fn create(root: &Path, config: &TrainConfig) -> Result<RunDir, WriteError> {
        let marker = RunFormat {
            format: RUN_FORMAT,
            crate_version: env!("CARGO_PKG_VERSION").into(),
        };
        let json = serde_json::to_string_pretty(&marker).expect("the marker serialises");
        write_atomic(&root.join("run.json"), json.as_bytes())?;
        write_atomic(&root.join("config.toml"), config.to_toml().as_bytes())?;
        let dir = RunDir {
            root: root.to_path_buf(),
            episodes: RecordWriter::in_memory(),
            evaluations: RecordWriter::in_memory(),
            failed: None,
        };
        dir.flush()?;
        Ok(dir)
    }

    /// Opens the run folder `root` to continue it after `episodes` episodes: writes `config`
    /// (the resumed run's, with its new episode count) and keeps the CSV rows of episodes 1 to
    /// `episodes` and of the evaluations after them, dropping rows written after the training
    /// state was. An error when the CSVs do not read or lack rows the state covers.
    pub fn resume(
        root: &Path,
        config: &TrainConfig,
        episodes: u64,
    ) -> Result<RunDir, anyhow::Error> {
        let folder = RunFolder::open(root)?;
        let on_disk = folder.config()?;
        let episode_rows = folder.episodes(Some(&on_disk))?;
        let evaluation_rows = folder.evaluations(Some(&on_disk))?;
        let kept: Vec<&EpisodeRecord> = episode_rows
            .iter()
            .take_while(|r| r.episode <= episodes)
            .collect();
        if kept.len() as u64 != episodes || kept.iter().zip(1..).any(|(r, k)| r.episode != k) {
            anyhow::bail!(
                "{} holds {} rows of episodes 1 to {episodes} (expected one per episode, in \
                 order): it does not belong to the training state after episode {episodes}",
                root.join("episodes.csv").display(),
                kept.len()
            );
        }
        write_atomic(&root.join("config.toml"), config.to_toml().as_bytes())?;
        let mut dir = RunDir {
            root: root.to_path_buf(),
            episodes: RecordWriter::in_memory(),
            evaluations: RecordWriter::in_memory(),
            failed: None,
        };
        for r in kept {
            dir.record_episode(r);
        }
        for r in evaluation_rows.iter().filter(|r| r.episode <= episodes) {
            dir.record_evaluation(r);
        }
        dir.flush()?;
        Ok(dir)
    }

    /// Adds a row to `episodes.csv` (in memory until [`RunDir::flush`]).
    pub fn record_episode(&mut self, r: &EpisodeRecord) {
        if let Err(e) = self.episodes.append(r) {
            self.failed.get_or_insert(("episodes.csv", e.to_string()));
        }
    }

    /// Adds a row to `evaluations.csv` (in memory until [`RunDir::flush`]).
    pub fn record_evaluation(&mut self, r: &EvaluationRecord) {
        if let Err(e) = self.evaluations.append(r) {
            self.failed
                .get_or_insert(("evaluations.csv", e.to_string()));
        }
    }

    /// Rewrites both CSV files atomically with every row so far.
    pub fn flush(&self) -> Result<(), WriteError> {
        if let Some((file, detail)) = &self.failed {
            return Err(WriteError {
                path: self.root.join(file).display().to_string(),
                source: std::io::Error::other(detail.clone()),
            });
        }
        write_atomic(&self.root.join("episodes.csv"), self.episodes.bytes())?;
        write_atomic(&self.root.join("evaluations.csv"), self.evaluations.bytes())
    }

    /// Writes `summary.json`.
    pub fn write_summary(&self, summary: &impl Serialize) -> Result<(), WriteError> {
        let json = serde_json::to_string_pretty(summary).expect("summary serialises");
        write_atomic(&self.root.join("summary.json"), json.as_bytes())
    }
}

/// Removes what interrupted atomic writes leave in the run folder `root`: temporary files and
/// folders (`.<name>.<random>.tmp`) beside their targets in the folder, `agent/`,
/// `agent-final/` and `saved/`. Returns what it removed.
pub fn clean_leftovers(root: &Path) -> Result<Vec<PathBuf>, WriteError> {
    let mut removed = Vec::new();
    for dir in [
        root.to_path_buf(),
        root.join("agent"),
        root.join("agent-final"),
        root.join("saved"),
    ] {
        let Ok(entries) = fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if !is_leftover(&name) {
                continue;
            }
            let path = entry.path();
            let err = |source| WriteError {
                path: path.display().to_string(),
                source,
            };
            match entry.file_type() {
                Ok(t) if t.is_dir() => fs::remove_dir_all(&path).map_err(err)?,
                _ => fs::remove_file(&path).map_err(err)?,
            }
            removed.push(path);
        }
    }
    removed.sort();
    Ok(removed)
}
