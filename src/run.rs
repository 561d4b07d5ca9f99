//! run: the files of a run, after train/eval and before report — the run folder (resolved
//! config, episode and evaluation CSVs, summary), agent checkpoints (safetensors weights with
//! their metadata), the training state a run resumes from, the folder's lock and the cleanup
//! of what interrupted writes leave. Every file is written atomically: a temporary file, then a
//! rename, so a crash never leaves a half-written file in place of the last good one.

use std::borrow::Cow;
use std::collections::HashMap;
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};

use crate::config::{EnvConfig, EnvKind, TrainConfig};
use crate::env::{PickPlace, Task};
use crate::error::{CheckpointError, WriteError};
use crate::learner::qnet::Mlp;
use crate::records::RecordWriter;
pub use crate::records::{EPISODES_HEADER, EVALUATIONS_HEADER};
use crate::train::{EpisodeRecord, EvaluationRecord, TrainSnapshot};

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename. The
/// temporary file is created exclusively under an unpredictable name (`tempfile`, from OS
/// randomness: no result depends on it), so a planted file or link is never followed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    persist_atomic(path, |file| file.write_all(bytes))
}

/// What a checkpoint says about its agent, besides the weights: its format, the episode after
/// which it was saved, its layer sizes, the run's resolved config (the one source of truth for
/// the task, the step limit, the discount and the masking) and a checksum.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentMeta {
    /// The checkpoint format, [`AGENT_FORMAT`] when written by this build.
    pub format: u32,
    /// The pickplace-rl version that wrote it (for information: the format decides what loads).
    pub crate_version: String,
    /// The training episode after which it was saved.
    pub episode: u64,
    /// Layer widths: observation length, hidden…, actions.
    pub sizes: Vec<usize>,
    /// The run's resolved config, as TOML (`config.toml` of its run folder).
    pub config: String,
    /// SHA-256 (hex) of this metadata with an empty `sha256`, then every tensor's name and
    /// bytes in name order: any change to the weights or the metadata is found on load.
    pub sha256: String,
}

/// The checkpoint format this build writes. Version 1 (`"pickplace-rl agent v1"`, with the
/// task's fields copied beside the config and no checksum) still loads; newer versions are
/// refused with a message saying so.
pub const AGENT_FORMAT: u32 = 2;
/// The `format` string of version-1 checkpoints.
const AGENT_FORMAT_V1: &str = "pickplace-rl agent v1";
/// The largest checkpoint file read: bigger files are refused before reading (the largest
/// network a config may ask for is a few hundred MB).
pub const MAX_CHECKPOINT_BYTES: u64 = 1 << 30;

/// A trained agent: its critic, its run's config and what it needs to act.
#[derive(Clone, Debug, PartialEq)]
pub struct Agent {
    /// The metadata.
    pub meta: AgentMeta,
    /// The run's config, parsed from `meta.config`.
    pub config: TrainConfig,
    /// The critic.
    pub net: Mlp,
}

impl Agent {
    /// The agent of `config` with critic `net`, saved after `episode`.
    pub fn new(config: &TrainConfig, net: Mlp, episode: u64) -> Agent {
        Agent {
            meta: AgentMeta {
                format: AGENT_FORMAT,
                crate_version: env!("CARGO_PKG_VERSION").into(),
                episode,
                sizes: net.sizes().to_vec(),
                config: config.to_toml(),
                sha256: String::new(),
            },
            config: config.clone(),
            net,
        }
    }

    /// The task it was trained on (PickPlace agents; bit-flip agents have no `Task`).
    pub fn env_config(&self) -> &EnvConfig {
        &self.config.env
    }

    /// Whether it acts only among valid actions.
    pub fn mask_invalid_actions(&self) -> bool {
        self.config.agent.mask_invalid_actions
    }

    /// Its training step limit (the default step limit of `eval` and `sim`).
    pub fn max_steps(&self) -> u32 {
        self.config.training.max_steps_per_episode
    }

    /// Its training discount (for V* against Q0).
    pub fn discount(&self) -> f64 {
        self.config.agent.discount_factor
    }

    /// The PickPlace task it was trained on; an error naming the kind for other agents.
    pub fn task(&self) -> Result<Task, CheckpointError> {
        match self.config.env.kind {
            EnvKind::PickPlace => Ok(self.config.task().expect("checked when loaded")),
            other => Err(CheckpointError::Mismatch {
                path: "the agent".into(),
                detail: format!(
                    "it was trained on the {} task, not pick-place",
                    serde_json::to_value(other)
                        .expect("a unit variant")
                        .as_str()
                        .unwrap_or("other")
                ),
            }),
        }
    }

    /// A PickPlace agent's environment; an error naming the kind for other agents.
    pub fn pick_place(&self) -> Result<PickPlace, CheckpointError> {
        self.task()?;
        Ok(self
            .config
            .env
            .pick_place()
            .expect("the config was validated when loaded"))
    }

