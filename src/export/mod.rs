//! export: a trained agent's critic as an ONNX file, after run (it reads an [`Agent`]
//! checkpoint) and below the edges (the CLI's `pickplace export`, Python's
//! `Agent.export_onnx`); nothing in the library depends on it. Pure Rust: no Python, no
//! `protoc` at build or run time ([`onnx`] says why its messages are declared by hand and
//! encoded by prost).
//!
//! Two graphs, both opset [`OPSET`] (IR version [`IR_VERSION`]):
//!
//! - the **observation graph** reads what the critic reads — the agent's encoded observation
//!   (`observation`, `[batch, inputs]`, with a time-aware agent's (T − t)/T last);
//! - the **state-vector graph** (`state_vector`) reads the lesson's state vector (`state`,
//!   `[batch, 2 + 2N]`) and encodes it inside the graph, exactly as the agent's encoding does
//!   (`export::encoding`); a time-aware agent's graph also reads `steps_taken` (`[batch, 1]`, the
//!   0-based step index t) and computes (T − t)/T. Bit-flip agents have no state vector: this
//!   graph is refused for them, naming the task.
//!
//! Both give `q_values` (`[batch, actions]`, float32: column a is the lesson's action a + 1)
//! and, unless `q_only`, `action` (`[batch]`, int64): the **1-based lesson action** of the
//! largest Q-value among the allowed actions, the first on ties, every action when none is
//! allowed — [`crate::policy::greedy_index`]'s choice. Allowed are: with `mask`, the actions
//! where the `mask` input (`[batch, actions]`, float32) is above 0.5; without it, in the
//! state-vector graph of an agent that masks, the agent's own mask computed from the state (its
//! valid actions, and the wait with `agent.mask_keeps_wait`); otherwise every action.
//!
//! The critic's layers are `Gemm` nodes over the checkpoint's own `layers.{l}.weight`
//! (`[out, in]`, `transB = 1`) and `layers.{l}.bias`, their f32 values bit for bit, with `Relu`
//! between them. The encoding uses only `Gemm`, `Relu`, `Add`, `Sub`, `Mul`, `Concat` and `Div`
//! (MathWorks documents `importNetworkFromONNX` as making built-in layers of each; not imported
//! here, where there is no MATLAB); the `action` output adds
//! `Greater`, `Less`, `Cast`, `ReduceMax`, `Or`, `Where` and `ArgMax`, which is why the graph
//! for MATLAB's `rlVectorQValueFunction` is the `q_only` one.

mod encoding;
mod graph;
pub mod onnx;

use std::path::Path;

use crate::config::EnvKind;
use crate::env::Encoding;
use crate::error::WriteError;
use crate::learner::critic::Critic;
use crate::run::{Agent, write_atomic};
use graph::{Builder, Value};
use onnx::{Dim, FLOAT, INT64, attr_int, value_info};

/// The ONNX operator set the graphs use (every operator in them is defined in it; MATLAB's
/// `importNetworkFromONNX` reads it by MathWorks' documentation, onnxruntime in the tests).
pub const OPSET: i64 = 13;
/// The ONNX IR version written: 7, the one that goes with opset 13.
pub const IR_VERSION: i64 = 7;

/// What to export.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OnnxOptions {
    /// Read the lesson's state vector and encode it in the graph (else the observation).
    pub state_vector: bool,
    /// A `mask` input choosing the actions `action` picks among.
    pub mask: bool,
    /// Only the `q_values` output (no `action`): one input, one output, as MATLAB's
    /// `rlVectorQValueFunction` wants a critic.
    pub q_only: bool,
}

/// An agent or a choice of options the export refuses.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The agent's kind cannot be exported this way.
    #[error("cannot export {what}: {reason}")]
    Unsupported {
        /// What was asked for, naming the kind.
        what: String,
        /// Why, and what can be exported instead.
        reason: String,
    },
    /// The file could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// A graph input or output: its name, element type, shape and meaning.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Port {
    /// Its name in the graph.
    pub name: String,
    /// `float32` or `int64`.
    pub elem: &'static str,
    /// Its shape, `batch` first.
    pub dims: Vec<Dim>,
    /// What it holds.
    pub doc: String,
}

impl std::fmt::Display for Port {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dims: Vec<String> = self.dims.iter().map(Dim::to_string).collect();
        write!(f, "{} {} [{}]", self.name, self.elem, dims.join(", "))
    }
}

/// An exported model: its bytes and its inputs and outputs.
#[derive(Clone, Debug)]
pub struct OnnxModel {
    /// The `.onnx` file's bytes.
    pub bytes: Vec<u8>,
    /// The graph's inputs.
    pub inputs: Vec<Port>,
    /// The graph's outputs.
    pub outputs: Vec<Port>,
    /// The opset.
    pub opset: i64,
}

