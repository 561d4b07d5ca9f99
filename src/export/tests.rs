//! export › tests: the exported bytes decoded again (prost's derive decodes what it encodes)
//! and run by a reference interpreter of the few operators the graphs use, against the crate's
//! own encoding, critic and greedy choice. onnxruntime and `onnx.checker` check the same files
//! in the Python suite (python/tests/test_onnx.py); this keeps the graph's arithmetic tested
//! where `cargo test` runs.

use std::collections::HashMap;

use prost::Message as _;
use rand::Rng as _;

use super::onnx::{ModelProto, NodeProto, TensorProto};
use super::*;
use crate::config::TrainConfig;
use crate::env::{Env, PickPlace, State, Task};
use crate::learner::qnet::Mlp;
use crate::policy::{Policy, greedy_index};
use crate::seed;

/// A tensor of the interpreter: values and shape (rank 0 to 2).
#[derive(Clone, Debug)]
enum T {
    F(Vec<f32>, Vec<usize>),
    I(Vec<i64>, Vec<usize>),
    B(Vec<bool>, Vec<usize>),
}

impl T {
    fn shape(&self) -> &[usize] {
        match self {
            T::F(_, s) | T::I(_, s) | T::B(_, s) => s,
        }
    }
    fn f(&self) -> &[f32] {
        match self {
            T::F(v, _) => v,
            other => panic!("expected floats, got {other:?}"),
        }
    }
}

/// The index into a tensor of `shape` of element `(r, c)` of a broadcast `[rows, cols]`.
fn at(shape: &[usize], r: usize, c: usize) -> usize {
    match shape {
        [] => 0,
        [n] => {
            if *n == 1 {
                0
            } else {
                c
            }
        }
        [rows, cols] => {
            let r = if *rows == 1 { 0 } else { r };
            let c = if *cols == 1 { 0 } else { c };
            r * cols + c
        }
        _ => panic!("rank > 2"),
    }
}

/// The broadcast `[rows, cols]` shape of two tensors (every graph value is at most rank 2).
fn broadcast(a: &[usize], b: &[usize]) -> Vec<usize> {
    let pad = |s: &[usize]| -> [usize; 2] {
        match s {
            [] => [1, 1],
            [n] => [1, *n],
            [r, c] => [*r, *c],
            _ => panic!("rank > 2"),
        }
    };
    let (a, b) = (pad(a), pad(b));
    let dim = |x: usize, y: usize| {
        assert!(x == y || x == 1 || y == 1, "shapes {a:?} and {b:?}");
        x.max(y)
    };
    vec![dim(a[0], b[0]), dim(a[1], b[1])]
}

fn zip<A: Copy, B: Copy, R>(
    a: &[A],
    sa: &[usize],
    b: &[B],
    sb: &[usize],
    f: impl Fn(A, B) -> R,
) -> (Vec<R>, Vec<usize>) {
    let s = broadcast(sa, sb);
    let mut out = Vec::with_capacity(s[0] * s[1]);
    for r in 0..s[0] {
        for c in 0..s[1] {
            out.push(f(a[at(sa, r, c)], b[at(sb, r, c)]));
        }
    }
    (out, s)
}

fn attr(node: &NodeProto, name: &str) -> Option<i64> {
    node.attribute
        .iter()
        .find(|a| a.name.as_deref() == Some(name))
        .and_then(|a| a.i.or_else(|| a.ints.first().copied()))
}

fn tensor(t: &TensorProto) -> T {
    let shape: Vec<usize> = t.dims.iter().map(|&d| d as usize).collect();
    let raw = t.raw_data.as_deref().unwrap();
    match t.data_type {
        Some(onnx::FLOAT) => T::F(
            raw.chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            shape,
        ),
        Some(onnx::INT64) => T::I(
            raw.chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            shape,
        ),
        other => panic!("data type {other:?}"),
    }
}