    /// The tensors as safetensors wants them: `layers.{l}.weight` (shape `[out, in]`, as
    /// PyTorch's `nn.Linear`) and `layers.{l}.bias`, in name order.
    fn tensors(&self) -> Vec<(String, Vec<u8>, Vec<usize>)> {
        let mut tensors = Vec::new();
        for (l, layer) in self.net.layers().iter().enumerate() {
            // Stored [in, out] for the forward pass; written [out, in].
            let w = &self.net.params[layer.weight.clone()];
            let mut bytes = Vec::with_capacity(w.len() * 4);
            for j in 0..layer.fan_out {
                for k in 0..layer.fan_in {
                    bytes.extend_from_slice(&w[k * layer.fan_out + j].to_le_bytes());
                }
            }
            tensors.push((
                format!("layers.{l}.weight"),
                bytes,
                vec![layer.fan_out, layer.fan_in],
            ));
            let b: Vec<u8> = self.net.params[layer.bias.clone()]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect();
            tensors.push((format!("layers.{l}.bias"), b, vec![layer.fan_out]));
        }
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        tensors
    }

    /// Writes `agent.safetensors` (weights, metadata and checksum in its header) and a
    /// readable copy of the metadata, `agent.json`, into `dir`.
    pub fn save(&self, dir: &Path) -> Result<(), WriteError> {
        let tensors = self.tensors();
        let meta = AgentMeta {
            sha256: checksum(
                &self.meta,
                tensors.iter().map(|(n, b, _)| (n.as_str(), &b[..])),
            ),
            ..self.meta.clone()
        };
        let json = serde_json::to_string_pretty(&meta).expect("metadata serialises");
        let views = tensors.iter().map(|(name, bytes, shape)| {
            let view = TensorView::new(Dtype::F32, shape.clone(), bytes).expect("sizes agree");
            (name.clone(), view)
        });
        let info = HashMap::from([("pickplace".to_string(), json.clone())]);
        let bytes = safetensors::serialize(views, Some(info)).expect("tensors serialise");
        write_atomic(&dir.join("agent.safetensors"), &bytes)?;
        write_atomic(&dir.join("agent.json"), json.as_bytes())
    }

    /// Writes the agent into the new folder `dir` whole: into a temporary folder beside it,
    /// then a rename, so a kill never leaves `dir` half written.
    pub fn save_whole(&self, dir: &Path) -> Result<(), WriteError> {
        let err = |source| WriteError {
            path: dir.display().to_string(),
            source,
        };
        let parent = dir.parent().unwrap_or(Path::new("."));
        fs::create_dir_all(parent).map_err(err)?;
        let name = dir.file_name().unwrap_or_default().to_string_lossy();
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(".tmp")
            .tempdir_in(parent)
            .map_err(err)?;
        self.save(tmp.path())?;
        if dir.exists() {
            fs::remove_dir_all(dir).map_err(err)?;
        }
        fs::rename(tmp.keep(), dir).map_err(err)
    }

