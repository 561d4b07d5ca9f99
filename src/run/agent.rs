//! run › agent: agent checkpoints — `agent.safetensors` (the critic's weights as PyTorch's
//! `nn.Linear` lays them out, with the pickplace metadata and a SHA-256 in its header) and the
//! readable `agent.json` beside it; format 3 (the critic's kind named: an MLP or the entity
//! critic), with format-2 and format-1 checkpoints (MLPs) still loading.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};

use super::atomic::{temporary_dir, write_atomic};
use crate::config::{EnvConfig, EnvKind, TrainConfig};
use crate::env::belief::BeliefPolicy;
use crate::env::{PickPlace, State, Task};
use crate::error::{CheckpointError, WriteError};
use crate::learner::critic::{Critic, CriticSpec};
use crate::policy::{AgentView, Greedy, Policy};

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
    /// Layer widths: observation length, hidden…, actions (for the entity critic: its row's
    /// inputs, φ's widths, the heads' hidden widths, its actions).
    pub sizes: Vec<usize>,
    /// The critic's kind, `"entity"` for the object-centric critic; left out for an MLP (so an
    /// MLP's metadata reads, and checks its checksum, as in format 2).
    #[serde(default = "mlp_kind", skip_serializing_if = "is_mlp_kind")]
    pub critic: String,
    /// The run's resolved config, as TOML (`config.toml` of its run folder).
    pub config: String,
    /// SHA-256 (hex) of this metadata with an empty `sha256`, then every tensor's name and
    /// bytes in name order: any change to the weights or the metadata is found on load.
    pub sha256: String,
}

/// An agent's greedy policy on a plain PickPlace environment ([`Agent::reading_policy`]).
pub enum ReadingPolicy<'a> {
    /// It acts on each reading.
    Plain(Greedy<'a>),
    /// It acts on its belief (`env.belief`), which it keeps from the readings.
    Belief(Box<BeliefPolicy<Greedy<'a>>>),
}

impl Policy<PickPlace> for ReadingPolicy<'_> {
    fn reset(&mut self, env: &PickPlace, obs: &State) {
        match self {
            ReadingPolicy::Plain(p) => p.reset(env, obs),
            ReadingPolicy::Belief(p) => p.reset(env, obs),
        }
    }
    fn act(&mut self, env: &PickPlace, obs: &State, t: u32) -> usize {
        match self {
            ReadingPolicy::Plain(p) => p.act(env, obs, t),
            ReadingPolicy::Belief(p) => p.act(env, obs, t),
        }
    }
}

/// The checkpoint format this build writes. Version 3 names the critic's kind (`critic`, an
/// MLP when absent) and its tensors by the critic's parts (`phi.{l}`, `psi.{l}`, `rho.{l}` for
/// the entity critic; an MLP's stay `layers.{l}`). Version 2 (MLPs only) and version 1
/// (`"pickplace-rl agent v1"`, with the task's fields copied beside the config and no
/// checksum) still load; newer versions are refused with a message saying so.
pub const AGENT_FORMAT: u32 = 3;
/// The oldest numbered format read as it is (an MLP's metadata without `critic`).
const AGENT_FORMAT_V2: u32 = 2;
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
    pub net: Critic,
}

fn mlp_kind() -> String {
    "mlp".into()
}

fn is_mlp_kind(kind: &str) -> bool {
    kind == "mlp"
}

impl Agent {
    /// The agent of `config` with critic `net`, saved after `episode`.
    pub fn new(config: &TrainConfig, net: Critic, episode: u64) -> Agent {
        let spec = net.spec();
        Agent {
            meta: AgentMeta {
                format: AGENT_FORMAT,
                crate_version: env!("CARGO_PKG_VERSION").into(),
                episode,
                sizes: spec.summary(),
                critic: spec.kind().into(),
                config: config.to_toml(),
                sha256: String::new(),
            },
            config: config.clone(),
            net,
        }
    }

    /// The same agent on a task of `objects` objects on `locations` locations (transfer: an
    /// entity critic's parameters do not depend on N or M, so it reads any size; issue 20 §4).
    /// Its config becomes that task's, without the curriculum (its stages were of training);
    /// the metadata keeps the checkpoint's episode and checksum. An error for an MLP agent,
    /// whose input is tied to its task, or a task that is not one.
    pub fn on_task(&self, objects: usize, locations: usize) -> Result<Agent, CheckpointError> {
        let mismatch = |detail: String| CheckpointError::Mismatch {
            path: "the agent".into(),
            detail,
        };
        self.task()?;
        let net = self.net.with_locations(locations).ok_or_else(|| {
            mismatch(format!(
                "its critic is {:?}, whose input is its own task's ({} objects on {} locations): \
                 only an entity critic (agent.critic = \"entity\") reads other sizes",
                self.meta.critic, self.config.env.objects, self.config.env.locations
            ))
        })?;
        let mut config = self.config.clone();
        config.env.objects = objects;
        config.env.locations = locations;
        config.training.curriculum = None;
        config.validate().map_err(|e| {
            mismatch(format!(
                "on {objects} objects and {locations} locations: {e}"
            ))
        })?;
        let meta = AgentMeta {
            sizes: net.spec().summary(),
            config: config.to_toml(),
            ..self.meta.clone()
        };
        Ok(Agent { meta, config, net })
    }