/// Runs `model` on `inputs`; every value by name.
fn run(model: &ModelProto, inputs: &[(&str, T)]) -> HashMap<String, T> {
    let graph = model.graph.as_ref().unwrap();
    let mut v: HashMap<String, T> = graph
        .initializer
        .iter()
        .map(|t| (t.name.clone().unwrap(), tensor(t)))
        .collect();
    for (name, t) in inputs {
        v.insert(name.to_string(), t.clone());
    }
    for node in &graph.node {
        let x: Vec<&T> = node.input.iter().map(|n| &v[n]).collect();
        let out = match node.op_type.as_deref().unwrap() {
            "Gemm" => {
                let (a, sa) = (x[0].f(), x[0].shape());
                let (w, sw) = (x[1].f(), x[1].shape());
                let trans = attr(node, "transB") == Some(1);
                let (k, n) = if trans {
                    (sw[1], sw[0])
                } else {
                    (sw[0], sw[1])
                };
                assert_eq!(sa[1], k, "Gemm {:?}", node.name);
                let c = x[2].f();
                let mut out = vec![0.0f32; sa[0] * n];
                for r in 0..sa[0] {
                    for j in 0..n {
                        let mut s = c[at(x[2].shape(), r, j)];
                        for i in 0..k {
                            let wij = if trans { w[j * k + i] } else { w[i * n + j] };
                            s += a[r * k + i] * wij;
                        }
                        out[r * n + j] = s;
                    }
                }
                T::F(out, vec![sa[0], n])
            }
            "Relu" => T::F(
                x[0].f().iter().map(|&a| a.max(0.0)).collect(),
                x[0].shape().to_vec(),
            ),
            op @ ("Add" | "Sub" | "Mul" | "Div") => match (x[0], x[1]) {
                (T::F(a, sa), T::F(b, sb)) => {
                    let (o, s) = zip(a, sa, b, sb, |p, q| match op {
                        "Add" => p + q,
                        "Sub" => p - q,
                        "Mul" => p * q,
                        _ => p / q,
                    });
                    T::F(o, s)
                }
                (T::I(a, sa), T::I(b, sb)) if op == "Add" => {
                    let (o, s) = zip(a, sa, b, sb, |p, q| p + q);
                    T::I(o, s)
                }
                other => panic!("{op} of {other:?}"),
            },
            op @ ("Greater" | "Less") => {
                let (o, s) = zip(x[0].f(), x[0].shape(), x[1].f(), x[1].shape(), |p, q| {
                    if op == "Greater" { p > q } else { p < q }
                });
                T::B(o, s)
            }
            "Or" => match (x[0], x[1]) {
                (T::B(a, sa), T::B(b, sb)) => {
                    let (o, s) = zip(a, sa, b, sb, |p, q| p || q);
                    T::B(o, s)
                }
                other => panic!("Or of {other:?}"),
            },
            "Cast" => match x[0] {
                T::B(a, s) => T::F(a.iter().map(|&b| b as u8 as f32).collect(), s.clone()),
                other => panic!("Cast of {other:?}"),
            },
            "Concat" => {
                let rows = x[0].shape()[0];
                let width: usize = x.iter().map(|t| t.shape()[1]).sum();
                let mut out = Vec::with_capacity(rows * width);
                for r in 0..rows {
                    for t in &x {
                        let c = t.shape()[1];
                        out.extend_from_slice(&t.f()[r * c..(r + 1) * c]);
                    }
                }
                T::F(out, vec![rows, width])
            }
            "ReduceMax" => {
                let s = x[0].shape();
                let rows = x[0].f().chunks(s[1]);
                T::F(
                    rows.map(|r| r.iter().copied().fold(f32::NEG_INFINITY, f32::max))
                        .collect(),
                    vec![s[0], 1],
                )
            }
            "Where" => match x[0] {
                T::B(c, sc) => {
                    let s = broadcast(sc, x[1].shape());
                    let (a, b) = (x[1].f(), x[2].f());
                    let mut out = Vec::new();
                    for r in 0..s[0] {
                        for j in 0..s[1] {
                            out.push(if c[at(sc, r, j)] {
                                a[at(x[1].shape(), r, j)]
                            } else {
                                b[at(x[2].shape(), r, j)]
                            });
                        }
                    }
                    T::F(out, s)
                }
                other => panic!("Where on {other:?}"),
            },
            "ArgMax" => {
                assert_eq!(attr(node, "select_last_index"), Some(0));
                let s = x[0].shape();
                let rows = x[0].f().chunks(s[1]);
                // The first of the largest (ONNX with select_last_index = 0).
                let idx = rows.map(|r| {
                    let mut best = 0;
                    for (i, &q) in r.iter().enumerate() {
                        if q > r[best] {
                            best = i;
                        }
                    }
                    best as i64
                });
                T::I(idx.collect(), vec![s[0]])
            }
            other => panic!("operator {other} has no reference here"),
        };
        v.insert(node.output[0].clone(), out);
    }
    v
}