    /// Reads an agent from `agent.safetensors`, from a folder holding it, or from a run folder
    /// (its `agent/`). Anything wrong — not a regular file, too large, truncated, another
    /// format, a checksum that does not match, a config that does not parse, weights of other
    /// dimensions than the metadata says, non-finite weights — is an error naming it.
    pub fn load(path: &Path) -> Result<Agent, CheckpointError> {
        let file = resolve_agent_path(path);
        let shown = file.display().to_string();
        let io = |source| CheckpointError::Io {
            path: shown.clone(),
            source,
        };
        let corrupt = |detail: String| CheckpointError::Corrupt {
            path: shown.clone(),
            detail,
        };
        let mismatch = |detail: String| CheckpointError::Mismatch {
            path: shown.clone(),
            detail,
        };
        // A FIFO or a device would hang or never end; a huge file would be read whole.
        let stat = fs::metadata(&file).map_err(io)?;
        if !stat.is_file() {
            return Err(mismatch("not a regular file".into()));
        }
        if stat.len() > MAX_CHECKPOINT_BYTES {
            return Err(mismatch(format!(
                "{} bytes, more than any agent checkpoint ({MAX_CHECKPOINT_BYTES} at most)",
                stat.len()
            )));
        }
        let bytes = fs::read(&file).map_err(io)?;
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| corrupt(e.to_string()))?;
        let tensors = SafeTensors::deserialize(&bytes).map_err(|e| corrupt(e.to_string()))?;
        let json = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get("pickplace"))
            .ok_or_else(|| mismatch("no pickplace metadata: not a pickplace-rl agent".into()))?;
        let value: serde_json::Value = serde_json::from_str(json)
            .map_err(|e| mismatch(format!("unreadable pickplace metadata: {e}")))?;
        let meta = match &value["format"] {
            serde_json::Value::String(f) if f == AGENT_FORMAT_V1 => upgrade_v1(&value)
                .map_err(|e| mismatch(format!("unreadable version-1 metadata: {e}")))?,
            serde_json::Value::Number(n) if n.as_u64() == Some(AGENT_FORMAT as u64) => {
                let meta: AgentMeta = serde_json::from_value(value)
                    .map_err(|e| mismatch(format!("unreadable pickplace metadata: {e}")))?;
                let mut names: Vec<&str> = tensors.names();
                names.sort();
                let mut data = Vec::with_capacity(names.len());
                for name in names {
                    let t = tensors.tensor(name).map_err(|e| corrupt(e.to_string()))?;
                    data.push((name, t.data()));
                }
                let expected = checksum(&meta, data.into_iter());
                if meta.sha256 != expected {
                    return Err(corrupt(format!(
                        "checksum {:?} does not match the weights and metadata (sha256 {expected}): \
                         the file was changed after it was written",
                        meta.sha256
                    )));
                }
                meta
            }
            serde_json::Value::Number(n) if n.as_u64().is_some_and(|v| v > AGENT_FORMAT as u64) => {
                return Err(CheckpointError::Version {
                    path: shown,
                    found: format!("checkpoint format {n}"),
                    expected: format!("format {AGENT_FORMAT} or older"),
                });
            }
            other => {
                return Err(mismatch(format!(
                    "checkpoint format {other}, expected {AGENT_FORMAT} or {AGENT_FORMAT_V1:?}"
                )));
            }
        };
        let config = TrainConfig::from_toml(&meta.config)
            .map_err(|e| mismatch(format!("its stored config does not load: {e}")))?;
        let obs = config.env.obs_len().map_err(|e| mismatch(e.to_string()))?;
        let actions = match config.env.kind {
            EnvKind::PickPlace => config
                .task()
                .map_err(|e| mismatch(e.to_string()))?
                .num_actions(),
            EnvKind::BitFlip => config.env.bits as usize,
        };
        let sizes = &meta.sizes;
        let expected_sizes: Vec<usize> = std::iter::once(obs)
            .chain(config.agent.hidden.iter().copied())
            .chain(std::iter::once(actions))
            .collect();
        if *sizes != expected_sizes {
            return Err(mismatch(format!(
                "layer sizes {sizes:?} do not fit its config ({} objects on {} locations with \
                 {:?} encoding and hidden layers {:?}: expected {expected_sizes:?})",
                config.env.objects, config.env.locations, config.env.encoding, config.agent.hidden
            )));
        }
        let mut net = Mlp::zeros(sizes);
        for (l, layer) in net.layers().to_vec().into_iter().enumerate() {
            for (name, shape, range) in [
                (
                    format!("layers.{l}.weight"),
                    vec![layer.fan_out, layer.fan_in],
                    layer.weight.clone(),
                ),
                (
                    format!("layers.{l}.bias"),
                    vec![layer.fan_out],
                    layer.bias.clone(),
                ),
            ] {
                let t = tensors
                    .tensor(&name)
                    .map_err(|_| mismatch(format!("tensor {name} is missing")))?;
                if t.dtype() != Dtype::F32 || t.shape() != shape.as_slice() {
                    return Err(mismatch(format!(
                        "tensor {name} is {:?} {:?}, expected F32 {shape:?}",
                        t.dtype(),
                        t.shape()
                    )));
                }
                let values: Vec<f32> = t
                    .data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect();
                let dst = &mut net.params[range];
                if shape.len() == 2 {
                    for j in 0..layer.fan_out {
                        for k in 0..layer.fan_in {
                            dst[k * layer.fan_out + j] = values[j * layer.fan_in + k];
                        }
                    }
                } else {
                    dst.copy_from_slice(&values);
                }
            }
        }
        if net.params.iter().any(|p| !p.is_finite()) {
            return Err(corrupt("weights contain NaN or infinity".into()));
        }
        Ok(Agent { meta, config, net })
    }
}