    /// The task it was trained on (PickPlace agents; bit-flip agents have no `Task`).
    pub fn env_config(&self) -> &EnvConfig {
        &self.config.env
    }

    /// How it sees the environment: its mask and its observation (`TrainConfig::agent_view`).
    pub fn view(&self) -> AgentView {
        self.config.agent_view()
    }

    /// Its greedy policy, through its own view.
    pub fn policy(&self) -> Greedy<'_> {
        Greedy::with_view(&self.net, self.view())
    }

    /// Its greedy policy on the readings of a plain PickPlace environment such as `env` (of its
    /// task and noise): the greedy policy itself, or for a belief agent the greedy policy of
    /// its belief, through a filter of its own.
    pub fn reading_policy(&self, env: &PickPlace) -> ReadingPolicy<'_> {
        if self.config.env.belief {
            ReadingPolicy::Belief(Box::new(BeliefPolicy::new(env, self.policy())))
        } else {
            ReadingPolicy::Plain(self.policy())
        }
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

    /// What the exact tools need of it: its network, view, discount and shaping.
    pub fn critic(&self) -> crate::optimum::Critic<'_> {
        crate::optimum::Critic {
            net: &self.net,
            view: self.view(),
            discount: self.discount(),
            potential_shaping: self.config.agent.potential_shaping,
            belief: self.config.env.belief,
        }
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

    /// The tensors as safetensors wants them: `{layer}.weight` (shape `[out, in]`, as
    /// PyTorch's `nn.Linear`) and `{layer}.bias` for each of [`Critic::layer_names`], in name
    /// order.
    fn tensors(&self) -> Vec<(String, Vec<u8>, Vec<usize>)> {
        let mut tensors = Vec::new();
        let params = self.net.params();
        for (name, layer) in self.net.layer_names().into_iter().zip(self.net.layers()) {
            // Stored [in, out] for the forward pass; written [out, in].
            let w = &params[layer.weight.clone()];
            let mut bytes = Vec::with_capacity(w.len() * 4);
            for j in 0..layer.fan_out {
                for k in 0..layer.fan_in {
                    bytes.extend_from_slice(&w[k * layer.fan_out + j].to_le_bytes());
                }
            }
            tensors.push((
                format!("{name}.weight"),
                bytes,
                vec![layer.fan_out, layer.fan_in],
            ));
            let b: Vec<u8> = params[layer.bias.clone()]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect();
            tensors.push((format!("{name}.bias"), b, vec![layer.fan_out]));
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
        let tmp = temporary_dir(parent, &name).map_err(err)?;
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
        let errors = Errors(file.display().to_string());
        let bytes = read_checkpoint(&file, &errors)?;
        let tensors = SafeTensors::deserialize(&bytes).map_err(|e| errors.corrupt(e))?;
        let meta = read_meta(&bytes, &tensors, &errors)?;
        let config = TrainConfig::from_toml(&meta.config)
            .map_err(|e| errors.mismatch(format!("its stored config does not load: {e}")))?;
        let spec = config.critic_spec().map_err(|e| errors.mismatch(e))?;
        if meta.critic != spec.kind() {
            return Err(errors.mismatch(format!(
                "its critic is {:?}, but its config asks for {:?} (agent.critic)",
                meta.critic,
                spec.kind()
            )));
        }
        let expected_sizes = spec.summary();
        if meta.sizes != expected_sizes {
            return Err(errors.mismatch(format!(
                "layer sizes {:?} do not fit its config ({} objects on {} locations with \
                 {:?} encoding and hidden layers {:?}: expected {expected_sizes:?})",
                meta.sizes,
                config.env.objects,
                config.env.locations,
                config.env.encoding,
                config.agent.hidden
            )));
        }
        let net = read_weights(&spec, &tensors, &errors)?;
        Ok(Agent { meta, config, net })
    }
}

/// The errors of one checkpoint file, each naming it.
struct Errors(String);

impl Errors {
    fn io(&self, source: std::io::Error) -> CheckpointError {
        CheckpointError::Io {
            path: self.0.clone(),
            source,
        }
    }
    fn corrupt(&self, detail: impl ToString) -> CheckpointError {
        CheckpointError::Corrupt {
            path: self.0.clone(),
            detail: detail.to_string(),
        }
    }
    fn mismatch(&self, detail: impl ToString) -> CheckpointError {
        CheckpointError::Mismatch {
            path: self.0.clone(),
            detail: detail.to_string(),
        }
    }
}

