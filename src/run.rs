//! run: the files of a run, after train/eval and before report — the run folder (resolved
//! config, episode and evaluation CSVs, summary) and agent checkpoints (safetensors weights with
//! their metadata). Every file is written atomically: a temporary file, then a rename, so a crash
//! never leaves a half-written file in place of the last good one.

use std::collections::HashMap;
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};

use crate::config::{EnvKind, TrainConfig};
use crate::env::{Encoding, PickPlace, RewardKind, Task};
use crate::error::{CheckpointError, WriteError};
use crate::learner::qnet::Mlp;
use crate::records::RecordWriter;
pub use crate::records::{EPISODES_HEADER, EVALUATIONS_HEADER};
use crate::train::{EpisodeRecord, EvaluationRecord};

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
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
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.map_err(err)
}

/// What a checkpoint says about its agent, besides the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentMeta {
    /// Always [`AGENT_FORMAT`].
    pub format: String,
    /// The pickplace-rl version that wrote it.
    pub crate_version: String,
    /// The environment: `pick-place` or `bit-flip`.
    #[serde(default)]
    pub kind: EnvKind,
    /// Bit-flip only: the number of bits.
    #[serde(default)]
    pub bits: u32,
    /// N.
    pub objects: usize,
    /// M.
    pub locations: usize,
    /// The reward it was trained with.
    pub reward: RewardKind,
    /// How it reads states.
    pub encoding: Encoding,
    /// Whether it acts only among valid actions.
    pub mask_invalid_actions: bool,
    /// Layer widths: observation length, hidden…, actions.
    pub sizes: Vec<usize>,
    /// The training episode limit (the default step limit of `eval` and `sim`).
    pub max_steps_per_episode: u32,
    /// The training episode after which it was saved.
    pub episode: u64,
    /// The run's resolved config, as TOML.
    pub config: String,
}

/// The `format` of agent checkpoints.
pub const AGENT_FORMAT: &str = "pickplace-rl agent v1";

/// A trained agent: its critic and what it needs to act.
#[derive(Clone, Debug, PartialEq)]
pub struct Agent {
    /// The metadata.
    pub meta: AgentMeta,
    /// The critic.
    pub net: Mlp,
}

impl Agent {
    /// The agent of `config` with critic `net`, saved after `episode`.
    pub fn new(config: &TrainConfig, net: Mlp, episode: u64) -> Agent {
        Agent {
            meta: AgentMeta {
                format: AGENT_FORMAT.into(),
                crate_version: env!("CARGO_PKG_VERSION").into(),
                kind: config.env.kind,
                bits: config.env.bits,
                objects: config.env.objects,
                locations: config.env.locations,
                reward: config.env.reward,
                encoding: config.env.encoding,
                mask_invalid_actions: config.agent.mask_invalid_actions,
                sizes: net.sizes().to_vec(),
                max_steps_per_episode: config.training.max_steps_per_episode,
                episode,
                config: config.to_toml(),
            },
            net,
        }
    }

    /// The task it was trained on.
    pub fn task(&self) -> Task {
        Task::new(self.meta.objects, self.meta.locations).expect("checked when loaded")
    }

    /// A PickPlace agent's environment; an error naming the kind for other agents.
    pub fn pick_place(&self) -> Result<PickPlace, CheckpointError> {
        match self.meta.kind {
            EnvKind::PickPlace => Ok(self.env()),
            other => Err(CheckpointError::Mismatch {
                path: "the agent".into(),
                detail: format!("it was trained on {other:?}, not PickPlace"),
            }),
        }
    }

    /// An environment it can act in (PickPlace agents).
    pub fn env(&self) -> PickPlace {
        PickPlace::new(self.task(), self.meta.reward, self.meta.encoding)
    }

    /// Writes `agent.safetensors` (weights, metadata in its header) and a readable copy of the
    /// metadata, `agent.json`, into `dir`. Tensors are named `layers.{l}.weight` (shape
    /// `[out, in]`, as PyTorch's `nn.Linear`) and `layers.{l}.bias`.
    pub fn save(&self, dir: &Path) -> Result<(), WriteError> {
        let json = serde_json::to_string_pretty(&self.meta).expect("metadata serialises");
        let mut tensors: Vec<(String, Vec<u8>, Vec<usize>)> = Vec::new();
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
        let views = tensors.iter().map(|(name, bytes, shape)| {
            let view = TensorView::new(Dtype::F32, shape.clone(), bytes).expect("sizes agree");
            (name.clone(), view)
        });
        let info = HashMap::from([("pickplace".to_string(), json.clone())]);
        let bytes = safetensors::serialize(views, Some(info)).expect("tensors serialise");
        write_atomic(&dir.join("agent.safetensors"), &bytes)?;
        write_atomic(&dir.join("agent.json"), json.as_bytes())
    }