/// The name the refusals give the agent's observation kind.
fn kind_name(agent: &Agent) -> String {
    match agent.config.env.kind {
        EnvKind::BitFlip => "bit-flip".into(),
        EnvKind::PickPlace => Encoding::name(agent.config.env.encoding).into(),
    }
}

/// Checks `options` against the agent: every env kind and encoding the project ships is
/// either exported or refused here, by name.
fn check(agent: &Agent, options: &OnnxOptions) -> Result<(), ExportError> {
    if let Critic::Entity(_) = agent.net {
        return Err(ExportError::Unsupported {
            what: "the entity critic (agent.critic = \"entity\")".into(),
            reason: "its shared per-location network and pooling are not exported to ONNX yet; \
                     an MLP agent exports"
                .into(),
        });
    }
    if options.q_only && options.mask {
        return Err(ExportError::Unsupported {
            what: "a mask input with only the q_values output".into(),
            reason: "the mask chooses among actions for the action output, which a \
                     q-values-only graph leaves out; drop one of the two"
                .into(),
        });
    }
    if options.state_vector && agent.config.env.belief && agent.config.env.noise.has_sensor() {
        return Err(ExportError::Unsupported {
            what: "the state-vector graph of a belief agent under sensor noise (env.belief)".into(),
            reason: "its input is its belief over the episode's readings, which one state vector \
                     does not carry: export the observation graph (without the state vector) \
                     and feed it the belief's expected encoding (docs/optimum-and-noise.md)"
                .into(),
        });
    }
    if options.state_vector {
        match agent.config.env.kind {
            EnvKind::PickPlace => match agent.config.env.encoding {
                Encoding::Raw
                | Encoding::OneHot
                | Encoding::OneHotSorted
                | Encoding::Relational => {}
                Encoding::Entity => {
                    return Err(ExportError::Unsupported {
                        what: "the state-vector graph of the entity encoding".into(),
                        reason: "its per-location facts (env::entities) are not built from \
                                 the state vector inside the graph; export the observation \
                                 graph (without the state vector) and feed it the encoding"
                            .into(),
                    });
                }
            },
            EnvKind::BitFlip => {
                return Err(ExportError::Unsupported {
                    what: "the state-vector graph of a bit-flip agent".into(),
                    reason: "the bit-flip task has no lesson state vector: its observation is \
                             its bits then its goal as 0/1, which the observation graph reads \
                             as it is (export without the state vector)"
                        .into(),
                });
            }
        }
    }
    Ok(())
}

