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
