//! monitor › runs: finished run folders read back for `pickplace monitor RUN_DIR ...` —
//! `config.toml`, `episodes.csv`, `evaluations.csv` and `summary.json`, each through
//! [`RunFolder`]: a regular file inside the folder (the folder's own path may be a link;
//! nothing in it may lead out of it, nor be a device or a FIFO), read up to a bound derived from
//! the run (1 MiB for the config and the summary; the config's `max_episodes` rows of at most
//! 512 bytes for each CSV) — and replayed onto the board as a live run would have fed it.

use std::fs;
use std::path::{Path, PathBuf};

use crate::config::TrainConfig;
use crate::run::{Agent, RunFolder, RunFolderError, RunSummary};
use crate::train::{EpisodeRecord, EvaluationRecord};

use super::board::RunStatus;
use super::describe::{greedy_frames, reference};
use super::{MonitorError, RunFeed};

/// A run folder, read.
#[derive(Clone, Debug)]
pub struct FinishedRun {
    /// The folder.
    pub dir: PathBuf,
    /// The config's name, else the folder's.
    pub name: String,
    /// `config.toml` as written.
    pub config_text: String,
    /// The config, when it parses.
    pub config: Option<TrainConfig>,
    /// `episodes.csv`.
    pub episodes: Vec<EpisodeRecord>,
    /// `evaluations.csv`.
    pub evaluations: Vec<EvaluationRecord>,
    /// `summary.json`, absent while a run is still going (or after a crash).
    pub summary: Option<RunSummary>,
    /// The final agent's checkpoint (`agent/agent.safetensors`), when it is a regular file
    /// inside the folder.
    agent: Option<PathBuf>,
}

fn run_error(path: &Path, detail: impl Into<String>) -> MonitorError {
    MonitorError::Run {
        path: path.display().to_string(),
        detail: detail.into(),
    }
}

/// Reads the run folder `dir`. A missing folder, CSV or config, a file that is not a regular
/// file inside the folder or is larger than the run can have written, or a row that is not a
/// record, is an error naming the file (and line); a missing `summary.json` is not (the run
/// may still be going).
pub fn read_run(dir: &Path) -> Result<FinishedRun, MonitorError> {
    if !dir.is_dir() {
        return Err(run_error(dir, "not a folder: expected a run folder"));
    }
    let folder_error = |e| folder_error(dir, e);
    let folder = RunFolder::open(dir).map_err(folder_error)?;
    let config_text = folder.config_text().map_err(folder_error)?;
    let config = TrainConfig::from_toml(&config_text).ok();
    // The run folder's own schema (`records`), bounded by the run's own config.
    let episodes = folder.episodes(config.as_ref()).map_err(folder_error)?;
    let evaluations = folder.evaluations(config.as_ref()).map_err(folder_error)?;
    let summary = folder.summary().map_err(folder_error)?;
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    Ok(FinishedRun {
        dir: dir.to_path_buf(),
        name: config.as_ref().map_or(name, |c| c.name.clone()),
        config_text,
        config,
        episodes,
        evaluations,
        summary,
        agent: agent_inside(dir)?,
    })
}

/// A run folder's error as the monitor's: naming the file when it is about one.
fn folder_error(dir: &Path, e: RunFolderError) -> MonitorError {
    match e {
        RunFolderError::File { path, detail } => MonitorError::Run { path, detail },
        RunFolderError::Records(e) => run_error(dir, format!("{e:#}")),
        other => run_error(dir, other.to_string()),
    }
}

/// `dir/agent/agent.safetensors` when `agent/` is a folder and the checkpoint a regular file
/// (neither a link); `None` when either is missing; an error when either is something else.
fn agent_inside(dir: &Path) -> Result<Option<PathBuf>, MonitorError> {
    let folder = dir.join("agent");
    let file = folder.join("agent.safetensors");
    for (path, want_dir) in [(&folder, true), (&file, false)] {
        match fs::symlink_metadata(path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(run_error(path, format!("cannot read: {e}"))),
            Ok(m) if (want_dir && m.is_dir()) || (!want_dir && m.is_file()) => {}
            Ok(_) => {
                return Err(run_error(
                    path,
                    "not a regular file or folder (a link, a device or a FIFO): a run folder's \
                     files are read only when they lie inside it",
                ));
            }
        }
    }
    Ok(Some(file))
}

impl FinishedRun {
    /// How the run ended: `summary.json`'s stop reason, or a note when there is none.
    pub fn status(&self) -> RunStatus {
        RunStatus::Finished(match &self.summary {
            Some(s) => s.stop.kind().to_string(),
            None => "unfinished (no summary.json)".into(),
        })
    }