    /// Reads an agent from `agent.safetensors`, from a folder holding it, or from a run folder
    /// (its `agent/`). Any mismatch — another format or crate version, a truncated file, weights
    /// of other dimensions than the metadata says — is an error naming it.
    pub fn load(path: &Path) -> Result<Agent, CheckpointError> {
        let file = resolve_agent_path(path);
        let shown = file.display().to_string();
        let bytes = fs::read(&file).map_err(|source| CheckpointError::Io {
            path: shown.clone(),
            source,
        })?;
        let corrupt = |detail: String| CheckpointError::Corrupt {
            path: shown.clone(),
            detail,
        };
        let mismatch = |detail: String| CheckpointError::Mismatch {
            path: shown.clone(),
            detail,
        };
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| corrupt(e.to_string()))?;
        let tensors = SafeTensors::deserialize(&bytes).map_err(|e| corrupt(e.to_string()))?;
        let json = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get("pickplace"))
            .ok_or_else(|| mismatch("no pickplace metadata: not a pickplace-rl agent".into()))?;
        let meta: AgentMeta = serde_json::from_str(json)
            .map_err(|e| mismatch(format!("unreadable pickplace metadata: {e}")))?;
        if meta.format != AGENT_FORMAT {
            return Err(mismatch(format!(
                "format {:?}, expected {AGENT_FORMAT:?}",
                meta.format
            )));
        }
        if meta.crate_version != env!("CARGO_PKG_VERSION") {
            return Err(CheckpointError::Version {
                path: shown,
                found: meta.crate_version,
                expected: env!("CARGO_PKG_VERSION").into(),
            });
        }
        let task = Task::new(meta.objects, meta.locations).map_err(|e| mismatch(e.to_string()))?;
        let (obs, actions) = match meta.kind {
            EnvKind::PickPlace => (meta.encoding.len(task), task.num_actions()),
            EnvKind::BitFlip => (2 * meta.bits as usize, meta.bits as usize),
        };
        let sizes = &meta.sizes;
        if sizes.len() < 2
            || sizes[0] != obs
            || sizes[sizes.len() - 1] != actions
            || sizes.contains(&0)
        {
            return Err(mismatch(format!(
                "layer sizes {sizes:?} do not fit {} objects on {} locations with {:?} encoding \
                 (expected {obs} inputs and {actions} outputs)",
                meta.objects, meta.locations, meta.encoding
            )));
        }
        // The limits a config has, checked before anything is allocated.
        let (max_width, max_hidden) = (crate::config::MAX_WIDTH, crate::config::MAX_HIDDEN_WEIGHTS);
        let hidden = &sizes[1..sizes.len() - 1];
        let between: usize = hidden
            .windows(2)
            .map(|w| w[0].saturating_mul(w[1]))
            .fold(0, usize::saturating_add);
        if hidden.iter().any(|&w| w > max_width) || between > max_hidden {
            return Err(mismatch(format!(
                "layer sizes {sizes:?} exceed the limits (hidden widths <= {max_width}, at most \
                 {max_hidden} weights between hidden layers)"
            )));
        }
        if meta.max_steps_per_episode == 0 {
            return Err(mismatch(
                "max_steps_per_episode = 0, expected at least 1".into(),
            ));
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
        Ok(Agent { meta, net })
    }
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

/// A run folder: `config.toml`, `episodes.csv`, `evaluations.csv`, `summary.json`, the final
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
        assert_eq!(Agent::load(&dir).unwrap(), a);
        assert_eq!(Agent::load(&dir.join("agent.safetensors")).unwrap(), a);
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

        let mut other = a.clone();
        other.meta.crate_version = "0.0.1".into();
        other.save(&dir).unwrap();
        let e = Agent::load(&dir).unwrap_err().to_string();
        assert!(e.contains("written by pickplace-rl 0.0.1"), "{e}");

        // Metadata asking for an absurd network is refused before anything is allocated.
        let (inputs, outputs) = (a.meta.sizes[0], *a.meta.sizes.last().unwrap());
        for hidden in [vec![1 << 50], vec![1 << 62, 1 << 62]] {
            let mut other = a.clone();
            other.meta.sizes = [vec![inputs], hidden, vec![outputs]].concat();
            other.save(&dir).unwrap();
            let e = Agent::load(&dir).unwrap_err().to_string();
            assert!(e.contains("exceed the limits"), "{e}");
        }

        let mut other = a.clone();
        other.meta.objects = 2;
        other.meta.locations = 6;
        other.save(&dir).unwrap();
        let e = Agent::load(&dir).unwrap_err().to_string();
        assert!(e.contains("do not fit 2 objects on 6 locations"), "{e}");

        let e = Agent::load(&dir.join("missing")).unwrap_err().to_string();
        assert!(e.contains("cannot read"), "{e}");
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