/// A config of the PickPlace task (n, m) with `encoding`, a small critic and `configure`'s
/// changes, and an agent of it with random weights.
fn agent(n: usize, m: usize, encoding: Encoding, configure: impl Fn(&mut TrainConfig)) -> Agent {
    let mut config = TrainConfig::default();
    config.env.objects = n;
    config.env.locations = m;
    config.env.encoding = encoding;
    config.agent.hidden = vec![16, 8];
    configure(&mut config);
    let sizes = config.critic_sizes().unwrap();
    let net = Mlp::new(&sizes, &mut seed::stream(7, seed::Stream::Init));
    Agent::new(&config, net.into(), 3)
}

/// `count` states reached by random valid actions from random starts (repeats included).
fn reachable(task: Task, count: usize) -> Vec<State> {
    let mut env = PickPlace::new(task, crate::env::RewardKind::Shaped, Encoding::Raw);
    let mut rng = seed::stream(11, seed::Stream::Policy);
    let mut out = Vec::with_capacity(count);
    let mut s = env.reset(Some(0));
    let mut valid = vec![false; env.num_actions()];
    while out.len() < count {
        out.push(s);
        if rng.random_range(0..12) == 0 {
            s = env.reset(Some(rng.random()));
            continue;
        }
        env.valid_actions(&s, &mut valid);
        let a = crate::policy::random_index(&mut rng, valid.len(), Some(&valid));
        let step = env.step(a);
        s = if step.terminated {
            env.reset(Some(rng.random()))
        } else {
            step.state
        };
    }
    out
}

fn state_rows(task: Task, states: &[State]) -> T {
    let n = task.objects();
    let mut v = Vec::new();
    for s in states {
        v.push(s.arm_pos as f32);
        v.push(s.arm_state as f32);
        v.extend(s.objects_pos[..n].iter().map(|&p| p as f32));
        v.extend(s.target_pos[..n].iter().map(|&p| p as f32));
    }
    T::F(v, vec![states.len(), task.state_len()])
}

/// The value the critic's first layer reads (the encoded observation).
fn critic_input(model: &ModelProto) -> String {
    let graph = model.graph.as_ref().unwrap();
    let first = graph
        .node
        .iter()
        .find(|n| n.input.get(1).map(String::as_str) == Some("layers.0.weight"))
        .unwrap();
    first.input[0].clone()
}

fn decode(bytes: &[u8]) -> ModelProto {
    ModelProto::decode(bytes).expect("the export decodes")
}

const STATE: OnnxOptions = OnnxOptions {
    state_vector: true,
    mask: false,
    q_only: false,
};

