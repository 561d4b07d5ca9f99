"""python › tests: a trained agent from Python — it solves held-out starts through ``act`` in
``PickPlaceEnv`` exactly as the Rust held-out evaluation measured it, its actions are the CLI's
(Gymnasium index = lesson action − 1), its ``agent.safetensors`` loads with the ``safetensors``
package and a numpy forward pass equals ``q_values``."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

import pickplace_rl
from pickplace_rl import PickPlaceEnv, load_agent, train

HOLDOUT_SEED_BASE = 10**9  # eval::HOLDOUT_SEED_BASE: held-out start i is reset seed 10^9 + i


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """fast-1obj (seed 0), trained from Python with 1,000 held-out starts."""
    root = tmp_path_factory.mktemp("agent") / "run"
    train("fast-1obj", seed=0, out=root)
    return root


def rollout(agent, env, seed, max_steps=20):
    """The greedy episode of ``agent`` from reset seed ``seed``: (actions, return, success)."""
    obs, info = env.reset(seed=seed)
    actions, total = [], 0.0
    for _ in range(max_steps):
        a = agent.act(obs)
        actions.append(a)
        obs, reward, terminated, truncated, info = env.step(a)
        total += reward
        if terminated or truncated:
            break
    return actions, total, info["is_success"]


@pytest.mark.parametrize("observation", ["state", "one-hot"])
def test_the_agent_solves_held_out_starts_as_rust_measured(run, observation):
    """Through ``act`` in ``PickPlaceEnv``, on the held-out starts the run's summary.json
    evaluated (reset seeds 10^9 + i, the training step limit), the same success rate, mean
    return and mean steps as the Rust evaluation (same starts, same greedy actions)."""
    agent = load_agent(run)
    holdout = json.loads((run / "summary.json").read_text())["holdout"]
    env = PickPlaceEnv(objects=1, locations=3, max_steps=holdout["max_steps"], observation=observation)
    n = holdout["episodes"]
    results = [rollout(agent, env, HOLDOUT_SEED_BASE + i, holdout["max_steps"]) for i in range(n)]
    successes = sum(s for _, _, s in results)
    assert successes == n  # trained fast-1obj solves every held-out start
    assert successes / n == holdout["success_rate"]
    assert np.mean([r for _, r, _ in results]) == pytest.approx(holdout["mean_return"], abs=1e-12)
    assert np.mean([len(a) for a, _, _ in results]) == pytest.approx(holdout["mean_steps"], abs=1e-12)


def test_act_returns_the_gymnasium_index_of_the_clis_action(run, pickplace_bin):
    """``pickplace sim --agent`` prints the lesson's action numbers; ``act`` returns them
    minus one, step for step."""
    out = subprocess.run(
        [str(pickplace_bin), "sim", "--agent", str(run), "--seed", "40", "--episodes", "5"],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout
    episodes = [
        [int(a) for a in re.findall(r"^step \d+: action (\d+)", chunk, re.M)]
        for chunk in out.split("== Episode ")[1:]
    ]
    assert len(episodes) == 5 and all(episodes)
    agent = load_agent(run)
    env = PickPlaceEnv(objects=1, locations=3, max_steps=20)
    for i, lesson_actions in enumerate(episodes):
        actions, _, _ = rollout(agent, env, 40 + i)
        assert [a + 1 for a in actions] == lesson_actions


def numpy_forward(tensors: dict, x: np.ndarray) -> np.ndarray:
    """The critic as written in the checkpoint: ReLU hidden layers, a linear output,
    ``layers.{l}.weight`` of shape [out, in] as PyTorch's ``nn.Linear``."""
    layers = len(tensors) // 2
    h = x.astype(np.float32)
    for layer in range(layers):
        h = h @ tensors[f"layers.{layer}.weight"].T + tensors[f"layers.{layer}.bias"]
        if layer < layers - 1:
            h = np.maximum(h, 0)
    return h