/// SHA-256 of `meta` (with its `sha256` emptied) and then each tensor's name and bytes.
fn checksum<'a>(meta: &AgentMeta, tensors: impl Iterator<Item = (&'a str, &'a [u8])>) -> String {
    use sha2::{Digest, Sha256};
    let blank = AgentMeta {
        sha256: String::new(),
        ..meta.clone()
    };
    let mut h = Sha256::new();
    h.update(serde_json::to_vec(&blank).expect("metadata serialises"));
    for (name, bytes) in tensors {
        h.update((name.len() as u64).to_le_bytes());
        h.update(name.as_bytes());
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(bytes);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// A version-1 checkpoint's metadata in today's form: its config and sizes (the task's copied
/// fields were the config's own; it had no checksum).
fn upgrade_v1(v: &serde_json::Value) -> Result<AgentMeta, String> {
    let field = |k: &str| v.get(k).ok_or_else(|| format!("no field {k:?}"));
    Ok(AgentMeta {
        format: 1,
        crate_version: field("crate_version")?.as_str().unwrap_or_default().into(),
        episode: field("episode")?.as_u64().ok_or("episode is not a count")?,
        sizes: serde_json::from_value(field("sizes")?.clone()).map_err(|e| e.to_string())?,
        config: field("config")?
            .as_str()
            .ok_or("config is not a string")?
            .into(),
        sha256: String::new(),
    })
}

fn resolve_agent_path(path: &Path) -> PathBuf {
    if path.is_dir() {
        for candidate in [
            path.join("agent.safetensors"),
            path.join("agent").join("agent.safetensors"),
        ] {
            if candidate.is_file() {
                return candidate;
            }
        }
        return path.join("agent.safetensors");
    }
    path.to_path_buf()
}

/// The run folder format this build writes (`run.json`), versioned apart from the crate. A
/// folder without `run.json` was written before the format was versioned (format 0, the same
/// layout but for `agent-final/`) and still reads; a newer format is refused.
pub const RUN_FORMAT: u32 = 1;

/// `run.json`: what wrote a run folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunFormat {
    /// [`RUN_FORMAT`] when written by this build.
    pub format: u32,
    /// The pickplace-rl version that wrote it (for information).
    pub crate_version: String,
}

/// The format of the run folder `dir`: 0 without `run.json`; an error naming the problem when
/// `run.json` is unreadable or newer than this build reads.
pub fn run_format(dir: &Path) -> Result<u32, String> {
    let path = dir.join("run.json");
    let text = match fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(format!("cannot read {}: {e}", path.display())),
    };
    let marker: RunFormat = serde_json::from_str(&text)
        .map_err(|e| format!("{} is not a run format marker: {e}", path.display()))?;
    if marker.format > RUN_FORMAT {
        return Err(format!(
            "{} is a run folder of format {} (written by pickplace-rl {}); this build reads \
             formats up to {RUN_FORMAT}: use a newer build",
            dir.display(),
            marker.format,
            marker.crate_version
        ));
    }
    Ok(marker.format)
}

/// A run folder: `run.json`, `config.toml`, `episodes.csv`, `evaluations.csv`, `summary.json`, the final
/// `agent/` and any `saved/episode-<k>/` checkpoints.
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
        let read_rows = |name: &str| -> Result<Vec<u8>, anyhow::Error> {
            let path = root.join(name);
            fs::read(&path).map_err(|e| {
                anyhow::Error::new(e).context(format!("cannot read {}", path.display()))
            })
        };
        let episode_rows: Vec<EpisodeRecord> = crate::records::read_from(
            &read_rows("episodes.csv")?[..],
            &root.join("episodes.csv").display().to_string(),
        )?;
        let evaluation_rows: Vec<EvaluationRecord> = crate::records::read_from(
            &read_rows("evaluations.csv")?[..],
            &root.join("evaluations.csv").display().to_string(),
        )?;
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

/// Like [`write_atomic`], with the bytes written by `fill` straight into the temporary file
/// (through a buffer), so a large file is never held whole in memory.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn std::io::Write) -> std::io::Result<()>,
) -> Result<(), WriteError> {
    persist_atomic(path, |file| {
        let mut out = std::io::BufWriter::with_capacity(1 << 20, file);
        fill(&mut out)?;
        out.flush()
    })
}

/// The mechanism of [`write_atomic`] and [`write_atomic_with`]: a temporary file created
/// exclusively beside `path`, filled by `fill`, synced, then renamed over `path`.
fn persist_atomic(
    path: &Path,
    fill: impl FnOnce(&mut fs::File) -> std::io::Result<()>,
) -> Result<(), WriteError> {
    let err = |source| WriteError {
        path: path.display().to_string(),
        source,
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(err)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(err)?;
    fill(tmp.as_file_mut()).map_err(err)?;
    tmp.as_file().sync_all().map_err(err)?;
    tmp.persist(path).map_err(|e| err(e.error))?;
    Ok(())
}

/// The training-state checkpoint of a run folder, from which `pickplace train --resume`
/// continues.
pub const STATE_FILE: &str = "training-state.bin";
/// The training-state format this build writes and reads.
pub const STATE_FORMAT: u32 = 1;
/// The first bytes of a training-state file.
const STATE_MAGIC: &[u8; 16] = b"pickplace-state\n";
/// Magic, format, then the payload, then the SHA-256 of everything before it.
const STATE_OVERHEAD: usize = STATE_MAGIC.len() + 4 + 32;

/// Why a training state could not be read.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    #[error("cannot read the training state {path}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path} is not a valid training state ({detail}): the run cannot resume from it; \
         train anew (--force clears the folder)"
    )]
    Corrupt { path: String, detail: String },
    #[error(
        "{path} is a training state of format {found}; this build reads format {STATE_FORMAT}: \
         resume with the build that wrote it"
    )]
    Version { path: String, found: u32 },
}