/// The bytes of the checkpoint `file`: a regular file (a FIFO or a device would hang or never
/// end) of at most [`MAX_CHECKPOINT_BYTES`] (a huge file would be read whole).
fn read_checkpoint(file: &Path, errors: &Errors) -> Result<Vec<u8>, CheckpointError> {
    let stat = fs::metadata(file).map_err(|e| errors.io(e))?;
    if !stat.is_file() {
        return Err(errors.mismatch("not a regular file"));
    }
    if stat.len() > MAX_CHECKPOINT_BYTES {
        return Err(errors.mismatch(format!(
            "{} bytes, more than any agent checkpoint ({MAX_CHECKPOINT_BYTES} at most)",
            stat.len()
        )));
    }
    fs::read(file).map_err(|e| errors.io(e))
}

/// The pickplace metadata in the checkpoint's header: format 2 verified against its checksum,
/// format 1 upgraded, a newer format refused.
fn read_meta(
    bytes: &[u8],
    tensors: &SafeTensors<'_>,
    errors: &Errors,
) -> Result<AgentMeta, CheckpointError> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| errors.corrupt(e))?;
    let json = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get("pickplace"))
        .ok_or_else(|| errors.mismatch("no pickplace metadata: not a pickplace-rl agent"))?;
    let value: serde_json::Value = serde_json::from_str(json)
        .map_err(|e| errors.mismatch(format!("unreadable pickplace metadata: {e}")))?;
    match &value["format"] {
        serde_json::Value::String(f) if f == AGENT_FORMAT_V1 => upgrade_v1(&value)
            .map_err(|e| errors.mismatch(format!("unreadable version-1 metadata: {e}"))),
        serde_json::Value::Number(n)
            if n.as_u64()
                .is_some_and(|v| (AGENT_FORMAT_V2 as u64..=AGENT_FORMAT as u64).contains(&v)) =>
        {
            let meta: AgentMeta = serde_json::from_value(value)
                .map_err(|e| errors.mismatch(format!("unreadable pickplace metadata: {e}")))?;
            if meta.format == AGENT_FORMAT_V2 && meta.critic != "mlp" {
                return Err(errors.mismatch(format!(
                    "a format-{AGENT_FORMAT_V2} checkpoint with critic {:?}: that format \
                     holds MLPs only",
                    meta.critic
                )));
            }
            let mut names: Vec<&str> = tensors.names();
            names.sort();
            let mut data = Vec::with_capacity(names.len());
            for name in names {
                let t = tensors.tensor(name).map_err(|e| errors.corrupt(e))?;
                data.push((name, t.data()));
            }
            let expected = checksum(&meta, data.into_iter());
            if meta.sha256 != expected {
                return Err(errors.corrupt(format!(
                    "checksum {:?} does not match the weights and metadata (sha256 {expected}): \
                     the file was changed after it was written",
                    meta.sha256
                )));
            }
            Ok(meta)
        }
        serde_json::Value::Number(n) if n.as_u64().is_some_and(|v| v > AGENT_FORMAT as u64) => {
            Err(CheckpointError::Version {
                path: errors.0.clone(),
                found: format!("checkpoint format {n}"),
                expected: format!("format {AGENT_FORMAT} or older"),
            })
        }
        other => Err(errors.mismatch(format!(
            "checkpoint format {other}, expected {AGENT_FORMAT} or {AGENT_FORMAT_V1:?}"
        ))),
    }
}

/// The critic of `spec` from the tensors `{layer}.weight` (`[out, in]`) and `{layer}.bias` of
/// each of its [`Critic::layer_names`], each checked for its dtype and shape; non-finite
/// weights are refused.
fn read_weights(
    spec: &CriticSpec,
    tensors: &SafeTensors<'_>,
    errors: &Errors,
) -> Result<Critic, CheckpointError> {
    let mut net = Critic::zeros(spec);
    let layers = net.layers().to_vec();
    for (layer_name, layer) in net.layer_names().into_iter().zip(layers) {
        for (name, shape, range) in [
            (
                format!("{layer_name}.weight"),
                vec![layer.fan_out, layer.fan_in],
                layer.weight.clone(),
            ),
            (
                format!("{layer_name}.bias"),
                vec![layer.fan_out],
                layer.bias.clone(),
            ),
        ] {
            let t = tensors
                .tensor(&name)
                .map_err(|_| errors.mismatch(format!("tensor {name} is missing")))?;
            if t.dtype() != Dtype::F32 || t.shape() != shape.as_slice() {
                return Err(errors.mismatch(format!(
                    "tensor {name} is {:?} {:?}, expected F32 {shape:?}",
                    t.dtype(),
                    t.shape()
                )));
            }
            let values = t
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
            let dst = &mut net.params_mut()[range];
            if shape.len() == 2 {
                // Stored [out, in]; held [in, out] for the forward pass.
                for (i, v) in values.enumerate() {
                    let (j, k) = (i / layer.fan_in, i % layer.fan_in);
                    dst[k * layer.fan_out + j] = v;
                }
            } else {
                for (d, v) in dst.iter_mut().zip(values) {
                    *d = v;
                }
            }
        }
    }
    if net.params().iter().any(|p| !p.is_finite()) {
        return Err(errors.corrupt("weights contain NaN or infinity"));
    }
    Ok(net)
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
        critic: mlp_kind(),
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
