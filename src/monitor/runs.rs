//! monitor › runs: finished run folders read back for `pickplace monitor RUN_DIR ...` —
//! `config.toml`, `episodes.csv` and `evaluations.csv` (through the record structs), and
//! `summary.json` — and replayed onto the board as a live run would have fed it.

use std::fs;
use std::path::{Path, PathBuf};

use crate::config::TrainConfig;
use crate::records::{read_episodes, read_evaluations};
use crate::run::Agent;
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
    pub summary: Option<serde_json::Value>,
}

fn run_error(path: &Path, detail: impl Into<String>) -> MonitorError {
    MonitorError::Run {
        path: path.display().to_string(),
        detail: detail.into(),
    }
}

/// Reads the run folder `dir`. A missing folder, CSV or config, or a row that is not a
/// record, is an error naming the file (and line); a missing `summary.json` is not (the run
/// may still be going).
pub fn read_run(dir: &Path) -> Result<FinishedRun, MonitorError> {
    if !dir.is_dir() {
        return Err(run_error(dir, "not a folder: expected a run folder"));
    }
    crate::run::RunFolder::open(dir).map_err(|e| run_error(dir, e.to_string()))?;
    let config_path = dir.join("config.toml");
    let config_text = fs::read_to_string(&config_path)
        .map_err(|e| run_error(&config_path, format!("cannot read: {e}")))?;
    let config = TrainConfig::from_toml(&config_text).ok();
    // The run folder's own schema (`records`): the same reader as `pickplace plot`.
    let record_error = |e: crate::records::RecordError| run_error(dir, format!("{e:#}"));
    let episodes = read_episodes(&dir.join("episodes.csv")).map_err(record_error)?;
    let evaluations = read_evaluations(&dir.join("evaluations.csv")).map_err(record_error)?;
    let summary_path = dir.join("summary.json");
    let summary = match fs::read_to_string(&summary_path) {
        Ok(text) => Some(
            serde_json::from_str(&text)
                .map_err(|e| run_error(&summary_path, format!("not JSON: {e}")))?,
        ),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(run_error(&summary_path, format!("cannot read: {e}"))),
    };
    let folder = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    Ok(FinishedRun {
        dir: dir.to_path_buf(),
        name: config.as_ref().map_or(folder, |c| c.name.clone()),
        config_text,
        config,
        episodes,
        evaluations,
        summary,
    })
}

impl FinishedRun {
    /// How the run ended: `summary.json`'s stop reason, or a note when there is none.
    pub fn status(&self) -> RunStatus {
        let kind = self
            .summary
            .as_ref()
            .and_then(|s| s.get("stop"))
            .and_then(|s| s.get("kind"))
            .and_then(|k| k.as_str());
        RunStatus::Finished(match (kind, &self.summary) {
            (Some(k), _) => k.to_string(),
            (None, Some(_)) => "unknown (summary.json has no stop reason)".into(),
            (None, None) => "unfinished (no summary.json)".into(),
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
            let agent = Agent::load(&self.dir).ok()?;
            greedy_frames(c, &agent.net, agent.meta.episode)
        });
        let last = self.evaluations.len().saturating_sub(1);
        for (k, e) in self.evaluations.iter().enumerate() {
            feed.on_evaluation(e, if k == last { frames.clone() } else { None });
        }
        if self.evaluations.is_empty() && frames.is_some() {
            feed.set_frames(frames);
        }
        feed.set_summary(self.summary.clone());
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
        fs::write(
            dir.join("summary.json"),
            r#"{"stop": {"kind": "interrupted"}}"#,
        )
        .unwrap();
        assert_eq!(
            read_run(&dir).unwrap().status(),
            RunStatus::Finished("interrupted".into())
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
        assert!(e.contains("summary.json") && e.contains("not JSON"), "{e}");

        fs::remove_file(dir.join("config.toml")).unwrap();
        let e = read_run(&dir).unwrap_err().to_string();
        assert!(
            e.contains("config.toml") && e.contains("cannot read"),
            "{e}"
        );
        assert!(matches!(read_runs(&[]), Err(MonitorError::NoRuns)));
        fs::remove_dir_all(dir).unwrap();
    }
}
