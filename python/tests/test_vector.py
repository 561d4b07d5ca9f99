"""python › tests: the native vector env against Gymnasium's SyncVectorEnv over single
environments — observations, rewards, flags and infos equal at every step, across
next-step autoreset boundaries (terminations and truncations)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from pickplace_rl import PickPlaceEnv, PickPlaceVectorEnv


def heuristic_action(state, n):
    """A greedy carrier (as a person would play): hold an object -> go to its target and place
    it; empty -> go to a misplaced object and pick it. Blocked targets make it wander, which the
    random actions mixed in resolve."""
    arm, held = state[0], state[1]
    objects, targets = state[2 : 2 + n], state[2 + n : 2 + 2 * n]
    if held:
        target = targets[held - 1]
        return 1 if arm == target else target + 1
    for i in range(n):
        if objects[i] != targets[i]:
            return 0 if arm == objects[i] else objects[i] + 1
    return 0


def assert_same(a, b):
    assert set(a) == set(b)
    for key in a:
        assert a[key].dtype == b[key].dtype, key
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize("observation", ["state", "one-hot", "relational"])
@pytest.mark.parametrize("task,max_steps", [((1, 3), 6), ((2, 6), 10)])
def test_vector_env_equals_n_single_envs(observation, task, max_steps):
    n, m = task
    num_envs = 16
    kwargs = dict(objects=n, locations=m, max_steps=max_steps, observation=observation)
    vec = PickPlaceVectorEnv(num_envs, **kwargs)
    ref = SyncVectorEnv([lambda: PickPlaceEnv(**kwargs) for _ in range(num_envs)])
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert ref.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert vec.single_observation_space == ref.single_observation_space
    assert vec.observation_space == ref.observation_space
    assert vec.action_space == ref.action_space
    obs, info = vec.reset(seed=100)
    obs_r, info_r = ref.reset(seed=100)
    np.testing.assert_array_equal(obs, obs_r)
    assert obs.dtype == obs_r.dtype
    assert_same(info, info_r)
    rng = np.random.default_rng(7)
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(300):
        # Mostly the greedy carrier, so episodes often terminate; some random actions.
        greedy = np.array([heuristic_action(s, n) for s in vec.states])
        random = rng.integers(m + 2, size=num_envs)
        actions = np.where(rng.random(num_envs) < 0.8, greedy, random)
        out = vec.step(actions)
        out_r = ref.step(actions)
        for x, y in zip(out[:4], out_r[:4]):
            np.testing.assert_array_equal(x, y)
            assert x.dtype == y.dtype
        assert_same(out[4], out_r[4])
        info = out[4]
        ends["terminated"] += int(out[2].sum())
        ends["truncated"] += int(out[3].sum())
    # Both kinds of episode end (and so both autoreset paths) were exercised.
    assert ends["terminated"] > 10 and ends["truncated"] > 10, ends


def test_reset_with_a_seed_list_and_a_reset_mask():
    kwargs = dict(objects=2, locations=6)
    vec = PickPlaceVectorEnv(4, **kwargs)
    ref = SyncVectorEnv([lambda: PickPlaceEnv(**kwargs) for _ in range(4)])
    seeds = [5, None, 6, 7]
    obs, _ = vec.reset(seed=[5, 9, 6, 7])
    ref.reset(seed=[5, 9, 6, 7])
    vec.step(np.zeros(4, dtype=np.int64))
    ref.step(np.zeros(4, dtype=np.int64))
    mask = np.array([True, False, True, False])
    obs, info = vec.reset(seed=seeds, options={"reset_mask": mask})
    obs_r, info_r = ref.reset(seed=seeds, options={"reset_mask": mask.copy()})
    np.testing.assert_array_equal(obs, obs_r)
    assert_same(info, info_r)
    single = PickPlaceEnv(**kwargs)
    assert obs[0].tolist() == single.reset(seed=5)[0].tolist()


def test_make_vec_and_unseeded_resets():
    env = gym.make_vec(
        "pickplace_rl/PickPlace-v0", num_envs=3, vectorization_mode="vector_entry_point",
        objects=2, locations=6,
    )
    assert isinstance(env.unwrapped, PickPlaceVectorEnv)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (3, 6)
    # Unseeded first reset: sub-environments seeded from entropy, distinct from each other
    # (a coincidence of all three 10-start sequences has probability about 2520^-20).
    vec = PickPlaceVectorEnv(3)
    starts = [vec.reset()[0].copy() for _ in range(10)]
    rows = [tuple(np.stack(starts)[:, i].ravel()) for i in range(3)]
    assert len(set(rows)) == 3


def test_copy_false_returns_the_buffers():
    vec = PickPlaceVectorEnv(2, copy=False)
    obs, _ = vec.reset(seed=0)
    before = obs.copy()
    obs2, *_ = vec.step(np.array([2, 3]))
    assert obs2 is obs  # the same buffer, overwritten in place
    assert not np.array_equal(obs, before)
    vec = PickPlaceVectorEnv(2)
    obs, _ = vec.reset(seed=0)
    obs2, *_ = vec.step(np.array([2, 3]))
    assert obs2 is not obs and np.array_equal(obs, before)


def test_states_property_matches_observations():
    vec = PickPlaceVectorEnv(5)
    obs, _ = vec.reset(seed=3)
    np.testing.assert_array_equal(vec.states, obs)
    assert "Arm at Location" in vec.render_ansi(4)