/// The ONNX model of `agent`'s critic with `options` (see the module's documentation).
pub fn onnx_model(agent: &Agent, options: &OnnxOptions) -> Result<OnnxModel, ExportError> {
    check(agent, options)?;
    let Critic::Mlp(net) = &agent.net else {
        unreachable!("check refuses every other critic")
    };
    let view = agent.view();
    let actions = net.outputs();
    let mut b = Builder::default();
    let mut inputs = Vec::new();

    // The critic's input: the observation as given, or encoded from the state vector.
    let (obs, own_mask) = if options.state_vector {
        let task = agent.task().map_err(|e| ExportError::Unsupported {
            what: format!("the state-vector graph of a {} agent", kind_name(agent)),
            reason: e.to_string(),
        })?;
        let state = Value::new("state", task.state_len());
        inputs.push(Port {
            name: state.name.clone(),
            elem: "float32",
            dims: vec![Dim::Batch, Dim::Fixed(state.width)],
            doc: format!(
                "the lesson's state vector [arm_pos, arm_state, objects_pos(1..{n}), \
                 target_pos(1..{n})] of a state of {n} objects on {m} locations, as float32 \
                 (positions 1-based, 0 for a carried object)",
                n = task.objects(),
                m = task.locations()
            ),
        });
        let mut obs = encoding::observation(&mut b, task, agent.config.env.encoding, &state);
        if let Some(limit) = view.time_limit {
            inputs.push(Port {
                name: "steps_taken".into(),
                elem: "float32",
                dims: vec![Dim::Batch, Dim::Fixed(1)],
                doc: format!(
                    "the 0-based index t of the step within the episode (0 at its start): the \
                     time-aware agent reads max(T - t, 0) / T with T = {limit}"
                ),
            });
            let t = Value::new("steps_taken", 1);
            let left = b.linear(
                &t,
                &[graph::Column {
                    terms: vec![(0, -1.0)],
                    offset: limit as f32,
                }],
                None,
            );
            let left = b.op("Relu", &[&left.name], vec![], None);
            let t_const = b.constant("T", &[1], &[limit as f32]);
            let feature = b.op("Div", &[&left, &t_const], vec![], None);
            obs = b.concat(&[&obs, &Value::new(&feature, 1)], None);
        }
        let own = (view.mask_invalid && !options.mask && !options.q_only)
            .then(|| encoding::agent_mask(&mut b, task, &state, view.keep_wait));
        (obs, own)
    } else {
        let obs = Value::new("observation", net.inputs());
        let what = match agent.config.env.kind {
            EnvKind::BitFlip => "the bits then the goal, as 0/1".to_string(),
            EnvKind::PickPlace if agent.config.env.belief => format!(
                "the expected {} encoding of the agent's belief (env.belief; a state known \
                 exactly encodes as itself)",
                Encoding::name(agent.config.env.encoding)
            ),
            EnvKind::PickPlace => format!(
                "the agent's {} encoding of the state",
                Encoding::name(agent.config.env.encoding)
            ),
        };
        let time = view.time_limit.map_or(String::new(), |limit| {
            format!(", then max(T - t, 0) / T with T = {limit} (t the 0-based step index)")
        });
        inputs.push(Port {
            name: obs.name.clone(),
            elem: "float32",
            dims: vec![Dim::Batch, Dim::Fixed(obs.width)],
            doc: format!("the critic's input: {what}{time}"),
        });
        (obs, None)
    };
    assert_eq!(
        obs.width,
        net.inputs(),
        "the encoding's width is the critic's"
    );

    // The critic: Gemm with the checkpoint's [out, in] weights, ReLU between layers.
    let mut h = obs.name.clone();
    let last = net.layers().len() - 1;
    for (l, layer) in net.layers().iter().enumerate() {
        let w = &net.params[layer.weight.clone()];
        let mut out_in = Vec::with_capacity(w.len());
        for j in 0..layer.fan_out {
            for k in 0..layer.fan_in {
                out_in.push(w[k * layer.fan_out + j]);
            }
        }
        let (wn, bn) = (format!("layers.{l}.weight"), format!("layers.{l}.bias"));
        b.named_constant(&wn, &[layer.fan_out, layer.fan_in], &out_in);
        b.named_constant(&bn, &[layer.fan_out], &net.params[layer.bias.clone()]);
        let output = (l == last).then_some("q_values");
        h = b.op("Gemm", &[&h, &wn, &bn], vec![attr_int("transB", 1)], output);
        if l < last {
            h = b.op("Relu", &[&h], vec![], None);
        }
    }
    let mut outputs = vec![Port {
        name: "q_values".into(),
        elem: "float32",
        dims: vec![Dim::Batch, Dim::Fixed(actions)],
        doc: match agent.config.env.kind {
            EnvKind::PickPlace => "Q(s, a) for every action, in the lesson's order: column a is \
                                   lesson action a + 1 (1 pick, 2 place, k >= 3 move to \
                                   location k - 2)"
                .into(),
            EnvKind::BitFlip => {
                "Q(s, a) for every action: column a flips bit a + 1 (1-based)".into()
            }
        },
    }];

    if !options.q_only {
        let allowed = if options.mask {
            inputs.push(Port {
                name: "mask".into(),
                elem: "float32",
                dims: vec![Dim::Batch, Dim::Fixed(actions)],
                doc: "the actions action may pick: allowed where above 0.5 (1 allowed, 0 not); \
                      with none allowed, every action is"
                    .into(),
            });
            Some("mask".to_string())
        } else {
            own_mask.map(|m| m.name)
        };
        action_output(&mut b, &h, allowed.as_deref());
        outputs.push(Port {
            name: "action".into(),
            elem: "int64",
            dims: vec![Dim::Batch],
            doc: "the greedy action, 1-based as the lesson numbers actions: the largest \
                  Q-value among the allowed actions, the first on ties"
                .into(),
        });
    }

    let graph = onnx::GraphProto {
        node: b.nodes,
        name: Some("pickplace_critic".into()),
        initializer: b.initializers,
        doc_string: Some(graph_doc(agent, options)),
        input: inputs.iter().map(port_info).collect(),
        output: outputs.iter().map(port_info).collect(),
    };
    let model = onnx::ModelProto {
        ir_version: Some(IR_VERSION),
        producer_name: Some("pickplace-rl".into()),
        producer_version: Some(env!("CARGO_PKG_VERSION").into()),
        domain: Some("pickplace_rl".into()),
        model_version: Some(1),
        doc_string: Some(
            "A pickplace-rl DQN agent's critic (pickplace export --onnx); see docs/export.md"
                .into(),
        ),
        graph: Some(graph),
        opset_import: vec![onnx::OperatorSetIdProto {
            domain: Some(String::new()),
            version: Some(OPSET),
        }],
        metadata_props: metadata(agent, options),
    };
    Ok(OnnxModel {
        bytes: onnx::encode(&model),
        inputs,
        outputs,
        opset: OPSET,
    })
}