/// Every encoding, on tasks of 1 to 4 objects: the state-vector graph's observation equals
/// `Encoding::encode` exactly on 400 reachable states each, its Q-values the critic's
/// `forward_one` within 1e-5 (an f32 sum in another order), and its `action` the agent's greedy
/// policy through its own mask, exactly.
#[test]
fn the_state_vector_graph_encodes_as_the_crate_and_acts_as_the_agent() {
    for (n, m) in [(1, 3), (2, 6), (3, 5), (4, 7)] {
        for encoding in [
            Encoding::Raw,
            Encoding::OneHot,
            Encoding::OneHotSorted,
            Encoding::Relational,
        ] {
            for (mask, keep_wait) in [(false, false), (true, false), (true, true)] {
                let agent = agent(n, m, encoding, |c| {
                    c.agent.mask_invalid_actions = mask;
                    c.agent.mask_keeps_wait = keep_wait;
                });
                let task = agent.task().unwrap();
                let env = agent.pick_place().unwrap();
                let model = decode(&onnx_model(&agent, &STATE).unwrap().bytes);
                let states = reachable(task, 400);
                let out = run(&model, &[("state", state_rows(task, &states))]);
                let obs = out[&critic_input(&model)].f().to_vec();
                let q = out["q_values"].f().to_vec();
                let T::I(actions, _) = &out["action"] else {
                    panic!("action is int64")
                };
                let (w, k) = (agent.net.inputs(), agent.net.outputs());
                let mut policy = agent.policy();
                for (r, s) in states.iter().enumerate() {
                    let mut expected = vec![0.0; w];
                    encoding.encode(task, s, &mut expected);
                    assert_eq!(
                        &obs[r * w..(r + 1) * w],
                        &expected[..],
                        "{encoding:?} {s:?}"
                    );
                    let reference = policy.q_values(&env, s, 0).to_vec();
                    for (a, b) in q[r * k..(r + 1) * k].iter().zip(&reference) {
                        assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} vs {b}");
                    }
                    let greedy = policy.act(&env, s, 0);
                    assert_eq!(actions[r], greedy as i64 + 1, "{encoding:?} {s:?}");
                }
            }
        }
    }
}

/// A time-aware agent's state-vector graph reads `steps_taken` and appends max(T − t, 0)/T,
/// equal to `AgentView::encode`'s feature for every t from 0 past T (the division is the same
/// f32 division).
#[test]
fn the_time_feature_is_the_agents_own() {
    let agent = agent(2, 4, Encoding::OneHot, |c| {
        c.agent.time_aware = true;
        c.training.max_steps_per_episode = 7;
    });
    let task = agent.task().unwrap();
    let env = agent.pick_place().unwrap();
    let model = decode(&onnx_model(&agent, &STATE).unwrap().bytes);
    let states = reachable(task, 12);
    let ts: Vec<f32> = (0..12).map(|t| t as f32).collect();
    let out = run(
        &model,
        &[
            ("state", state_rows(task, &states)),
            ("steps_taken", T::F(ts, vec![12, 1])),
        ],
    );
    let obs = out[&critic_input(&model)].f();
    let w = agent.net.inputs();
    for (t, s) in states.iter().enumerate() {
        let mut expected = vec![0.0; w];
        agent.view().encode(&env, s, t as u32, &mut expected);
        assert_eq!(&obs[t * w..(t + 1) * w], &expected[..], "t = {t}");
    }
}

/// The critic's weights are the checkpoint's, bit for bit, under the checkpoint's names, in
/// PyTorch's `[out, in]` layout; the export is the same bytes every time.
#[test]
fn the_weights_round_trip_exactly_and_the_bytes_are_deterministic() {
    let agent = agent(2, 6, Encoding::Relational, |_| {});
    let options = OnnxOptions::default();
    let bytes = onnx_model(&agent, &options).unwrap().bytes;
    assert_eq!(bytes, onnx_model(&agent, &options).unwrap().bytes);
    let model = decode(&bytes);
    assert_eq!(model.ir_version, Some(IR_VERSION));
    assert_eq!(model.opset_import[0].version, Some(OPSET));
    let graph = model.graph.unwrap();
    let find = |name: &str| {
        tensor(
            graph
                .initializer
                .iter()
                .find(|t| t.name.as_deref() == Some(name))
                .unwrap(),
        )
    };
    for (l, layer) in agent.net.layers().iter().enumerate() {
        let w = find(&format!("layers.{l}.weight"));
        assert_eq!(w.shape(), [layer.fan_out, layer.fan_in]);
        let held = &agent.net.params()[layer.weight.clone()];
        for j in 0..layer.fan_out {
            for k in 0..layer.fan_in {
                assert_eq!(
                    w.f()[j * layer.fan_in + k].to_bits(),
                    held[k * layer.fan_out + j].to_bits()
                );
            }
        }
        let b = find(&format!("layers.{l}.bias"));
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(b.f()), bits(&agent.net.params()[layer.bias.clone()]));
    }
    let names: Vec<_> = graph
        .input
        .iter()
        .map(|v| v.name.clone().unwrap())
        .collect();
    assert_eq!(names, ["observation"]);
    let names: Vec<_> = graph
        .output
        .iter()
        .map(|v| v.name.clone().unwrap())
        .collect();
    assert_eq!(names, ["q_values", "action"]);
}

