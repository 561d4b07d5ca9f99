"""python › tests: the Python environment against the `pickplace env serve` protocol — same
seeds, same actions, the same trajectories (states, rewards bit for bit, flags)."""

from __future__ import annotations

import numpy as np

from conftest import serve
from pickplace_rl import PickPlaceEnv


def test_same_seed_same_trajectory_as_env_serve(pickplace_bin):
    rng = np.random.default_rng(2024)
    requests, expected = [], []
    env = PickPlaceEnv(objects=2, locations=6, max_steps=45)
    for episode, seed in enumerate([0, 1, 7, 123456789, 2**64 - 1]):
        # Seeded resets, and after the second episode one unseeded reset continuing it.
        for reset_seed in ([seed, None] if episode == 1 else [seed]):
            requests.append({"cmd": "reset"} if reset_seed is None else {"cmd": "reset", "seed": reset_seed})
            obs, _ = env.reset(seed=reset_seed)
            expected.append({"state": obs.tolist()})
            for _ in range(60):  # past the 45-step limit: truncation included
                a = int(rng.integers(8))
                requests.append({"cmd": "step", "action": a + 1})
                obs, reward, terminated, truncated, _ = env.step(a)
                expected.append(
                    {"state": obs.tolist(), "reward": reward, "terminated": terminated,
                     "truncated": truncated}
                )
                if terminated:
                    break
    answers = serve(pickplace_bin, requests, "--objects", "2", "--locations", "6", "--max-steps", "45")
    assert answers == expected
    assert any(e.get("truncated") for e in expected)


def test_planned_episode_terminates_like_env_serve(pickplace_bin):
    # A solved episode (the planner's actions) ends terminated at the same step in both.
    from pickplace_rl import plan

    env = PickPlaceEnv(objects=2, locations=6, reward="sparse")
    obs, _ = env.reset(seed=31)
    p = plan(obs.tolist(), reward="sparse")
    requests = [{"cmd": "reset", "seed": 31}] + [{"cmd": "step", "action": a} for a in p.actions]
    answers = serve(pickplace_bin, requests, "--objects", "2", "--locations", "6", "--reward", "sparse")
    steps = [env.step(a) for a in p.env_actions]
    assert [a["reward"] for a in answers[1:]] == [s[1] for s in steps] == list(p.rewards)
    assert answers[-1]["terminated"] and steps[-1][2]


NOISES = [
    ("grasp=0.1,slip=0.05,move=0.1,push=0.05", {"grasp": 0.1, "slip": 0.05, "move": 0.1, "push": 0.05}),
    ("push=0.3,sensor=0.2", {"push": 0.3, "sensor": 0.2}),
]


def test_noisy_trajectories_equal_env_serve_step_for_step(pickplace_bin):
    """Under noise the same seed draws the same outcomes and readings: observations, rewards,
    flags and (through ``true_state``) the true states equal the protocol's, step for step;
    the dict form of a noise model is its string."""
    for text, as_dict in NOISES:
        rng = np.random.default_rng(7)
        env = PickPlaceEnv(objects=2, locations=6, max_steps=30, noise=as_dict)
        assert env.noise == text
        requests, expected = [], []
        for seed in [0, 5, 99]:
            requests.append({"cmd": "reset", "seed": seed})
            obs, info = env.reset(seed=seed)
            expected.append({"state": obs.tolist()})
            requests.append({"cmd": "true_state"})
            expected.append({"true_state": env.true_state})
            if "sensor" in text:
                assert info["true_state"].tolist() == env.true_state
            for _ in range(35):
                a = int(rng.integers(8))
                requests.append({"cmd": "step", "action": a + 1})
                obs, reward, terminated, truncated, info = env.step(a)
                expected.append({"state": obs.tolist(), "reward": reward, "terminated": terminated,
                                 "truncated": truncated})
                requests.append({"cmd": "true_state"})
                expected.append({"true_state": env.true_state})
                if terminated or truncated:
                    break
        answers = serve(pickplace_bin, requests, "--objects", "2", "--locations", "6",
                        "--max-steps", "30", "--noise", text)
        assert answers == expected, text


def test_the_noise_model_answers_as_the_protocol_does(pickplace_bin):
    env = PickPlaceEnv(objects=2, locations=6, noise="push=0.3,sensor=0.2")
    env.reset(seed=4)
    state = [2, 0, 5, 2, 1, 6]
    outcomes = env.outcomes(0, state)
    readings = env.observations(state)
    answers = serve(pickplace_bin, [{"cmd": "outcomes", "action": 1, "state": state},
                                    {"cmd": "observations", "state": state}],
                    "--objects", "2", "--locations", "6", "--noise", "push=0.3,sensor=0.2")
    assert [(o["state"], o["probability"], o["reward"], o["terminated"]) for o in answers[0]["outcomes"]] \
        == [tuple(o) for o in outcomes]
    assert [(o["state"], o["probability"]) for o in answers[1]["observations"]] == [tuple(o) for o in readings]
    assert abs(sum(p for _, p, _, _ in outcomes) - 1) < 1e-12


def test_noise_arguments_are_checked():
    import pytest

    from pickplace_rl import PickPlaceGoalEnv, PickPlaceVectorEnv

    with pytest.raises(ValueError, match="unknown key"):
        PickPlaceEnv(noise="shove=0.1")
    with pytest.raises(ValueError, match="slip_at"):
        PickPlaceEnv(locations=6, noise={"slip_at": [0.8, 0, 0]})
    with pytest.raises(TypeError, match="noise must be None"):
        PickPlaceEnv(noise=0.3)
    with pytest.raises(TypeError, match="expected a probability"):
        PickPlaceEnv(noise={"push": "lots"})
    assert PickPlaceGoalEnv(noise={"grasp": 0.2}).noise == "grasp=0.2"
    vec = PickPlaceVectorEnv(4, noise="sensor=0.3")
    _, infos = vec.reset(seed=1)
    singles = [PickPlaceEnv(noise="sensor=0.3") for _ in range(4)]
    for i, e in enumerate(singles):
        obs, info = e.reset(seed=1 + i)
        assert infos["true_state"][i].tolist() == info["true_state"].tolist()
    assert PickPlaceEnv().noise == "none" and "true_state" not in PickPlaceEnv().reset(seed=0)[1]