/// The agent with the best evaluation so far, as the training state keeps it (the run folder's
/// `agent/` is rewritten from it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BestAgent<'a> {
    /// Its success rate on the evaluator's starts.
    pub success_rate: f64,
    /// Its evaluator statistic.
    pub statistic: f64,
    /// The training episode after which it was evaluated.
    pub episode: u64,
    /// Its critic's parameters.
    pub params: Cow<'a, [f32]>,
}

/// What `training-state.bin` holds: the training loop's state at an episode boundary, the run
/// session's (the best agent) and the config it belongs to. Written as magic, format, the
/// postcard encoding of this struct and a SHA-256 over all of it, verified on load.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunState<'a> {
    /// The run's resolved config (TOML) when it was written.
    pub config: Cow<'a, str>,
    /// The training loop's state.
    pub train: TrainSnapshot<'a>,
    /// The best agent so far (runs with an evaluator).
    pub best: Option<BestAgent<'a>>,
    /// Why the run ended, as `summary.json` writes it (JSON), when this is its last state;
    /// `None` for a state written along the way.
    pub finished: Option<String>,
}

/// An upper bound on the size of a training state of `config` (a larger file is refused before
/// it is read): its replay buffer, five copies of the critic's parameters (online, target, two
/// Adam moments, the best agent) and the rest, with a margin.
pub fn state_bound(config: &TrainConfig) -> u64 {
    let obs = config.env.obs_len().unwrap_or(0) as u64;
    let actions = match config.env.kind {
        EnvKind::PickPlace => config.task().map_or(0, |t| t.num_actions()),
        EnvKind::BitFlip => config.env.bits as usize,
    } as u64;
    let mut sizes = vec![obs];
    sizes.extend(config.agent.hidden.iter().map(|&h| h as u64));
    sizes.push(actions);
    let params: u64 = sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum();
    let capacity = config.agent.experience_buffer_length as u64;
    let row = 2 * obs * 4 + 5 + 4 + 1 + actions;
    let window = config.training.score_averaging_window_length as u64 * 16;
    (1 << 20) + 2 * config.to_toml().len() as u64 + capacity * row + 5 * params * 4 + window
}

impl RunState<'_> {
    /// Writes the state to `path` atomically (streamed, through a temporary file and a rename).
    pub fn write(&self, path: &Path) -> Result<(), WriteError> {
        use sha2::{Digest, Sha256};
        struct Hashing<'w> {
            out: &'w mut dyn std::io::Write,
            hash: Sha256,
        }
        impl std::io::Write for Hashing<'_> {
            fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
                let n = self.out.write(buf)?;
                self.hash.update(&buf[..n]);
                Ok(n)
            }
            fn flush(&mut self) -> std::io::Result<()> {
                self.out.flush()
            }
        }
        write_atomic_with(path, |out| {
            let mut w = Hashing {
                out,
                hash: Sha256::new(),
            };
            w.write_all(STATE_MAGIC)?;
            w.write_all(&STATE_FORMAT.to_le_bytes())?;
            postcard::to_io(self, &mut w).map_err(std::io::Error::other)?;
            let digest = w.hash.finalize();
            w.out.write_all(&digest)
        })
    }

    /// Reads and verifies the training state at `path`, written for a run of `config` (which
    /// bounds its size). Anything wrong — not a regular file, larger than such a state can be,
    /// truncated, another format, a checksum that does not match, bytes that do not decode — is
    /// an error naming it.
    pub fn read(path: &Path, config: &TrainConfig) -> Result<RunState<'static>, StateError> {
        use sha2::{Digest, Sha256};
        let shown = path.display().to_string();
        let corrupt = |detail: String| StateError::Corrupt {
            path: shown.clone(),
            detail,
        };
        let io = |source| StateError::Io {
            path: shown.clone(),
            source,
        };
        let stat = fs::metadata(path).map_err(io)?;
        if !stat.is_file() {
            return Err(corrupt("not a regular file".into()));
        }
        let bound = state_bound(config);
        if stat.len() > bound {
            return Err(corrupt(format!(
                "{} bytes, more than a training state of this run's config can be ({bound} at \
                 most)",
                stat.len()
            )));
        }
        let bytes = fs::read(path).map_err(io)?;
        if bytes.len() < STATE_OVERHEAD {
            return Err(corrupt(format!(
                "{} bytes, shorter than any training state ({STATE_OVERHEAD} at least)",
                bytes.len()
            )));
        }
        if &bytes[..STATE_MAGIC.len()] != STATE_MAGIC {
            return Err(corrupt("it does not start as a training state does".into()));
        }
        let at = STATE_MAGIC.len();
        let format = u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
        let (body, digest) = bytes.split_at(bytes.len() - 32);
        let expected = Sha256::digest(body);
        if digest != expected.as_slice() {
            return Err(corrupt(
                "its checksum does not match its contents: the file was changed or cut after it \
                 was written"
                    .into(),
            ));
        }
        if format != STATE_FORMAT {
            return Err(StateError::Version {
                path: shown,
                found: format,
            });
        }
        let (state, rest) = postcard::take_from_bytes::<RunState<'static>>(&body[at + 4..])
            .map_err(|e| corrupt(format!("its contents do not decode: {e}")))?;
        if !rest.is_empty() {
            return Err(corrupt(format!("{} bytes after its contents", rest.len())));
        }
        Ok(state)
    }
}

