"""python › tests: the optimal planner from Python reproduces the lesson's reference numbers
and its plans replay in the environment with the same rewards."""

from __future__ import annotations

import pytest

from pickplace_rl import PickPlaceEnv, plan


def test_reference_numbers_on_two_objects():
    # The swap start (target 1 = object 2's start, target 2 = object 1's): 12 steps, return
    # -26.51 (README, `pickplace plan --state 1,0,2,3,3,2 --json`), the same plan both ways.
    swap = plan([1, 0, 2, 3, 3, 2], objects=2, locations=6)
    assert swap.steps == 12
    assert swap.actions == (4, 1, 3, 2, 5, 1, 4, 2, 3, 1, 5, 2)
    assert swap.total_return == -26.509999999999998
    best = plan([1, 0, 2, 3, 3, 2], objective="return")
    assert best.total_return == -26.509999999999998 and best.steps == 12
    # A non-swap start: 8 steps (two objects, each move-pick-move-place), return -12.0.
    other = plan([1, 0, 2, 3, 4, 5])
    assert other.steps == 8 and other.total_return == -12.0
    assert other.states[0] == (1, 0, 2, 3, 4, 5)
    assert other.states[-1][2:4] == other.states[-1][4:6]


def test_one_object_plans_take_four_steps_from_every_start():
    # The lesson's (1,3): 4 steps and return -1.0 (-1.5, -1, -0.5, +2) from each of the 12
    # starts; the planner's start states come from 300 seeded resets.
    env = PickPlaceEnv(objects=1, locations=3)
    for seed in range(300):
        start = env.reset(seed=seed)[0].tolist()
        p = plan(start, objects=1, locations=3)
        assert p.steps == 4 and p.total_return == -1.0 and p.rewards == (-1.5, -1.0, -0.5, 2.0)


@pytest.mark.parametrize("reward", ["shaped", "sparse"])
def test_plans_replay_in_the_env(reward):
    env = PickPlaceEnv(objects=3, locations=6, reward=reward, max_steps=100)
    for seed in range(20):
        start = env.reset(seed=seed)[0].tolist()
        p = plan(start, objects=3, locations=6, reward=reward)
        replay = [env.step(a) for a in p.env_actions]
        assert tuple(r[1] for r in replay) == p.rewards
        assert [tuple(r[0].tolist()) for r in replay] == list(p.states[1:])
        assert replay[-1][2] and not any(r[2] for r in replay[:-1])


def test_solved_start_has_the_empty_plan():
    p = plan([1, 0, 2, 3, 2, 3])
    assert p.steps == 0 and p.total_return == 0.0 and p.states == ((1, 0, 2, 3, 2, 3),)