    /// Replays the run onto `feed`: its config and stop rule, the optimum, every record, the
    /// figure of its final agent's greedy episode (when `agent/` loads), and its end.
    pub fn replay(&self, feed: &RunFeed) {
        match &self.config {
            Some(c) => {
                feed.set_config(c);
                feed.set_reference(reference(c));
            }
            None => feed.set_config_text(
                &self.config_text,
                "(config.toml does not parse with this version)",
                None,
            ),
        }
        feed.set_dir(&self.dir.display().to_string());
        for e in &self.episodes {
            feed.on_episode(e);
        }
        let frames = self.config.as_ref().and_then(|c| {
            let agent = Agent::load(self.agent.as_ref()?).ok()?;
            greedy_frames(c, &agent.net, agent.meta.episode)
        });
        let last = self.evaluations.len().saturating_sub(1);
        for (k, e) in self.evaluations.iter().enumerate() {
            feed.on_evaluation(e, if k == last { frames.clone() } else { None });
        }
        if self.evaluations.is_empty() && frames.is_some() {
            feed.set_frames(frames);
        }
        feed.set_summary(
            self.summary
                .as_ref()
                .and_then(|s| serde_json::to_value(s).ok()),
        );
        feed.finish(self.status());
    }
}

/// Reads every folder of `dirs`, stopping at the first that is not a run.
pub fn read_runs(dirs: &[PathBuf]) -> Result<Vec<FinishedRun>, MonitorError> {
    if dirs.is_empty() {
        return Err(MonitorError::NoRuns);
    }
    dirs.iter().map(|d| read_run(d)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::RunDir;

    /// A committed fixture's `summary.json` (run format 1), its stop reason made `kind`.
    fn summary_text(kind: &str) -> String {
        let fixture = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/runs/format1-94d868a-fast-1obj/summary.json");
        let mut v: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(fixture).unwrap()).unwrap();
        v["stop"] = serde_json::json!({ "kind": kind });
        v.to_string()
    }

    fn tmp(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("pickplace-monitor-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        dir
    }

    fn record(k: u64) -> EpisodeRecord {
        EpisodeRecord {
            episode: k,
            // The lesson's −0.01 − 2 (printed −2.0099999999999998): it must round-trip exactly.
            reward: -0.01 - 2.0,
            steps: 4,
            success: k.is_multiple_of(2),
            average_reward: -1.25,
            average_steps: 4.5,
            total_steps: 4 * k,
            q0: if k == 1 { f32::NAN } else { 0.375 },
            epsilon: 0.1 * k as f64,
            mean_loss: f32::NAN,
            wall_seconds: 0.5,
        }
    }

    /// What `RunDir` writes, `read_run` reads back into the same records (NaN for NaN).
    #[test]
    fn records_written_by_a_run_folder_read_back_equal() {
        let dir = tmp("roundtrip");
        let config = TrainConfig::preset("fast-1obj").unwrap();
        let mut run = RunDir::create(&dir, &config).unwrap();
        let episodes: Vec<EpisodeRecord> = (1..=3).map(record).collect();
        for e in &episodes {
            run.record_episode(e);
        }
        let eval = EvaluationRecord {
            episode: 2,
            total_steps: 8,
            statistic: 1.9,
            mean_reward: 1.9,
            success_rate: 0.75,
            mean_steps: 4.25,
        };
        run.record_evaluation(&eval);
        run.flush().unwrap();
        let read = read_run(&dir).unwrap();
        assert_eq!(read.name, "fast-1obj");
        assert_eq!(read.config.as_ref(), Some(&config));
        assert_eq!(read.evaluations, [eval]);
        assert_eq!(read.episodes.len(), 3);
        for (a, b) in read.episodes.iter().zip(&episodes) {
            // Compare through Debug: NaN == NaN there, and every other field exactly.
            assert_eq!(format!("{a:?}"), format!("{b:?}"));
        }
        assert_eq!(
            read.status(),
            RunStatus::Finished("unfinished (no summary.json)".into())
        );
        fs::write(dir.join("summary.json"), summary_text("interrupted")).unwrap();
        let read = read_run(&dir).unwrap();
        assert_eq!(read.status(), RunStatus::Finished("interrupted".into()));
        assert_eq!(
            read.summary.unwrap().stop,
            crate::train::StopReason::Interrupted
        );
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn bad_run_folders_are_named_errors() {
        let dir = tmp("bad");
        let e = read_run(&dir).unwrap_err().to_string();
        assert!(e.contains("not a folder"), "{e}");
        let config = TrainConfig::preset("fast-1obj").unwrap();
        let mut run = RunDir::create(&dir, &config).unwrap();
        run.record_episode(&record(1));
        run.flush().unwrap();
        let episodes = dir.join("episodes.csv");
        let good = fs::read_to_string(&episodes).unwrap();

        fs::write(&episodes, good.replace(",4,", ",four,")).unwrap();
        let e = read_run(&dir).unwrap_err().to_string();
        assert!(e.contains("episodes.csv") && e.contains("line 2"), "{e}");

        fs::write(&episodes, good.replacen("episode,", "episodes,", 1)).unwrap();
        let e = read_run(&dir).unwrap_err().to_string();
        assert!(e.contains("episodes.csv") && e.contains("header"), "{e}");

        fs::write(&episodes, &good).unwrap();
        fs::write(dir.join("summary.json"), "{").unwrap();
        let e = read_run(&dir).unwrap_err().to_string();
        assert!(
            e.contains("summary.json") && e.contains("not a run summary"),
            "{e}"
        );

        fs::remove_file(dir.join("summary.json")).unwrap();
        fs::remove_file(dir.join("config.toml")).unwrap();
        let e = read_run(&dir).unwrap_err().to_string();
        assert!(e.contains("config.toml") && e.contains("missing"), "{e}");
        assert!(matches!(read_runs(&[]), Err(MonitorError::NoRuns)));
        fs::remove_dir_all(dir).unwrap();
    }
}

#[cfg(all(test, unix))]
mod hostile {
    //! Run folders whose files lead out of them or never end (`/dev/zero`): each is refused,
    //! naming the file, before anything unbounded is read.
    use super::*;
    use crate::run::RunDir;
    use std::os::unix::fs::symlink;

    fn run(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("pickplace-hostile-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let config = TrainConfig::preset("fast-1obj").unwrap();
        let mut run = RunDir::create(&dir, &config).unwrap();
        run.record_episode(&EpisodeRecord {
            episode: 1,
            reward: 1.0,
            steps: 2,
            success: true,
            average_reward: 1.0,
            average_steps: 2.0,
            total_steps: 2,
            q0: 0.5,
            epsilon: 0.5,
            mean_loss: 0.1,
            wall_seconds: 0.0,
        });
        run.flush().unwrap();
        dir
    }

    fn refused(dir: &Path, file: &str, why: &str) {
        let e = read_run(dir).unwrap_err().to_string();
        assert!(e.contains(file) && e.contains(why), "{file}: {e}");
    }

    #[test]
    fn links_out_and_endless_files_are_refused() {
        let dir = run("links");
        for (file, target) in [
            ("episodes.csv", "/dev/zero"),
            ("evaluations.csv", "/dev/zero"),
            ("config.toml", "/dev/zero"),
            ("summary.json", "/dev/zero"),
            ("config.toml", "/etc/shadow"),
            ("config.toml", "/etc/hostname"),
        ] {
            let path = dir.join(file);
            let saved = fs::read(&path).ok();
            let _ = fs::remove_file(&path);
            symlink(target, &path).unwrap();
            refused(&dir, file, "not a regular file");
            fs::remove_file(&path).unwrap();
            if let Some(bytes) = saved {
                fs::write(&path, bytes).unwrap();
            }
        }
        // The agent's folder or checkpoint as a link out: refused too.
        let agent = dir.join("agent");
        symlink("/etc", &agent).unwrap();
        refused(&dir, "agent", "not a regular file");
        fs::remove_file(&agent).unwrap();
        fs::create_dir(&agent).unwrap();
        symlink("/dev/zero", agent.join("agent.safetensors")).unwrap();
        refused(&dir, "agent.safetensors", "not a regular file");
        fs::remove_dir_all(&agent).unwrap();
        // The folder's own path may be a link.
        let link = dir.with_extension("link");
        let _ = fs::remove_file(&link);
        symlink(&dir, &link).unwrap();
        assert_eq!(read_run(&link).unwrap().episodes.len(), 1);
        fs::remove_file(link).unwrap();
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn files_larger_than_the_run_can_write_are_refused() {
        let dir = run("large");
        let config = TrainConfig::preset("fast-1obj").unwrap();
        // More rows than max_episodes allows: refused by size before it is read.
        let bound = (config.training.max_episodes + 1) * 512;
        let episodes = dir.join("episodes.csv");
        let good = fs::read_to_string(&episodes).unwrap();
        let mut text = good.clone();
        while (text.len() as u64) <= bound {
            text.push_str(&"9".repeat(4096));
        }
        fs::write(&episodes, &text).unwrap();
        refused(&dir, "episodes.csv", "more than this run's file can be");
        fs::write(&episodes, &good).unwrap();
        // A summary or config past 1 MiB.
        let big = "#".repeat((1 << 20) + 1);
        fs::write(dir.join("summary.json"), &big).unwrap();
        refused(&dir, "summary.json", "more than this run's file can be");
        fs::remove_file(dir.join("summary.json")).unwrap();
        fs::write(dir.join("config.toml"), &big).unwrap();
        refused(&dir, "config.toml", "more than this run's file can be");
        fs::remove_dir_all(dir).unwrap();
    }
}