/// `RUN/.lock`: held by the one process writing a run folder (it holds that process's id),
/// created exclusively and removed when dropped. A lock left by a process that is no longer
/// running (killed) is taken over.
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
}

/// The lock file's name in a run folder.
pub const LOCK_FILE: &str = ".lock";

impl RunLock {
    /// Takes the lock of the run folder `root` (creating the folder); returns it and, when it
    /// took over a stale lock, a note saying so. An error when a running process holds it.
    pub fn acquire(root: &Path) -> anyhow::Result<(RunLock, Option<String>)> {
        use anyhow::Context as _;
        fs::create_dir_all(root).with_context(|| format!("cannot create {}", root.display()))?;
        let path = root.join(LOCK_FILE);
        let mut note = None;
        for _ in 0..3 {
            match fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut file) => {
                    writeln!(file, "{}", std::process::id())
                        .and_then(|()| file.sync_all())
                        .with_context(|| format!("cannot write {}", path.display()))?;
                    return Ok((RunLock { path }, note));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let text = fs::read_to_string(&path).unwrap_or_default();
                    let holder = text.trim().parse::<u32>().ok();
                    match holder {
                        Some(pid) if pid == std::process::id() || process_alive(pid) => {
                            anyhow::bail!(
                                "{} is being written by process {pid} (its lock {} says so): \
                                 wait for it to end, or stop it first",
                                root.display(),
                                path.display()
                            );
                        }
                        _ => {
                            note = Some(format!(
                                "took over the lock {} of a process that is no longer running \
                                 ({})",
                                path.display(),
                                holder.map_or("no process id".to_string(), |p| format!("pid {p}"))
                            ));
                            match fs::remove_file(&path) {
                                Ok(()) => {}
                                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                                Err(e) => {
                                    return Err(e).with_context(|| {
                                        format!("cannot remove the stale lock {}", path.display())
                                    });
                                }
                            }
                        }
                    }
                }
                Err(e) => {
                    return Err(e).with_context(|| format!("cannot create {}", path.display()));
                }
            }
        }
        anyhow::bail!(
            "cannot take the lock {}: another process keeps taking it",
            path.display()
        )
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = fs::remove_file(&self.path);
    }
}

