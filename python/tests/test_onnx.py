"""python › tests: the ONNX export (``Agent.export_onnx``, ``pickplace export --onnx``) read by
the ``onnx`` package and run by onnxruntime. For a tiny agent of every encoding the presets use
(raw, one-hot, relational, with and without the mask's wait) and of ``one-hot-sorted`` and
bit-flip: ``onnx.checker`` accepts every graph; on 10,000 encodings of reachable states
onnxruntime's ``q_values`` equal the agent's own within a relative 1e-5 (absolute 1e-4 near 0)
and its ``action`` the agent's greedy action exactly (1-based), masked and not; the
state-vector graph, which encodes the lesson's state vector inside itself, gives bit for bit
the Q-values of the observation graph fed the Rust encoding; the weights are the checkpoint's
bit for bit. A time-aware agent (which ``load_agent`` refuses) is checked against a numpy
forward pass of its ``agent.safetensors``."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import onnx  # the package's test extra installs onnx and onnxruntime: never skipped
import onnxruntime as ort
import pytest
from onnx import numpy_helper

from pickplace_rl import PickPlaceEnv, load_agent, train

STATES = 10_000
#: The operators MATLAB's importNetworkFromONNX turns into built-in layers, which the q-only
#: graphs (the ones for rlVectorQValueFunction) are restricted to.
MATLAB_BUILT_IN = {"Gemm", "Relu", "Add", "Sub", "Mul", "Concat", "Div"}

#: (label, preset, overrides): a tiny agent of each encoding the presets use, the sorted one
#: no preset uses, and the mask that keeps the wait.
AGENTS = [
    ("raw", "lesson-2obj-dqn", {}),
    ("one-hot", "risky-2obj", {}),
    ("relational", "fast-3obj", {}),
    ("relational-wait", "pushy-2obj", {}),
    ("one-hot-sorted", "fast-2obj", {"env.encoding": "one-hot-sorted"}),
]
OBSERVATION = {"raw": "state", "one-hot": "one-hot", "one-hot-sorted": "one-hot-sorted", "relational": "relational"}


@pytest.fixture(scope="module")
def agents(tmp_path_factory) -> dict:
    """label → (run folder, agent), each trained 30 episodes (the weights need not be good)."""
    root = tmp_path_factory.mktemp("onnx")
    out = {}
    for label, preset, overrides in AGENTS:
        run = root / label
        train(preset, overrides=overrides, episodes=30, holdout=0, out=run)
        out[label] = (run, load_agent(run))
    return out


def reachable(objects: int, locations: int, observation: str, count: int = STATES, seed: int = 0):
    """``count`` reachable states (random valid actions from random starts, restarting now and
    then and on success) as state vectors and as the agent's observations, from two
    environments in lockstep."""
    rng = np.random.default_rng(seed)
    plain = PickPlaceEnv(objects=objects, locations=locations, max_steps=10**6)
    coded = PickPlaceEnv(objects=objects, locations=locations, max_steps=10**6, observation=observation)
    states, observations = [], []
    s, info = plain.reset(seed=seed)
    o, _ = coded.reset(seed=seed)
    while len(states) < count:
        states.append(s)
        observations.append(o)
        valid = np.flatnonzero(info["action_mask"])
        a = int(rng.choice(valid))
        s, _, terminated, _, info = plain.step(a)
        o, *_ = coded.step(a)
        if terminated or rng.random() < 0.05:
            start = int(rng.integers(2**31))
            s, info = plain.reset(seed=start)
            o, _ = coded.reset(seed=start)
    return np.array(states, dtype=np.float32), np.array(observations, dtype=np.float32)


def session(path: Path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def checked(path: Path) -> onnx.ModelProto:
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    return model


def assert_q_close(q, expected):
    """Relative 1e-5, absolute 1e-4 near 0 (f32 sums in another order)."""
    np.testing.assert_allclose(q, expected, rtol=1e-5, atol=1e-4)


def task_of(agent):
    env = agent.config["env"]
    return env["objects"], env["locations"], env["encoding"]


@pytest.mark.parametrize("label", [a[0] for a in AGENTS])
def test_the_observation_graph_gives_the_agents_q_values_and_greedy_actions(agents, label, tmp_path):
    run, agent = agents[label]
    n, m, encoding = task_of(agent)
    states, obs = reachable(n, m, OBSERVATION[encoding])
    assert obs.shape == (STATES, agent.sizes[0])
    info = agent.export_onnx(tmp_path / "plain.onnx")
    assert info["opset"] == 13 and info["bytes"] == (tmp_path / "plain.onnx").stat().st_size
    assert [p["name"] for p in info["inputs"]] == ["observation"]
    assert [p["name"] for p in info["outputs"]] == ["q_values", "action"]
    checked(tmp_path / "plain.onnx")
    q, action = session(tmp_path / "plain.onnx").run(None, {"observation": obs})
    expected = agent.q_values(states)  # the agent encodes the state vector itself
    assert_q_close(q, expected)
    assert action.dtype == np.int64 and action.shape == (STATES,)
    np.testing.assert_array_equal(action, agent.act(states, mask=False) + 1)

    # With the mask input: the agent's own mask, every action allowed, none allowed.
    agent.export_onnx(tmp_path / "masked.onnx", mask=True)
    checked(tmp_path / "masked.onnx")
    masked = session(tmp_path / "masked.onnx")
    own = agent.action_mask(states).astype(np.float32)
    q2, a2 = masked.run(None, {"observation": obs, "mask": own})
    np.testing.assert_array_equal(q2, q)
    np.testing.assert_array_equal(a2, agent.act(states, mask=True) + 1)
    for fill in (1.0, 0.0):  # none allowed: every action, as greedy_index
        _, a3 = masked.run(None, {"observation": obs, "mask": np.full_like(own, fill)})
        np.testing.assert_array_equal(a3, action)


@pytest.mark.parametrize("label", [a[0] for a in AGENTS])
def test_the_state_vector_graph_encodes_inside_as_the_rust_encoding(agents, label, tmp_path):
    run, agent = agents[label]
    n, m, encoding = task_of(agent)
    states, obs = reachable(n, m, OBSERVATION[encoding], seed=1)
    agent.export_onnx(tmp_path / "plain.onnx")
    info = agent.export_onnx(tmp_path / "state.onnx", state_vector=True)
    assert [(p["name"], p["shape"]) for p in info["inputs"]] == [("state", ["batch", 2 + 2 * n])]
    checked(tmp_path / "state.onnx")
    q_obs, _ = session(tmp_path / "plain.onnx").run(None, {"observation": obs})
    q, action = session(tmp_path / "state.onnx").run(None, {"state": states})
    # The in-graph encoding is exact: the same critic input, so the same Q-values, bit for bit.
    np.testing.assert_array_equal(q, q_obs)
    assert_q_close(q, agent.q_values(states))
    # Without a mask input, the agent's own mask from the state (and the wait if it keeps it).
    np.testing.assert_array_equal(action, agent.act(states) + 1)

    # The graph for MATLAB: q_values only, from built-in-layer operators only.
    agent.export_onnx(tmp_path / "critic.onnx", state_vector=True, q_only=True)
    model = checked(tmp_path / "critic.onnx")
    assert {node.op_type for node in model.graph.node} <= MATLAB_BUILT_IN
    sess = session(tmp_path / "critic.onnx")
    assert [o.name for o in sess.get_outputs()] == ["q_values"]
    (q_only,) = sess.run(None, {"state": states})
    np.testing.assert_array_equal(q_only, q)

    # With a mask input it decides instead of the agent's own.
    agent.export_onnx(tmp_path / "state-masked.onnx", state_vector=True, mask=True)
    checked(tmp_path / "state-masked.onnx")
    ones = np.ones((STATES, agent.num_actions), dtype=np.float32)
    _, a2 = session(tmp_path / "state-masked.onnx").run(None, {"state": states, "mask": ones})
    np.testing.assert_array_equal(a2, agent.act(states, mask=False) + 1)


def test_the_weights_are_the_checkpoints_bit_for_bit(agents, tmp_path):
    from safetensors.numpy import load_file

    run, agent = agents["relational"]
    agent.export_onnx(tmp_path / "a.onnx")
    model = checked(tmp_path / "a.onnx")
    weights = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer if t.name.startswith("layers.")}
    stored = load_file(str(run / "agent" / "agent.safetensors"))
    assert sorted(weights) == sorted(stored)
    for name, value in stored.items():
        assert weights[name].dtype == np.float32 and weights[name].shape == value.shape
        np.testing.assert_array_equal(weights[name].view(np.uint32), value.view(np.uint32))
    assert model.opset_import[0].version == 13 and model.ir_version == 7
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["pickplace.env"] == "relational" and meta["pickplace.objects"] == "3"


def test_python_and_the_cli_write_the_same_bytes(agents, tmp_path, pickplace_bin):
    run, agent = agents["one-hot"]
    for flags, kwargs in [([], {}), (["--state-vector", "--q-only"], dict(state_vector=True, q_only=True))]:
        subprocess.run(
            [str(pickplace_bin), "export", str(run), "--onnx", str(tmp_path / "cli.onnx"), *flags],
            check=True,
            capture_output=True,
            timeout=60,
        )
        agent.export_onnx(tmp_path / "py.onnx", **kwargs)
        assert (tmp_path / "cli.onnx").read_bytes() == (tmp_path / "py.onnx").read_bytes()


def test_a_bit_flip_agent_is_exported_and_its_state_vector_graph_refused(tmp_path):
    train("bit-flip-dqn", episodes=5, holdout=0, out=tmp_path / "run")
    agent = load_agent(tmp_path / "run")
    bits = agent.config["env"]["bits"]
    agent.export_onnx(tmp_path / "b.onnx", mask=True)
    checked(tmp_path / "b.onnx")
    rng = np.random.default_rng(3)
    obs = rng.integers(0, 2, size=(STATES, 2 * bits)).astype(np.float32)
    mask = rng.integers(0, 2, size=(STATES, bits)).astype(np.float32)
    q, action = session(tmp_path / "b.onnx").run(None, {"observation": obs, "mask": mask})
    assert_q_close(q, agent.q_values(obs))
    # Row by row, the first largest Q-value among the masked-in columns (all when none is).
    ref = agent.q_values(obs)
    open_ = np.where(mask.any(axis=1, keepdims=True), mask > 0.5, True)
    np.testing.assert_array_equal(action, np.argmax(np.where(open_, ref, -np.inf), axis=1) + 1)
    with pytest.raises(ValueError, match="bit-flip agent: the bit-flip task has no lesson state vector"):
        agent.export_onnx(tmp_path / "s.onnx", state_vector=True)
    assert not (tmp_path / "s.onnx").exists()


def test_bad_arguments_raise_naming_them(agents, tmp_path):
    _, agent = agents["raw"]
    with pytest.raises(FileNotFoundError, match="the folder .*missing does not exist"):
        agent.export_onnx(tmp_path / "missing" / "a.onnx")
    with pytest.raises(IsADirectoryError, match="a folder, expected a file"):
        agent.export_onnx(tmp_path)
    with pytest.raises(ValueError, match="a mask input with only the q_values output"):
        agent.export_onnx(tmp_path / "a.onnx", mask=True, q_only=True)
    assert not (tmp_path / "a.onnx").exists()


def numpy_forward(tensors: dict, x: np.ndarray) -> np.ndarray:
    layers = len(tensors) // 2
    h = x.astype(np.float32)
    for layer in range(layers):
        h = h @ tensors[f"layers.{layer}.weight"].T + tensors[f"layers.{layer}.bias"]
        if layer < layers - 1:
            h = np.maximum(h, 0)
    return h


def test_a_time_aware_agent_reads_the_steps_taken(tmp_path, pickplace_bin):
    """``load_agent`` refuses time-aware agents; the CLI exports them. Their observation ends
    with max(T - t, 0) / T, computed in float32 as the Rust view does; the state-vector graph
    computes it from ``steps_taken`` = t."""
    from safetensors.numpy import load_file

    limit = 20
    (tmp_path / "t.toml").write_text(
        'name = "t"\n[env]\nobjects = 2\nlocations = 6\nencoding = "relational"\n'
        "[agent]\nhidden = [32]\ntime_aware = true\nmask_invalid_actions = true\n"
        f"[training]\nmax_episodes = 20\nmax_steps_per_episode = {limit}\n"
    )
    bin_ = str(pickplace_bin)
    run = tmp_path / "run"
    subprocess.run([bin_, "train", "--config", str(tmp_path / "t.toml"), "--out", str(run), "--holdout", "0"],
                   check=True, capture_output=True, timeout=120)
    for name, flags in [("obs.onnx", []), ("state.onnx", ["--state-vector", "--q-only"])]:
        subprocess.run([bin_, "export", str(run), "--onnx", str(tmp_path / name), *flags],
                       check=True, capture_output=True, timeout=60)
        checked(tmp_path / name)
    states, obs = reachable(2, 6, "relational", count=2000, seed=2)
    t = np.arange(len(states), dtype=np.float32).reshape(-1, 1) % (limit + 5)  # past T too
    feature = np.maximum(np.float32(limit) - t, 0).astype(np.float32) / np.float32(limit)
    x = np.concatenate([obs, feature], axis=1)
    q_obs, _ = session(tmp_path / "obs.onnx").run(None, {"observation": x})
    (q_state,) = session(tmp_path / "state.onnx").run(None, {"state": states, "steps_taken": t})
    np.testing.assert_array_equal(q_state, q_obs)
    assert_q_close(q_obs, numpy_forward(load_file(str(run / "agent" / "agent.safetensors")), x))
