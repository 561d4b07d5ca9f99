"""python › tests: PickPlaceEnv and PickPlaceGoalEnv as Gymnasium environments — the env
checker, spaces, seeding, termination vs truncation, the action mask, rendering, and rewards
against the pure-Python transcription of the lesson's code."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pickplace_rl
from lesson_reference import shaped_reward, sparse_reward
from pickplace_rl import PickPlaceEnv, PickPlaceGoalEnv


@pytest.mark.parametrize("observation", ["state", "one-hot", "one-hot-sorted", "relational"])
@pytest.mark.parametrize("render_mode", [None, "ansi", "rgb_array"])
def test_env_checker_passes(observation, render_mode):
    env = gym.make(
        "pickplace_rl/PickPlace-v0", objects=2, locations=6, observation=observation,
        render_mode=render_mode,
    )
    check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("observation", ["state", "one-hot"])
def test_goal_env_checker_passes(observation):
    env = gym.make("pickplace_rl/PickPlaceGoal-v0", objects=2, locations=6, observation=observation)
    check_env(env.unwrapped)


def test_make_gives_the_env_itself_so_no_wrapper_hides_its_methods():
    # SB3's check_env and HerReplayBuffer call compute_reward, MaskablePPO action_masks: an
    # order-enforcing or checker wrapper would hide them (SB3's checker failed on gym.make).
    goal = gym.make("pickplace_rl/PickPlaceGoal-v0")
    assert isinstance(goal, PickPlaceGoalEnv)
    goal.reset(seed=0)
    assert callable(goal.compute_reward)
    env = gym.make("pickplace_rl/PickPlace-v0")
    assert isinstance(env, PickPlaceEnv)
    env.reset(seed=0)
    assert env.action_masks().dtype == np.bool_
    check_env(env)
    with pytest.raises(RuntimeError, match="call reset"):
        gym.make("pickplace_rl/PickPlace-v0").step(0)


def test_make_passes_arguments_and_spaces_follow_the_task():
    env = gym.make("pickplace_rl/PickPlace-v0", objects=3, locations=7, max_steps=9)
    assert env.action_space == gym.spaces.Discrete(9)
    assert env.observation_space.shape == (8,) and env.observation_space.dtype == np.int64
    # (2, 6) one-hot: 6 arm + 3 arm state + 2 x 7 objects + 2 x 6 targets = 35 (README).
    assert PickPlaceEnv(observation="one-hot").observation_space.shape == (35,)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (8,) and obs.dtype == np.int64


def test_observation_is_the_lessons_state_vector():
    env = PickPlaceEnv()
    obs, _ = env.reset(seed=11)
    assert obs.tolist() == env.state
    assert 1 <= obs[0] <= 6 and obs[1] == 0
    # Picking object 1 under the arm: object 1's position becomes 0 (carried), arm_state 1.
    env.set_state([2, 0, 2, 3, 4, 5])
    obs, reward, *_ = env.step(0)  # index 0 = the lesson's action 1, pick
    assert obs.tolist() == [2, 1, 0, 3, 4, 5]
    # Valid pick of a misplaced object: 0 + 1, then -2 for each of the two misplaced: -3.
    assert reward == -3.0


def test_one_hot_observation_marks_one_slot_per_field():
    env = PickPlaceEnv(observation="one-hot")
    env.reset(seed=1)
    obs, _ = env.set_state([2, 1, 0, 3, 4, 5])
    assert obs.dtype == np.float32
    # Same layout as the Rust encoding test: arm 2 -> 1, arm state 1 -> 7, object 1 carried
    # -> 9, object 2 at 3 -> 19, target 1 = 4 -> 26, target 2 = 5 -> 33.
    assert np.flatnonzero(obs).tolist() == [1, 7, 9, 19, 26, 33]


def test_same_seed_same_start_and_unseeded_resets_continue_the_generator():
    env = PickPlaceEnv()
    first = env.reset(seed=42)[0]
    nexts = [env.reset()[0].tolist() for _ in range(5)]
    assert env.reset(seed=42)[0].tolist() == first.tolist()
    assert [env.reset()[0].tolist() for _ in range(5)] == nexts
    # Successive unseeded resets differ (these five are distinct, checked once; deterministic).
    assert len({tuple(s) for s in nexts}) == 5
    # Two fresh envs never seeded draw their generators from entropy: almost surely different
    # sequences of ten starts (a coincidence has probability about 2520^-10).
    a, b = PickPlaceEnv(), PickPlaceEnv()
    seq_a = [tuple(a.reset()[0]) for _ in range(10)]
    seq_b = [tuple(b.reset()[0]) for _ in range(10)]
    assert seq_a != seq_b


def test_truncated_at_max_steps_and_terminated_kept_apart():
    env = PickPlaceEnv(objects=1, locations=3, max_steps=3)
    obs, _ = env.reset(seed=0)
    stay = int(obs[0]) + 1  # move to the arm's own location: a no-op that never solves
    flags = [env.step(stay)[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    # Solving on the last allowed step is terminated, not truncated: (1,3) from [1,0,2,3]
    # the plan is move to 2, pick, move to 3, place (4 steps, the lesson's number).
    env = PickPlaceEnv(objects=1, locations=3, max_steps=4)
    env.reset(seed=0)
    env.set_state([1, 0, 2, 3])
    results = [env.step(a) for a in (3, 0, 4, 1)]
    assert [r[1] for r in results] == [-1.5, -1.0, -0.5, 2.0]
    assert results[-1][2:4] == (True, False)
    assert results[-1][4]["is_success"] is True
    assert not any(r[4]["is_success"] for r in results[:-1])


def test_action_mask_marks_exactly_the_actions_that_change_the_state():
    env = PickPlaceEnv(objects=2, locations=6)
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=3)
    for _ in range(400):
        mask = info["action_mask"]
        assert mask.dtype == np.int8 and mask.shape == (8,)
        assert np.array_equal(env.action_masks(), mask.astype(bool))
        before = env.state
        for a in range(8):
            probe = PickPlaceEnv(objects=2, locations=6)
            probe.set_state(before)
            changed = probe.step(a)[0].tolist() != before
            assert changed == bool(mask[a]), (before, a)
        obs, _, terminated, truncated, info = env.step(int(rng.integers(8)))
        if terminated or truncated:
            obs, info = env.reset()


@pytest.mark.parametrize("reward", ["shaped", "sparse"])
@pytest.mark.parametrize("task", [(1, 3), (2, 6), (3, 5)])
def test_step_rewards_equal_the_lessons_code_bit_for_bit(reward, task):
    n, m = task
    reference = shaped_reward if reward == "shaped" else sparse_reward
    env = PickPlaceEnv(objects=n, locations=m, reward=reward, max_steps=30)
    rng = np.random.default_rng(1)
    env.reset(seed=5)
    for _ in range(2000):
        before = env.state
        a = int(rng.integers(m + 2))
        obs, r, terminated, truncated, info = env.step(a)
        expected = reference(before, a + 1, obs.tolist(), n)
        assert r == expected and np.float64(r).tobytes() == np.float64(expected).tobytes()
        if terminated or truncated:
            env.reset()


def test_render_ansi_and_rgb_array():
    env = PickPlaceEnv(render_mode="ansi")
    env.reset(seed=1)
    env.set_state([2, 1, 0, 3, 2, 5])
    # The README's frame of this state.
    assert env.render() == (
        "arm     .    [A1] .    .    .    .\n"
        "objects .    .    o2   .    .    .\n"
        "targets .    x1   .    .    x2   .\n"
        "        L1   L2   L3   L4   L5   L6\n"
        "Arm at Location 2 | Status: Carrying Object 1 | On target: 0/2\n"
    )
    env = PickPlaceEnv(render_mode="rgb_array")
    env.reset(seed=1)
    start = env.render()
    assert start.dtype == np.uint8 and start.ndim == 3 and start.shape[2] == 3
    assert start.shape[0] == 400 and start.shape[1] >= 800  # the frame size of report::frame
    env.step(env.state[0] % 6 + 2)  # move the arm elsewhere
    moved = env.render()
    assert moved.shape == start.shape and not np.array_equal(moved, start)
    assert PickPlaceEnv().render() is None


def test_set_state_leaves_the_generator_and_restarts_the_step_count():
    a, b = PickPlaceEnv(max_steps=2), PickPlaceEnv(max_steps=2)
    a.reset(seed=4)
    b.reset(seed=4)
    b.step(2)
    b.set_state([1, 0, 2, 3, 4, 5])
    assert b.step(2)[3] is False  # one step after set_state: not truncated yet
    assert b.step(2)[3] is True
    assert a.reset()[0].tolist() == b.reset()[0].tolist()


def test_goal_observation_splits_the_state():
    env = PickPlaceGoalEnv(objects=2, locations=6)
    obs, info = env.reset(seed=9)
    s = env.state
    assert obs["observation"].tolist() == s[:4]
    assert obs["achieved_goal"].tolist() == s[2:4]
    assert obs["desired_goal"].tolist() == s[4:]
    assert info["action"] == -1 and info["previous_state"].tolist() == s
    obs2, _, _, _, info2 = env.step(2)
    assert info2["previous_state"].tolist() == s and info2["action"] == 2


def test_version_and_registry():
    assert pickplace_rl.__version__ == "0.2.0"
    assert "pickplace_rl/PickPlace-v0" in gym.registry
    assert "pickplace_rl/PickPlaceGoal-v0" in gym.registry