@pytest.mark.parametrize("folder", ["agent", "agent-final"])
def test_safetensors_load_into_numpy_and_a_numpy_forward_pass_equals_q_values(run, folder):
    from safetensors.numpy import load_file

    agent = load_agent(run / folder)
    tensors = load_file(str(run / folder / "agent.safetensors"))
    sizes = agent.sizes
    assert sizes == [12, 64, 64, 5]  # fast-1obj: one-hot (1,3) input, 64-64, M + 2 actions
    assert sorted(tensors) == sorted(f"layers.{l}.{p}" for l in range(3) for p in ("weight", "bias"))
    for layer in range(len(sizes) - 1):
        assert tensors[f"layers.{layer}.weight"].shape == (sizes[layer + 1], sizes[layer])
        assert tensors[f"layers.{layer}.bias"].shape == (sizes[layer + 1],)
        assert tensors[f"layers.{layer}.weight"].dtype == np.float32
    # Every start of (1,3), as one-hot rows (the network's input) and as state vectors.
    onehot_env = PickPlaceEnv(objects=1, locations=3, observation="one-hot")
    state_env = PickPlaceEnv(objects=1, locations=3)
    xs, states = [], []
    for seed in range(50):
        xs.append(onehot_env.reset(seed=seed)[0])
        states.append(state_env.reset(seed=seed)[0])
    xs, states = np.array(xs), np.array(states)
    q = agent.q_values(xs)
    assert q.dtype == np.float32 and q.shape == (50, 5)
    np.testing.assert_allclose(q, numpy_forward(tensors, xs), rtol=1e-5, atol=1e-6)
    # The state vector is encoded by the agent itself: the same Q-values exactly.
    np.testing.assert_array_equal(agent.q_values(states), q)
    np.testing.assert_array_equal(agent.q_values(states[7]), q[7])


def test_act_masks_as_the_agents_config_says(run):
    agent = load_agent(run)
    assert agent.mask_invalid_actions is True  # fast-1obj masks
    assert agent.config["agent"]["mask_invalid_actions"] is True
    env = PickPlaceEnv(objects=1, locations=3)
    obs_rows, masks = [], []
    for seed in range(200):
        obs, info = env.reset(seed=seed)
        obs_rows.append(obs)
        masks.append(info["action_mask"].astype(bool))
    obs_rows, masks = np.array(obs_rows), np.array(masks)
    q = agent.q_values(obs_rows)
    np.testing.assert_array_equal(agent.action_mask(obs_rows), masks)
    masked = np.where(masks, q, -np.inf).argmax(axis=1)  # first best on ties, as MATLAB's max
    np.testing.assert_array_equal(agent.act(obs_rows), masked)
    np.testing.assert_array_equal(agent.act(obs_rows, mask=False), q.argmax(axis=1))
    assert [agent.act(o) for o in obs_rows] == list(masked)
    assert isinstance(agent.act(obs_rows[0]), int)
    # Some start where masking changes the choice, so the two are told apart.
    assert (masked != q.argmax(axis=1)).any()


def test_agents_of_every_folder_load(run):
    summary = json.loads((run / "summary.json").read_text())
    best = load_agent(run)
    assert best.episode == summary["agent"]["episode"]
    assert load_agent(run / "agent").episode == best.episode
    assert load_agent(run / "agent" / "agent.safetensors").episode == best.episode
    assert load_agent(run / "agent-final").episode == summary["episodes"]
    assert best.config["name"] == "fast-1obj" and best.num_actions == 5
    assert "(1,3) one-hot" in repr(best)


def test_a_bit_flip_agent_acts_on_bits_and_goal(tmp_path):
    config = pickplace_rl.resolve_config("bit-flip-her", episodes=5)
    config["env"]["bits"] = 4
    config["training"]["max_steps_per_episode"] = 4
    train(config=config, out=tmp_path / "run", holdout=0)
    agent = load_agent(tmp_path / "run")
    obs = np.array([1, 0, 0, 1, 0, 0, 1, 1], dtype=np.float32)  # bits 1001, goal 0011
    assert agent.q_values(obs).shape == (4,)
    assert 0 <= agent.act(obs) < 4
    with pytest.raises(ValueError, match=r"observation 0\[2\] = 0.5 is not a bit"):
        agent.act([1, 0, 0.5, 1, 0, 0, 1, 1])
    with pytest.raises(ValueError, match="has 3 values, expected 8"):
        agent.act([1, 0, 1])


