"""python › tests: a plain pure-Python Gymnasium implementation of the lesson's task, written
from the lesson's MATLAB code (resetFuncSolution, stepFuncSolution, RewardFunc, IsDoneFunc,
hasObjectAtPosition) line by line. The tests use its reward as an independent reference for
the Rust one; bench.py measures the Rust environments against it. Its resets draw from numpy's
generator, so it has the lesson's start distribution but not the Rust env's starts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


def has_object_at_position(objects_pos, position):
    """The lesson's hasObjectAtPosition: (found, 0-based index of the first match)."""
    for i, p in enumerate(objects_pos):
        if p == position:
            return True, i
    return False, -1


def is_done(next_state, n):
    return list(next_state[2 : 2 + n]) == list(next_state[2 + n : 2 + 2 * n])


def shaped_reward(state, action, next_state, n):
    """The lesson's RewardFunc for N objects; ``action`` is the lesson's 1-based number."""
    if is_done(next_state, n):
        return 2.0
    reward = 0.0
    arm_pos, arm_state = state[0], state[1]
    objects_pos, target_pos = state[2 : 2 + n], state[2 + n : 2 + 2 * n]
    if action == 1:
        has_object, idx = has_object_at_position(objects_pos, arm_pos)
        if arm_state == 0 and has_object:
            if target_pos[idx] != arm_pos:
                reward = reward + 1
            else:
                reward = reward - 5
        else:
            reward = reward - 5
    elif action == 2:
        has_object, idx = has_object_at_position(objects_pos, arm_pos)
        if not (arm_state > 0 and not has_object):
            reward = reward - 5
    else:
        is_holding_obj = arm_state > 0
        new_location = action - 2
        has_object, idx = has_object_at_position(objects_pos, new_location)
        if arm_pos == new_location:
            reward = reward - 0.01
        elif is_holding_obj and new_location == target_pos[arm_state - 1]:
            reward = reward + 1.5
        elif not is_holding_obj and has_object and target_pos[idx] != new_location:
            reward = reward + 0.5
        else:
            reward = reward - 0.01
    objects_pos, target_pos = next_state[2 : 2 + n], next_state[2 + n : 2 + 2 * n]
    for i in range(n):
        if objects_pos[i] != target_pos[i]:
            reward = reward - 2
    return reward


def sparse_reward(state, action, next_state, n):
    """The sparse companion (README): +2 if done; else -0.01, and another -0.01 for an invalid
    pick, an invalid place or a move to the arm's current location."""
    if is_done(next_state, n):
        return 2.0
    arm_pos, arm_state = state[0], state[1]
    has_object, _ = has_object_at_position(state[2 : 2 + n], arm_pos)
    if action == 1:
        wasted = not (arm_state == 0 and has_object)
    elif action == 2:
        wasted = not (arm_state > 0 and not has_object)
    else:
        wasted = action - 2 == arm_pos
    reward = -0.01
    if wasted:
        reward = reward - 0.01
    return reward


class PurePickPlaceEnv(gym.Env):
    """The lesson's environment in plain Python, with the same interface as
    ``pickplace_rl.PickPlaceEnv`` (state observations, info with is_success and action_mask,
    truncation at max_steps)."""

    metadata = {"render_modes": []}

    def __init__(self, objects=2, locations=6, reward="shaped", max_steps=45):
        if locations < objects + 1:
            raise ValueError("Not enough valid positions for objects")
        self.num_objects, self.num_locations = objects, locations
        self.reward_fn = shaped_reward if reward == "shaped" else sparse_reward
        self.max_steps = max_steps
        self.action_space = spaces.Discrete(locations + 2)
        low = np.array([1, 0] + [0] * objects + [1] * objects, dtype=np.int64)
        high = np.array([locations, objects] + [locations] * (2 * objects), dtype=np.int64)
        self.observation_space = spaces.Box(low, high, dtype=np.int64)

    def _observation(self):
        return [self.arm_pos, self.arm_state, *self.objects_pos, *self.target_pos]

    def _info(self, state):
        n, m = self.num_objects, self.num_locations
        mask = np.ones(m + 2, dtype=np.int8)
        mask[0] = self.arm_state == 0 and self.map_objects[self.arm_pos - 1] > 0
        mask[1] = self.arm_state > 0 and self.map_objects[self.arm_pos - 1] == 0
        mask[self.arm_pos + 1] = 0
        return {"is_success": is_done(state, n), "action_mask": mask}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        rng = self.np_random
        n, m = self.num_objects, self.num_locations
        self.arm_state = 0
        self.arm_pos = int(rng.integers(1, m + 1))
        valid_positions = [p for p in range(1, m + 1) if p != self.arm_pos]
        self.map_objects = [0] * m
        selected = rng.permutation(len(valid_positions))[:n]
        self.objects_pos = [valid_positions[i] for i in selected]
        for i in range(n):
            self.map_objects[self.objects_pos[i] - 1] = i + 1
        self.target_pos = []
        for i in range(n):
            valid_targets = [
                p for p in range(1, m + 1) if p != self.objects_pos[i] and p not in self.target_pos
            ]
            self.target_pos.append(valid_targets[int(rng.integers(len(valid_targets)))])
        self.state = self._observation()
        self.elapsed = 0
        return np.array(self.state, dtype=np.int64), self._info(self.state)

    def step(self, action):
        action = int(action) + 1  # Gymnasium index -> the lesson's action number
        if action == 1:
            if self.arm_state == 0 and self.map_objects[self.arm_pos - 1] > 0:
                obj_index = self.map_objects[self.arm_pos - 1]
                self.arm_state = obj_index
                self.map_objects[self.arm_pos - 1] = 0
                self.objects_pos[obj_index - 1] = 0
        elif action == 2:
            if self.arm_state > 0 and self.map_objects[self.arm_pos - 1] == 0:
                obj_index = self.arm_state
                self.map_objects[self.arm_pos - 1] = obj_index
                self.objects_pos[obj_index - 1] = self.arm_pos
                self.arm_state = 0
        elif action > 2:
            self.arm_pos = action - 2
        observation = self._observation()
        reward = self.reward_fn(self.state, action, observation, self.num_objects)
        terminated = is_done(observation, self.num_objects)
        self.state = observation
        self.elapsed += 1
        truncated = not terminated and self.elapsed >= self.max_steps
        return (
            np.array(observation, dtype=np.int64),
            reward,
            terminated,
            truncated,
            self._info(observation),
        )
