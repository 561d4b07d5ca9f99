"""python › tests: the goal env's batched compute_reward — equal to the step rewards on the
step's own goals, and on relabelled goals equal to single steps of the relabelled transition
(and to the lesson's code where a relabelled goal names a carried object)."""

from __future__ import annotations

import numpy as np
import pytest

from lesson_reference import shaped_reward, sparse_reward
from pickplace_rl import PickPlaceGoalEnv


def rollout(env, seed, steps, rng):
    """Transitions (obs, action, reward, next_obs, info) of random-ish play: mostly valid
    actions from the mask, so objects get carried and moved."""
    out = []
    obs, info = env.reset(seed=seed)
    for _ in range(steps):
        valid = np.flatnonzero(info["action_mask"])
        a = int(rng.choice(valid)) if rng.random() < 0.9 else int(rng.integers(env.action_space.n))
        nxt, r, terminated, truncated, info = env.step(a)
        out.append((obs, a, r, nxt, info))
        obs = nxt
        if terminated or truncated:
            obs, info = env.reset()
    return out


@pytest.mark.parametrize("reward", ["shaped", "sparse"])
@pytest.mark.parametrize("observation", ["state", "one-hot"])
@pytest.mark.parametrize("task", [(1, 3), (2, 6), (3, 6)])
def test_batch_equals_step_rewards_and_relabelled_single_steps(reward, observation, task):
    n, m = task
    env = PickPlaceGoalEnv(objects=n, locations=m, reward=reward, observation=observation, max_steps=20)
    plain = PickPlaceGoalEnv(objects=n, locations=m, reward=reward, max_steps=10**6)
    reference = shaped_reward if reward == "shaped" else sparse_reward
    rng = np.random.default_rng(n * 100 + m)
    steps = rollout(env, seed=3, steps=600, rng=rng)
    achieved = np.stack([s[3]["achieved_goal"] for s in steps])
    desired = np.stack([s[3]["desired_goal"] for s in steps])
    infos = np.array([s[4] for s in steps], dtype=object)  # as SB3's HerReplayBuffer passes them
    rewards = np.array([s[2] for s in steps])
    batch = env.compute_reward(achieved, desired, infos)
    assert batch.shape == (len(steps),) and batch.dtype == np.float64
    assert batch.tobytes() == rewards.tobytes()  # bit for bit
    # One at a time, as SB3's env checker also calls it.
    for i in range(0, len(steps), 50):
        assert env.compute_reward(achieved[i], desired[i], infos[i]) == rewards[i]

    # Relabel every transition with a goal achieved at a random later step of the rollout
    # (HER's "future"), carried objects (position 0) included.
    future = np.array([rng.integers(i, len(steps)) for i in range(len(steps))])
    goals = achieved[future]
    relabelled = env.compute_reward(achieved, goals, infos)
    positions = lambda g: g if observation == "state" else g.reshape(-1, n, m + 1).argmax(axis=2)
    goal_pos, achieved_pos = positions(goals), positions(achieved)
    carried = 0
    for i, (_, a, _, _, info) in enumerate(steps):
        prev = info["previous_state"].tolist()
        g = goal_pos[i].tolist()
        state = prev[: 2 + n] + g
        if 0 in g:
            carried += 1  # a target 0 is no state the env can be put in: the lesson's code
        else:
            # The relabelled transition as a real step: same dynamics (targets never move).
            plain.set_state(state)
            nobs, r, terminated, _, _ = plain.step(a)
            assert nobs["achieved_goal"].tolist() == achieved_pos[i].tolist()
            assert relabelled[i] == r, (state, a)
            assert terminated == (achieved_pos[i].tolist() == g)
        # NextState for the lesson's RewardFunc, which reads only its objects and targets
        # (the arm fields are placeholders).
        nxt = [0, 0] + achieved_pos[i].tolist() + g
        assert relabelled[i] == reference(state, a + 1, nxt, n)
    assert carried > 0 and carried < len(steps)
    # Relabelling with the step's own achieved goal always gives a done transition: +2.
    assert (env.compute_reward(achieved, achieved, infos) == 2.0).all()


def test_one_hot_and_state_goals_give_the_same_rewards():
    a = PickPlaceGoalEnv(objects=2, locations=6, observation="state")
    b = PickPlaceGoalEnv(objects=2, locations=6, observation="one-hot")
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    sa, sb = rollout(a, 8, 200, rng_a), rollout(b, 8, 200, rng_b)
    assert [s[2] for s in sa] == [s[2] for s in sb]
    ra = a.compute_reward(
        np.stack([s[3]["achieved_goal"] for s in sa]),
        np.stack([s[3]["desired_goal"] for s in sa])[::-1],
        [s[4] for s in sa],
    )
    rb = b.compute_reward(
        np.stack([s[3]["achieved_goal"] for s in sb]),
        np.stack([s[3]["desired_goal"] for s in sb])[::-1],
        [s[4] for s in sb],
    )
    assert ra.tobytes() == rb.tobytes()


def test_compute_reward_refuses_bad_input():
    env = PickPlaceGoalEnv(objects=2, locations=6)
    obs, reset_info = env.reset(seed=0)
    nxt, _, _, _, info = env.step(3)
    ag, dg = nxt["achieved_goal"], nxt["desired_goal"]
    with pytest.raises(ValueError, match="comes from reset"):
        env.compute_reward(ag, dg, reset_info)
    with pytest.raises(ValueError, match="same shape"):
        env.compute_reward(ag, dg[:1], info)
    with pytest.raises(ValueError, match="3 values per goal, expected 2"):
        env.compute_reward(np.array([1, 2, 3]), np.array([1, 2, 3]), info)
    with pytest.raises(ValueError, match=r"desired_goal\[0\]\[1\] = 7 is out of range"):
        env.compute_reward(ag, np.array([1, 7]), info)
    with pytest.raises(ValueError, match="got 1 infos for 2 goals"):
        env.compute_reward(np.stack([ag, ag]), np.stack([dg, dg]), [info])
    with pytest.raises(ValueError, match="previous_state and action"):
        env.compute_reward(ag, dg, {})
    bad = dict(info, previous_state=np.array([1, 0, 2, 2, 3, 4]))
    with pytest.raises(ValueError, match="objects 1 and 2 both lie at location 2"):
        env.compute_reward(ag, dg, bad)
    hot = PickPlaceGoalEnv(objects=2, locations=6, observation="one-hot")
    hot.reset(seed=0)
    nxt, _, _, _, info = hot.step(3)
    two = nxt["achieved_goal"].copy()
    two[0] = 1.0
    two[1] = 1.0
    with pytest.raises(ValueError, match="object 1: not a one-hot code"):
        hot.compute_reward(two, nxt["desired_goal"], info)


def test_the_goal_view_refuses_encodings_without_one():
    """The sorted and relational encodings have no achieved / desired goal split: refused."""
    for observation in ("one-hot-sorted", "relational"):
        with pytest.raises(ValueError, match="is not a goal view"):
            PickPlaceGoalEnv(objects=2, locations=6, observation=observation)