def test_bad_checkpoints_and_observations_raise_value_error(run, tmp_path):
    with pytest.raises(ValueError, match="cannot read .*nowhere.*No such file"):
        load_agent(tmp_path / "nowhere")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "agent.safetensors").write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}garbage")
    with pytest.raises(ValueError, match="broken/agent.safetensors"):
        load_agent(broken)
    data = bytearray((run / "agent" / "agent.safetensors").read_bytes())
    data[-1] ^= 1  # one bit of the last weight
    tampered = tmp_path / "tampered"
    tampered.mkdir()
    (tampered / "agent.safetensors").write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checksum .* does not match"):
        load_agent(tampered)

    agent = load_agent(run)
    cases = [
        ([1, 0, 2], "observation 0 has 3 values, expected 4 \\(the state vector\\) or 12"),
        ([4, 0, 2, 1], "observation 0: .*4"),  # arm at location 4 of 3
        ([1, 0, 2.5, 1], r"observation 0\[2\] = 2.5 is not an integer"),
        ([1.0] * 12, "observation 0 is not a one-hot encoding"),
        (np.zeros((2, 2, 4)), "obs has shape \\(2, 2, 4\\)"),
    ]
    for obs, message in cases:
        with pytest.raises(ValueError, match=message):
            agent.act(obs)
    # In a batch, the row at fault is named.
    with pytest.raises(ValueError, match="observation 1: "):
        agent.q_values([[1, 0, 2, 1], [4, 0, 2, 1]])


@pytest.mark.parametrize("encoding", ["one-hot-sorted", "relational"])
def test_sorted_and_relational_agents_read_every_observation_alike(tmp_path, encoding):
    """An agent trained on ``one-hot-sorted`` or ``relational`` inputs (fast-2obj's own) encodes
    what it is given itself: a state vector, the plain one-hot row, the row of its own encoding
    (``PickPlaceEnv(observation=encoding)``) and the state with its two objects numbered the
    other way all give the same Q-values; a relational row whose relation bits contradict its
    positions is refused."""
    train(
        "fast-2obj",
        seed=0,
        out=tmp_path / "run",
        overrides={"env.encoding": encoding, "training.max_episodes": 20},
    )
    agent = load_agent(tmp_path / "run")
    assert agent.config["env"]["encoding"] == encoding
    envs = {o: PickPlaceEnv(objects=2, locations=6, observation=o) for o in ["state", "one-hot", encoding]}
    rows = {o: np.array([e.reset(seed=s)[0] for s in range(40)]) for o, e in envs.items()}
    assert rows[encoding].shape == (40, 35 + (8 if encoding == "relational" else 0))
    assert all(envs[encoding].observation_space.contains(r) for r in rows[encoding])
    q = agent.q_values(rows["state"])
    for o in ("one-hot", encoding):
        np.testing.assert_array_equal(agent.q_values(rows[o]), q)
    # [arm_pos, arm_state, pos1, pos2, target1, target2] with objects 1 and 2 swapped; an
    # arm holding object k then holds object 3 - k.
    swapped = rows["state"][:, [0, 1, 3, 2, 5, 4]].copy()
    held = swapped[:, 1] > 0
    swapped[held, 1] = 3 - swapped[held, 1]
    np.testing.assert_array_equal(agent.q_values(swapped), q)
    if encoding == "relational":
        bad = rows[encoding][0].copy()
        bad[-1] = 1.0 - bad[-1]
        with pytest.raises(ValueError, match="not a relational encoding"):
            agent.q_values(bad)


def test_an_entity_agent_loads_acts_and_names_its_critic(tmp_path):
    """The object-centric critic from Python: ``fast-1obj`` with ``agent.critic = "entity"``
    trains, ``load_agent`` reads its format-3 checkpoint (``critic`` says "entity"), and its
    greedy actions solve every one of 200 held-out (1,3) starts in the optimal 4 steps, as
    the MLP agent does."""
    run = tmp_path / "entity"
    train(
        "fast-1obj",
        seed=0,
        out=run,
        overrides={"env.encoding": "entity", "agent.critic": "entity"},
    )
    agent = load_agent(run)
    assert agent.critic == "entity"
    assert agent.sizes[0] == 3 * 12 and agent.sizes[-1] == 5
    env = PickPlaceEnv(objects=1, locations=3, max_steps=20)
    results = [rollout(agent, env, HOLDOUT_SEED_BASE + i) for i in range(200)]
    assert all(s for _, _, s in results)
    assert all(len(a) == 4 for a, _, _ in results)
    assert load_agent(run.parent / "entity").critic == "entity"