/// Whether a process with id `pid` is running (Linux: `/proc/<pid>` exists; elsewhere every
/// process is taken to be running, so a lock is never taken from a live one).
fn process_alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    !proc.join("self").exists() || proc.join(pid.to_string()).exists()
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
            if !(name.starts_with('.') && name.ends_with(".tmp")) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed;

    fn tmp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("pickplace-run-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        dir
    }

    fn agent() -> Agent {
        let config = TrainConfig::preset("fast-1obj").unwrap();
        let task = config.task().unwrap();
        let sizes = [config.env.encoding.len(task), 64, 64, task.num_actions()];
        Agent::new(
            &config,
            Mlp::new(&sizes, &mut seed::stream(5, seed::Stream::Init)),
            12,
        )
    }

    #[test]
    fn an_agent_round_trips_bit_for_bit() {
        let dir = tmp("roundtrip");
        let a = agent();
        a.save(&dir).unwrap();
        // The loaded agent carries the checksum it was verified against; all else is equal.
        let unsummed = |mut b: Agent| {
            assert_eq!(b.meta.sha256.len(), 64);
            b.meta.sha256.clear();
            b
        };
        assert!(unsummed(Agent::load(&dir).unwrap()) == a);
        assert!(unsummed(Agent::load(&dir.join("agent.safetensors")).unwrap()) == a);
        let json: serde_json::Value =
            serde_json::from_slice(&fs::read(dir.join("agent.json")).unwrap()).unwrap();
        assert_eq!(json["episode"], 12);
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn bad_checkpoints_are_named_errors() {
        let dir = tmp("bad");
        let a = agent();
        a.save(&dir).unwrap();
        let file = dir.join("agent.safetensors");
        let bytes = fs::read(&file).unwrap();
        fs::write(&file, &bytes[..bytes.len() - 100]).unwrap();
        let e = Agent::load(&dir).unwrap_err().to_string();
        assert!(e.contains("not a valid agent checkpoint"), "{e}");

        // A newer format is refused with a message saying so.
        let mut other = a.clone();
        other.meta.format = AGENT_FORMAT + 1;
        other.save(&dir).unwrap();
        let e = Agent::load(&dir).unwrap_err().to_string();
        assert!(
            e.contains("written by pickplace-rl checkpoint format 3"),
            "{e}"
        );

        // Metadata asking for an absurd network is refused before anything is allocated: the
        // sizes must be the (bounded) sizes of its config.
        let (inputs, outputs) = (a.meta.sizes[0], *a.meta.sizes.last().unwrap());
        for hidden in [vec![1 << 50], vec![1 << 62, 1 << 62]] {
            let mut other = a.clone();
            other.meta.sizes = [vec![inputs], hidden, vec![outputs]].concat();
            other.save(&dir).unwrap();
            let e = Agent::load(&dir).unwrap_err().to_string();
            assert!(e.contains("do not fit its config"), "{e}");
        }

        let mut other = a.clone();
        let mut config = other.config.clone();
        config.env.objects = 2;
        config.env.locations = 6;
        other.meta.config = config.to_toml();
        other.save(&dir).unwrap();
        let e = Agent::load(&dir).unwrap_err().to_string();
        assert!(
            e.contains("do not fit its config (2 objects on 6 locations"),
            "{e}"
        );

        // A stored config that does not parse is an error, never a silent default.
        let mut other = a.clone();
        other.meta.config = "[agent]\ndiscount_factor = \"high\"".into();
        other.save(&dir).unwrap();
        let e = Agent::load(&dir).unwrap_err().to_string();
        assert!(e.contains("its stored config does not load"), "{e}");

        let e = Agent::load(&dir.join("missing")).unwrap_err().to_string();
        assert!(e.contains("cannot read"), "{e}");
        fs::remove_dir_all(dir).unwrap();
    }

    /// One flipped bit in a weight, or one edited digit of the metadata, fails the checksum.
    #[test]
    fn changed_weights_or_metadata_fail_the_checksum() {
        let dir = tmp("checksum");
        agent().save(&dir).unwrap();
        let file = dir.join("agent.safetensors");
        let good = fs::read(&file).unwrap();
        let mut flipped = good.clone();
        *flipped.last_mut().unwrap() ^= 0x01;
        fs::write(&file, &flipped).unwrap();
        let e = Agent::load(&dir).unwrap_err().to_string();
        assert!(e.contains("does not match the weights and metadata"), "{e}");

        let needle = b"episode\\\": 12";
        let at = good
            .windows(needle.len())
            .position(|w| w == needle)
            .expect("the episode in the header");
        let mut edited = good.clone();
        edited[at + needle.len() - 1] = b'3';
        fs::write(&file, &edited).unwrap();
        let e = Agent::load(&dir).unwrap_err().to_string();
        assert!(e.contains("does not match the weights and metadata"), "{e}");
        fs::write(&file, &good).unwrap();
        assert!(Agent::load(&dir).is_ok());
        fs::remove_dir_all(dir).unwrap();
    }

    /// A checkpoint of format 1 (written by the previous build: the task's fields copied
    /// beside the config, no checksum) still loads, to the same agent.
    #[test]
    fn version_one_checkpoints_still_load() {
        let dir = tmp("v1");
        fs::create_dir_all(&dir).unwrap();
        let a = agent();
        let v1 = serde_json::json!({
            "format": "pickplace-rl agent v1",
            "crate_version": "0.1.0",
            "kind": "pick-place",
            "bits": 10,
            "objects": 1,
            "locations": 3,
            "reward": "shaped",
            "encoding": "one-hot",
            "mask_invalid_actions": true,
            "sizes": a.meta.sizes,
            "max_steps_per_episode": 20,
            "episode": 12,
            "config": a.meta.config,
        });
        let tensors = a.tensors();
        let views = tensors.iter().map(|(name, bytes, shape)| {
            (
                name.clone(),
                TensorView::new(Dtype::F32, shape.clone(), bytes).unwrap(),
            )
        });
        let info = HashMap::from([("pickplace".to_string(), v1.to_string())]);
        let bytes = safetensors::serialize(views, Some(info)).unwrap();
        fs::write(dir.join("agent.safetensors"), bytes).unwrap();
        let loaded = Agent::load(&dir).unwrap();
        assert_eq!(loaded.meta.format, 1);
        assert_eq!((loaded.net, loaded.config), (a.net, a.config));
        fs::remove_dir_all(dir).unwrap();
    }

    /// A FIFO or a device is refused before it is read (either would hang or never end).
    #[test]
    fn non_regular_files_are_refused_before_reading() {
        for path in ["/dev/zero", "/dev/null"] {
            let e = Agent::load(Path::new(path)).unwrap_err().to_string();
            assert!(e.contains("not a regular file"), "{path}: {e}");
        }
    }

    /// A link planted where the file goes is replaced, never written through.
    #[cfg(unix)]
    #[test]
    fn atomic_writes_never_follow_a_planted_link() {
        let dir = tmp("link");
        fs::create_dir_all(&dir).unwrap();
        let victim = dir.join("victim.txt");
        fs::write(&victim, b"precious").unwrap();
        std::os::unix::fs::symlink(&victim, dir.join("a.txt")).unwrap();
        write_atomic(&dir.join("a.txt"), b"new").unwrap();
        assert_eq!(fs::read(&victim).unwrap(), b"precious");
        assert!(
            !fs::symlink_metadata(dir.join("a.txt"))
                .unwrap()
                .is_symlink()
        );
        assert_eq!(fs::read(dir.join("a.txt")).unwrap(), b"new");
        fs::remove_dir_all(dir).unwrap();
    }

    /// A run folder says its format; older folders (no `run.json`) read as format 0, newer
    /// ones are refused with a message saying so.
    #[test]
    fn run_folders_carry_their_format() {
        let dir = tmp("format");
        let config = TrainConfig::preset("fast-1obj").unwrap();
        RunDir::create(&dir, &config).unwrap();
        assert_eq!(run_format(&dir), Ok(RUN_FORMAT));
        fs::remove_file(dir.join("run.json")).unwrap();
        assert_eq!(run_format(&dir), Ok(0));
        fs::write(
            dir.join("run.json"),
            r#"{"format": 9, "crate_version": "9.0.0"}"#,
        )
        .unwrap();
        let e = run_format(&dir).unwrap_err();
        assert!(
            e.contains("format 9") && e.contains("use a newer build"),
            "{e}"
        );
        fs::remove_dir_all(dir).unwrap();
    }

    /// Temporary files and folders of interrupted writes are removed from the run folder and
    /// its agent folders; nothing else is.
    #[test]
    fn leftovers_of_interrupted_writes_are_cleaned() {
        let dir = tmp("leftovers");
        for d in [
            "agent",
            "saved/.episode-000004.Xy12ab.tmp",
            "saved/episode-000002",
        ] {
            fs::create_dir_all(dir.join(d)).unwrap();
        }
        let leftovers = [
            ".episodes.csv.a1B2c3.tmp",
            "agent/.agent.safetensors.Qw3rty.tmp",
            "saved/.episode-000004.Xy12ab.tmp/agent.json",
        ];
        let kept = [
            "episodes.csv",
            ".hidden",
            "notes.tmp",
            "agent/agent.safetensors",
            "saved/episode-000002/agent.json",
        ];
        for f in leftovers.iter().chain(&kept) {
            fs::write(dir.join(f), b"x").unwrap();
        }
        let removed = clean_leftovers(&dir).unwrap();
        assert_eq!(
            removed,
            [
                dir.join(".episodes.csv.a1B2c3.tmp"),
                dir.join("agent/.agent.safetensors.Qw3rty.tmp"),
                dir.join("saved/.episode-000004.Xy12ab.tmp"),
            ]
        );
        for f in kept {
            assert!(dir.join(f).is_file(), "{f} was removed");
        }
        assert!(!dir.join("saved/.episode-000004.Xy12ab.tmp").exists());
        assert!(clean_leftovers(&dir).unwrap().is_empty());
        fs::remove_dir_all(dir).unwrap();
    }

    /// One writer per run folder: a live holder (this process) is refused with its id named; a
    /// lock left by a process that has ended is taken over with a note; dropping releases it.
    #[test]
    fn a_run_folder_has_one_writer() {
        let dir = tmp("lock");
        let (lock, note) = RunLock::acquire(&dir).unwrap();
        assert!(note.is_none());
        let e = RunLock::acquire(&dir).unwrap_err().to_string();
        assert!(
            e.contains(&format!("being written by process {}", std::process::id())),
            "{e}"
        );
        drop(lock);
        assert!(!dir.join(LOCK_FILE).exists());
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        fs::write(dir.join(LOCK_FILE), format!("{dead}\n")).unwrap();
        let (_lock, note) = RunLock::acquire(&dir).unwrap();
        let note = note.expect("a note on the stale lock");
        assert!(note.contains(&format!("pid {dead}")), "{note}");
        assert_eq!(
            fs::read_to_string(dir.join(LOCK_FILE)).unwrap().trim(),
            std::process::id().to_string()
        );
        drop(_lock);
        fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn atomic_writes_leave_no_temporary_files() {
        let dir = tmp("atomic");
        write_atomic(&dir.join("a.txt"), b"one").unwrap();
        write_atomic(&dir.join("a.txt"), b"two").unwrap();
        let names: Vec<String> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into())
            .collect();
        assert_eq!(names, ["a.txt"]);
        assert_eq!(fs::read(dir.join("a.txt")).unwrap(), b"two");
        fs::remove_dir_all(dir).unwrap();
    }
}
