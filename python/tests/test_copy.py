"""python › tests: environments pickle and copy as Python objects do — independent copies that
continue the episode in progress exactly (states, step count, generator position), for every
env class, with and without noise."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

from pickplace_rl import PickPlaceEnv, PickPlaceGoalEnv, PickPlaceVectorEnv


def same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b


@pytest.mark.parametrize("cls", [PickPlaceEnv, PickPlaceGoalEnv])
@pytest.mark.parametrize("noise", [None, "grasp=0.1,push=0.2,sensor=0.1"])
def test_copies_continue_the_episode_and_are_independent(cls, noise):
    env = cls(objects=2, locations=6, max_steps=30, noise=noise)
    env.reset(seed=11)
    for a in (3, 4, 0):
        env.step(a)
    copies = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env), copy.copy(env)]
    rng = np.random.default_rng(0)
    for _ in range(40):  # past the step limit and through resets (the generator's position)
        a = int(rng.integers(8))
        ours = env.step(a)
        for c in copies:
            assert same(ours, c.step(a))
        if ours[2] or ours[3]:
            ours = env.reset()
            for c in copies:
                assert same(ours, c.reset())
    # Stepping a copy never moves the original (copy.copy included).
    shallow = copy.copy(env)
    before = env.true_state
    for _ in range(5):
        shallow.step(3)
    assert env.true_state == before


def test_vector_env_copies_continue_every_sub_environment():
    env = PickPlaceVectorEnv(8, max_steps=20, noise="push=0.3")
    env.reset(seed=3)
    env.step(np.full(8, 2))
    copies = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env), copy.copy(env)]
    rng = np.random.default_rng(1)
    for _ in range(50):  # autoresets included
        actions = rng.integers(0, 8, size=8)
        ours = env.step(actions)
        for c in copies:
            assert same(ours, c.step(actions))
    assert copies[2]._busy is not env._busy


def test_a_bad_pickled_state_is_refused():
    env = PickPlaceEnv()
    env.reset(seed=0)
    core = env._core
    with pytest.raises(ValueError, match="not the state of a pickled pickplace_rl environment"):
        core.__setstate__("{}")
    cls, args, state = core.__reduce__()
    broken = state.replace('"view":[', '"view":[9,9,')
    with pytest.raises(ValueError):
        cls(*args).__setstate__(broken)
