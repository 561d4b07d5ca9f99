//! python › agent: a trained agent from its checkpoint (`agent/`, `agent-final/`, a run folder
//! or an `agent.safetensors`), acting greedily as `pickplace eval` does: Q-values of the
//! crate's own network, the valid-action mask when the agent's config masks, the first best
//! action on ties. Observations are what the Python environments give; actions are Gymnasium
//! indices (index a is the lesson's action a + 1).

use std::path::PathBuf;

use numpy::{PyArray1, PyArray2, PyReadonlyArray2};
use pyo3::exceptions::{PyFileNotFoundError, PyIsADirectoryError, PyOSError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use pickplace_rl::config::EnvKind;
use pickplace_rl::env::bit_flip::Bits;
use pickplace_rl::env::pick_place::decode_one_hot;
use pickplace_rl::env::{BitFlip, Encoding, Env, PickPlace, State, Task};
use pickplace_rl::learner::critic::CriticScratch;
use pickplace_rl::export::onnx::Dim;
use pickplace_rl::export::{ExportError, OnnxOptions, Port, write_onnx};
use pickplace_rl::policy::greedy_index;
use pickplace_rl::run::Agent;

use crate::convert::{checkpoint_error, value_error};
use crate::training::to_dict;

/// The environment an agent acts in, for encoding observations and masking actions.
#[derive(Clone)]
enum World {
    PickPlace(PickPlace),
    BitFlip(BitFlip),
}

/// A loaded agent (the Python class `pickplace_rl.Agent` wraps it).
#[pyclass(module = "pickplace_rl._pickplace", frozen, subclass)]
pub struct AgentCore {
    agent: Agent,
    world: World,
    path: PathBuf,
}

/// One observation row turned into the network's input and the valid actions.
struct Row {
    input: Vec<f32>,
    valid: Vec<bool>,
}

impl AgentCore {
    fn task(&self) -> Option<Task> {
        match &self.world {
            World::PickPlace(_) => self.agent.task().ok(),
            World::BitFlip(_) => None,
        }
    }

    /// Row `r` of the batch: for PickPlace agents the lesson's state vector (length 2 + 2N,
    /// integers; the `"state"` observation) or, for agents of the one-hot family, the one-hot
    /// encoding (the `"one-hot"` or `"one-hot-sorted"` observation) or, for relational agents,
    /// also the `"relational"` one; for bit-flip agents the bits then the goal, as 0/1.
    fn row(&self, r: usize, values: &[f64]) -> PyResult<Row> {
        let k = self.agent.net.outputs();
        let mut input = vec![0.0f32; self.agent.net.inputs()];
        let mut valid = vec![true; k];
        match &self.world {
            World::PickPlace(env) => {
                let task = self.task().expect("a PickPlace agent has a task");
                let state = self.state_of(task, r, values)?;
                let view = self.agent.view();
                view.encode(env, &state, 0, &mut input);
                if view.mask(env, &state, &mut valid).is_none() {
                    env.valid_actions(&state, &mut valid);
                }
            }
            World::BitFlip(env) => {
                let n = env.bits() as usize;
                if values.len() != 2 * n {
                    return Err(value_error(format!(
                        "observation {r} has {} values, expected {} (the {n} bits, then the \
                         goal)",
                        values.len(),
                        2 * n
                    )));
                }
                let (mut bits, mut goal) = (0u64, 0u64);
                for (i, &v) in values.iter().enumerate() {
                    if v != 0.0 && v != 1.0 {
                        return Err(value_error(format!(
                            "observation {r}[{i}] = {v} is not a bit: expected 0 or 1"
                        )));
                    }
                    let bit = (v as u64) << (i % n);
                    if i < n { bits |= bit } else { goal |= bit }
                }
                let state = Bits { bits, goal };
                env.encode(&state, &mut input);
                env.valid_actions(&state, &mut valid);
            }
        }
        Ok(Row { input, valid })
    }

    /// The state an observation row shows: a state vector, a one-hot encoding (plain or
    /// sorted) decoded, or a relational encoding whose relation bits must be the decoded
    /// state's own.
    fn state_of(&self, task: Task, r: usize, values: &[f64]) -> PyResult<State> {
        let encoding = self.agent.config.env.encoding;
        let one_hot = matches!(
            encoding,
            Encoding::OneHot | Encoding::OneHotSorted | Encoding::Relational
        );
        let one_hot_len = Encoding::OneHot.len(task);
        let relational_len = Encoding::Relational.len(task);
        if values.len() == task.state_len() {
            let mut v = Vec::with_capacity(values.len());
            for (i, &x) in values.iter().enumerate() {
                if x.fract() != 0.0 || !x.is_finite() {
                    return Err(value_error(format!(
                        "observation {r}[{i}] = {x} is not an integer: a state vector holds \
                         positions"
                    )));
                }
                v.push(x as i64);
            }
            return task
                .state_from_slice(&v)
                .map_err(|e| value_error(format!("observation {r}: {e}")));
        }
        let relational = encoding == Encoding::Relational && values.len() == relational_len;
        if one_hot && (values.len() == one_hot_len || relational) {
            let not_an_encoding = || {
                value_error(format!(
                    "observation {r} is not a {} encoding of a state of {} objects on {} \
                     locations",
                    if relational { "relational" } else { "one-hot" },
                    task.objects(),
                    task.locations()
                ))
            };
            let state = decode_one_hot(task, &values[..one_hot_len])
                .ok_or_else(not_an_encoding)
                .and_then(|v| {
                    task.state_from_slice(&v)
                        .map_err(|e| value_error(format!("observation {r}: {e}")))
                })?;
            if relational {
                let mut again = vec![0.0f32; relational_len];
                Encoding::Relational.encode(task, &state, &mut again);
                if let Some(i) = (0..relational_len).find(|&i| again[i] as f64 != values[i]) {
                    let what = if i < one_hot_len {
                        "the one-hot part is not in the encoding's order (objects by target)"
                            .to_string()
                    } else {
                        let k = i - one_hot_len;
                        let relation = [
                            "on its target",
                            "at the arm",
                            "target at the arm",
                            "target taken",
                        ];
                        format!(
                            "relation {:?} of object slot {}",
                            relation[k % 4],
                            k / 4 + 1
                        )
                    };
                    return Err(value_error(format!(
                        "observation {r}[{i}] = {}, expected {} ({what}): not a relational \
                         encoding of the state its one-hot part shows",
                        values[i], again[i]
                    )));
                }
            }
            return Ok(state);
        }
        let expected = match (one_hot, encoding) {
            (true, Encoding::Relational) => format!(
                "{} (the state vector), {one_hot_len} (its one-hot encoding) or \
                 {relational_len} (its relational encoding)",
                task.state_len()
            ),
            (true, _) => format!(
                "{} (the state vector) or {one_hot_len} (its one-hot encoding)",
                task.state_len()
            ),
            _ => format!("{} (the state vector)", task.state_len()),
        };
        Err(value_error(format!(
            "observation {r} has {} values, expected {expected}",
            values.len()
        )))
    }

    /// Q-values and valid actions of every row of `obs` (a 2-d float64 array).
    fn batch(&self, obs: &PyReadonlyArray2<'_, f64>) -> PyResult<(Vec<f32>, Vec<Vec<bool>>)> {
        let obs = obs.as_array();
        let k = self.agent.net.outputs();
        let mut q = vec![0.0f32; obs.nrows() * k];
        let mut valid = Vec::with_capacity(obs.nrows());
        let mut scratch = CriticScratch::default();
        for (r, values) in obs.rows().into_iter().enumerate() {
            let values: Vec<f64> = values.iter().copied().collect();
            let row = self.row(r, &values)?;
            self.agent
                .net
                .forward_one(&row.input, &mut scratch, &mut q[r * k..(r + 1) * k]);
            valid.push(row.valid);
        }
        Ok((q, valid))
    }
}

#[pymethods]
impl AgentCore {
    /// Loads the agent of `path`: an `agent.safetensors`, a folder holding one (`agent/`,
    /// `agent-final/`, `saved/episode-<k>/`) or a run folder (its `agent/`).
    #[new]
    fn new(path: PathBuf) -> PyResult<AgentCore> {
        let agent = Agent::load(&path).map_err(checkpoint_error)?;
        if agent.config.agent.time_aware {
            return Err(value_error(format!(
                "{}: a time-aware agent (agent.time_aware) reads the steps left in its episode \
                 beside the observation, which load_agent does not take yet; evaluate it with \
                 `pickplace eval --agent`",
                path.display()
            )));
        }
        let world = match agent.config.env.kind {
            EnvKind::PickPlace => World::PickPlace(agent.pick_place().map_err(checkpoint_error)?),
            EnvKind::BitFlip => World::BitFlip(
                BitFlip::new(agent.config.env.bits)
                    .ok_or_else(|| value_error("the agent's bit count is out of range"))?,
            ),
        };
        Ok(AgentCore { agent, world, path })
    }

    /// Q(obs, ·) for every row of `obs`, as a (rows, actions) float32 array.
    fn q_values<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let rows = obs.as_array().nrows();
        let (q, _) = self.batch(&obs)?;
        let k = self.agent.net.outputs();
        let array =
            numpy::ndarray::Array2::from_shape_vec((rows, k), q).expect("rows × actions values");
        Ok(PyArray2::from_owned_array(py, array))
    }

    /// The greedy action (a Gymnasium index) of every row of `obs`: among the valid actions
    /// when `mask` is true, among all when false.
    fn act<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f64>,
        mask: bool,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let (q, valid) = self.batch(&obs)?;
        let k = self.agent.net.outputs();
        let actions: Vec<i64> = valid
            .iter()
            .enumerate()
            .map(|(r, v)| greedy_index(&q[r * k..(r + 1) * k], mask.then_some(&v[..])) as i64)
            .collect();
        Ok(PyArray1::from_vec(py, actions))
    }

    /// The valid-action mask of every row of `obs` (rows, actions).
    fn action_masks<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<bool>>> {
        let rows = obs.as_array().nrows();
        let (_, valid) = self.batch(&obs)?;
        let k = self.agent.net.outputs();
        let array = numpy::ndarray::Array2::from_shape_vec(
            (rows, k),
            valid.into_iter().flatten().collect(),
        )
        .expect("rows × actions values");
        Ok(PyArray2::from_owned_array(py, array))
    }

    /// Writes the agent's critic as ONNX to `path` (`pickplace export --onnx`, the same
    /// bytes): the observation graph, or with `state_vector` the graph that encodes the lesson's
    /// state vector; `mask` adds the `mask` input, `q_only` leaves out the `action` output.
    /// Returns the file's size, opset, inputs and outputs. A folder that does not exist is
    /// `FileNotFoundError`, a folder for `path` `IsADirectoryError`, a file that cannot be
    /// written `OSError`, what cannot be exported `ValueError` naming it.
    fn export_onnx<'py>(
        &self,
        py: Python<'py>,
        path: PathBuf,
        state_vector: bool,
        mask: bool,
        q_only: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        if let Some(folder) = path.parent().filter(|p| !p.as_os_str().is_empty())
            && !folder.is_dir()
        {
            return Err(PyFileNotFoundError::new_err(format!(
                "{}: the folder {} does not exist; create it first",
                path.display(),
                folder.display()
            )));
        }
        if path.is_dir() {
            return Err(PyIsADirectoryError::new_err(format!(
                "{}: a folder, expected a file to write",
                path.display()
            )));
        }
        let options = OnnxOptions {
            state_vector,
            mask,
            q_only,
        };
        let model = write_onnx(&self.agent, &options, &path).map_err(|e| match e {
            ExportError::Write(w) => PyOSError::new_err(format!("{w}: {}", w.source)),
            other => value_error(other),
        })?;
        let ports = |ports: &[Port]| -> PyResult<Vec<Bound<'py, PyDict>>> {
            ports
                .iter()
                .map(|p| {
                    let d = PyDict::new(py);
                    d.set_item("name", &p.name)?;
                    d.set_item("dtype", p.elem)?;
                    let shape = PyList::empty(py);
                    for dim in &p.dims {
                        match dim {
                            Dim::Batch => shape.append("batch")?,
                            Dim::Fixed(n) => shape.append(n)?,
                        }
                    }
                    d.set_item("shape", shape)?;
                    d.set_item("doc", &p.doc)?;
                    Ok(d)
                })
                .collect()
        };
        let out = PyDict::new(py);
        out.set_item("path", path)?;
        out.set_item("bytes", model.bytes.len())?;
        out.set_item("opset", model.opset)?;
        out.set_item("inputs", ports(&model.inputs)?)?;
        out.set_item("outputs", ports(&model.outputs)?)?;
        Ok(out)
    }

    /// Whether the agent's config masks invalid actions (`agent.mask_invalid_actions`).
    #[getter]
    fn mask_invalid_actions(&self) -> bool {
        self.agent.mask_invalid_actions()
    }

    /// Layer widths: observation length, hidden…, actions (for the entity critic: its row's
    /// inputs, φ's widths, the heads' hidden widths, its actions).
    #[getter]
    fn sizes(&self) -> Vec<usize> {
        self.agent.meta.sizes.clone()
    }

    /// The critic's kind: "mlp" or "entity" (the object-centric critic).
    #[getter]
    fn critic(&self) -> String {
        self.agent.meta.critic.clone()
    }

    /// The training episode after which it was saved.
    #[getter]
    fn episode(&self) -> u64 {
        self.agent.meta.episode
    }

    /// The run's resolved config, as a nested dict.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_dict(py, &self.agent.config)
    }

    /// The path it was loaded from, as given.
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }
}