/// `action` from the Q-values `q`: the 1-based index of the largest among the allowed
/// columns (where `allowed` > 0.5, or every column when none is or `allowed` is `None`).
fn action_output(b: &mut Builder, q: &str, allowed: Option<&str>) {
    let scores = match allowed {
        None => q.to_string(),
        Some(mask) => {
            let half = b.constant("half", &[], &[0.5]);
            let ok = b.op("Greater", &[mask, &half], vec![], None);
            let ok_f = b.op("Cast", &[&ok], vec![attr_int("to", FLOAT as i64)], None);
            let any = b.row_max(&ok_f);
            let none = b.op("Less", &[&any, &half], vec![], None);
            let open = b.op("Or", &[&ok, &none], vec![], None);
            let floor = b.constant("minus_inf", &[], &[f32::NEG_INFINITY]);
            b.op("Where", &[&open, q, &floor], vec![], None)
        }
    };
    let index = b.op(
        "ArgMax",
        &[&scores],
        vec![
            attr_int("axis", 1),
            attr_int("keepdims", 0),
            attr_int("select_last_index", 0),
        ],
        None,
    );
    let one = b.constant_i64("one", &[], &[1]);
    b.op("Add", &[&index, &one], vec![], Some("action"));
}

fn port_info(p: &Port) -> onnx::ValueInfoProto {
    let elem = if p.elem == "int64" { INT64 } else { FLOAT };
    value_info(&p.name, elem, &p.dims, &p.doc)
}

/// The task and options, in words, for the graph's documentation.
fn graph_doc(agent: &Agent, options: &OnnxOptions) -> String {
    let env = &agent.config.env;
    let task = match env.kind {
        EnvKind::BitFlip => format!("bit-flip, {} bits", env.bits),
        EnvKind::PickPlace => format!(
            "{} objects on {} locations, {} encoding",
            env.objects,
            env.locations,
            Encoding::name(env.encoding)
        ),
    };
    let input = if options.state_vector {
        "the lesson's state vector, encoded in the graph"
    } else {
        "the agent's observation"
    };
    format!(
        "critic {:?} (ReLU hidden layers) of a pickplace-rl agent ({task}) saved after episode \
         {}; input: {input}",
        agent.meta.sizes, agent.meta.episode
    )
}

/// The model's metadata: what it was exported from, and how to read it.
fn metadata(agent: &Agent, options: &OnnxOptions) -> Vec<onnx::StringStringEntryProto> {
    let env = &agent.config.env;
    let view = agent.view();
    let mask = if options.q_only {
        "none (q_values only)"
    } else if options.mask {
        "input"
    } else if options.state_vector && view.mask_invalid {
        if view.keep_wait {
            "the agent's own (valid actions and the wait), from the state"
        } else {
            "the agent's own (valid actions), from the state"
        }
    } else {
        "none (every action)"
    };
    let mut entries = vec![
        ("pickplace.env", kind_name(agent)),
        ("pickplace.sizes", format!("{:?}", agent.meta.sizes)),
        ("pickplace.episode", agent.meta.episode.to_string()),
        ("pickplace.checkpoint_sha256", agent.meta.sha256.clone()),
        (
            "pickplace.input",
            if options.state_vector {
                "state vector"
            } else {
                "observation"
            }
            .into(),
        ),
        ("pickplace.action_mask", mask.into()),
        (
            "pickplace.actions",
            "q_values column a is lesson action a + 1; action is 1-based".into(),
        ),
    ];
    if env.kind == EnvKind::PickPlace {
        entries.push(("pickplace.objects", env.objects.to_string()));
        entries.push(("pickplace.locations", env.locations.to_string()));
    } else {
        entries.push(("pickplace.bits", env.bits.to_string()));
    }
    if let Some(limit) = view.time_limit {
        entries.push(("pickplace.time_limit", limit.to_string()));
    }
    entries
        .into_iter()
        .map(|(k, v)| onnx::StringStringEntryProto {
            key: Some(k.into()),
            value: Some(v),
        })
        .collect()
}

/// Writes `agent`'s ONNX model with `options` to `path` atomically (a temporary file beside
/// it, then a rename).
pub fn write_onnx(
    agent: &Agent,
    options: &OnnxOptions,
    path: &Path,
) -> Result<OnnxModel, ExportError> {
    let model = onnx_model(agent, options)?;
    write_atomic(path, &model.bytes)?;
    Ok(model)
}

#[cfg(test)]
mod tests;