/// The mask input decides as `greedy_index` does, ties and all: a critic of zeros gives equal
/// Q-values, so the action is the first allowed one (1-based), and with none allowed the first
/// of all. A NaN mask entry counts as not allowed.
#[test]
fn the_mask_input_picks_as_greedy_index_does_on_ties() {
    let mut agent = agent(1, 3, Encoding::OneHot, |_| {});
    agent.net.params_mut().fill(0.0);
    let options = OnnxOptions {
        mask: true,
        ..OnnxOptions::default()
    };
    let model = decode(&onnx_model(&agent, &options).unwrap().bytes);
    let masks: [[f32; 5]; 5] = [
        [0.0, 1.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 1.0],
        [0.0; 5],
        [1.0; 5],
        [f32::NAN, 0.2, 0.7, 1.0, 0.0],
    ];
    let obs = vec![0.0; 5 * agent.net.inputs()];
    let out = run(
        &model,
        &[
            ("observation", T::F(obs, vec![5, agent.net.inputs()])),
            ("mask", T::F(masks.concat(), vec![5, 5])),
        ],
    );
    let T::I(actions, _) = &out["action"] else {
        panic!()
    };
    let q = [0.0f32; 5];
    for (r, m) in masks.iter().enumerate() {
        let valid: Vec<bool> = m.iter().map(|&x| x > 0.5).collect();
        assert_eq!(actions[r], greedy_index(&q, Some(&valid)) as i64 + 1);
    }
    assert_eq!(actions, &[2, 5, 1, 1, 3]);
}

/// Only `q_values` with `q_only`: one input, one output, no mask of the agent's own.
#[test]
fn a_q_only_graph_has_one_input_and_one_output() {
    let agent = agent(2, 6, Encoding::Relational, |c| {
        c.agent.mask_invalid_actions = true
    });
    let model = onnx_model(
        &agent,
        &OnnxOptions {
            state_vector: true,
            q_only: true,
            mask: false,
        },
    )
    .unwrap();
    let names = |ports: &[Port]| ports.iter().map(|p| p.name.clone()).collect::<Vec<_>>();
    assert_eq!(names(&model.inputs), ["state"]);
    assert_eq!(names(&model.outputs), ["q_values"]);
    let ops: Vec<String> = decode(&model.bytes)
        .graph
        .unwrap()
        .node
        .into_iter()
        .map(|n| n.op_type.unwrap())
        .collect();
    // Only the operators MATLAB makes built-in layers of.
    for op in &ops {
        assert!(
            ["Gemm", "Relu", "Add", "Sub", "Mul", "Concat", "Div"].contains(&op.as_str()),
            "{op}"
        );
    }
}

/// Refusals name what was asked and why: a bit-flip agent's state-vector graph, a mask with
/// only Q-values. The bit-flip agent's observation graph is exported.
#[test]
fn what_cannot_be_exported_is_refused_by_name() {
    let bits = agent(1, 3, Encoding::Raw, |c| {
        c.env.kind = crate::config::EnvKind::BitFlip;
        c.env.bits = 5;
    });
    let err = onnx_model(&bits, &STATE).unwrap_err().to_string();
    assert!(
        err.contains("bit-flip") && err.contains("no lesson state vector"),
        "{err}"
    );
    let ok = onnx_model(&bits, &OnnxOptions::default()).unwrap();
    assert_eq!(ok.inputs[0].dims, [Dim::Batch, Dim::Fixed(10)]);
    let plain = agent(1, 3, Encoding::Raw, |_| {});
    let err = onnx_model(
        &plain,
        &OnnxOptions {
            mask: true,
            q_only: true,
            state_vector: false,
        },
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("mask") && err.contains("q_values"), "{err}");
}
