"""python › goal_env: the goal-conditioned view of the environment for hindsight replay
(Stable-Baselines3's ``HerReplayBuffer``): Dict observations and a vectorised
``compute_reward`` that recomputes the step reward with the Rust pure reward function."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ._args import int_arg, noise_arg, render_mode_arg, seed_arg
from ._native import EnvCore, decode_goals, goal_lens, compute_rewards
from .env import RENDER_MODES, NoiseModel


class PickPlaceGoalEnv(NoiseModel, gym.Env):
    """The lesson's environment with its goal condition
    ``goalConditionInfo = {{1,[3..2+N],1,[3+N..2+2N]}}``, as a Gymnasium goal env.

    Observations are a Dict:

    - ``observation``: the state without its goal, ``[arm_pos, arm_state, objects_pos(1..N)]``;
    - ``achieved_goal``: ``objects_pos`` (0 while an object is carried);
    - ``desired_goal``: ``target_pos``.

    With ``observation="state"`` these are int64 vectors (the lesson's 1-based numbers); with
    ``"one-hot"`` float32 one-hot codes (arm over 1..M, arm state over 0..N, every position over
    0..M with slot 0 = carried, so a relabelled goal naming a carried object can be encoded).
    Actions, rewards, ``terminated`` / ``truncated`` and reset seeds are those of
    :class:`pickplace_rl.PickPlaceEnv` (action index a is the lesson's action a + 1).

    The lesson's reward reads State and Action, not only the goals, so a step's ``info``
    carries what ``compute_reward`` needs besides ``is_success`` and ``action_mask``:
    ``previous_state`` (the lesson's state vector before the step, int64) and ``action`` (the
    action index; -1 in the info of ``reset``). ``compute_reward(achieved_goal, desired_goal,
    info)`` rebuilds State = ``previous_state`` with its targets set to ``desired_goal``,
    NextState = the transition of (State, action) with its object positions set to
    ``achieved_goal``, and calls the Rust reward on every row in one call: with the step's own
    goals it equals the step reward bit for bit, and on relabelled goals it is the lesson's
    reward of the relabelled transition (the action part read on State, the -2 terms and
    is-done on NextState). Stable-Baselines3's ``HerReplayBuffer`` hands the stored infos to
    ``compute_reward`` only with ``replay_buffer_kwargs=dict(copy_info_dict=True)``.
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": 2}

    def __init__(
        self,
        objects: int = 2,
        locations: int = 6,
        reward: str = "shaped",
        max_steps: int = 45,
        observation: str = "state",
        render_mode: str | None = None,
        noise: Any = None,
    ) -> None:
        objects = int_arg("objects", objects)
        locations = int_arg("locations", locations)
        max_steps = int_arg("max_steps", max_steps)
        self.render_mode = render_mode_arg(render_mode, RENDER_MODES)
        self._core = EnvCore(
            objects, locations, str(reward), max_steps, str(observation), True, noise_arg(noise)
        )
        self.objects, self.locations = objects, locations
        self.reward_name, self.max_steps, self.observation = str(reward), max_steps, observation
        self.one_hot = observation == "one-hot"
        n, m = objects, locations
        self.action_space = spaces.Discrete(m + 2)
        if self.one_hot:
            obs_len, goal_len = goal_lens(objects, locations, "one-hot")
            goal = spaces.Box(0.0, 1.0, shape=(goal_len,), dtype=np.float32)
            obs = spaces.Box(0.0, 1.0, shape=(obs_len,), dtype=np.float32)
        else:
            goal = spaces.Box(0, m, shape=(n,), dtype=np.int64)
            obs = spaces.Box(
                np.array([1, 0] + [0] * n, dtype=np.int64),
                np.array([m, n] + [m] * n, dtype=np.int64),
                dtype=np.int64,
            )
        self.observation_space = spaces.Dict(
            {"observation": obs, "achieved_goal": goal, "desired_goal": goal}
        )
        self._seeded = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        seed = seed_arg(seed)
        super().reset(seed=seed)
        if seed is None and not self._seeded:
            seed = int(self.np_random.integers(0, 2**63))
        self._seeded = True
        return self._core.reset(seed)

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        return self._core.step(action)

    def render(self) -> Any:
        if self.render_mode == "ansi":
            return self._core.render_ansi()
        if self.render_mode == "rgb_array":
            return self._core.render_rgb()
        return None

    @property
    def state(self) -> list[int]:
        """The lesson's state vector of the current state."""
        return self._core.state()

    def set_state(self, state: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Starts an episode from the lesson's state vector ``state`` (checked)."""
        return self._core.set_state([int_arg("state", v) for v in state])

    def _positions(self, name: str, goals: np.ndarray) -> np.ndarray:
        """Goals as positions (int64, one row per goal), decoding one-hot codes."""
        n, m = self.objects, self.locations
        width = n * (m + 1) if self.one_hot else n
        if goals.shape[-1] != width:
            raise ValueError(f"{name} has {goals.shape[-1]} values per goal, expected {width}")
        if not self.one_hot:
            if goals.dtype.kind not in "iu" and not (
                goals.dtype.kind == "f" and np.array_equal(goals, np.round(goals))
            ):
                raise ValueError(f"{name} must hold integer positions, got {goals.dtype}")
            return goals.astype(np.int64).reshape(-1, n)
        rows = np.ascontiguousarray(goals.reshape(-1, width), dtype=np.float64)
        return decode_goals(n, m, name, rows)

    def compute_reward(
        self, achieved_goal: Any, desired_goal: Any, info: Any
    ) -> float | np.ndarray:
        """The step reward for the given goals: one (goal vectors and one info dict) or a batch
        (arrays of goals, one row each, and a sequence of info dicts as SB3 passes them); see
        the class docstring."""
        achieved = np.asarray(achieved_goal)
        desired = np.asarray(desired_goal)
        single = achieved.ndim == 1
        if achieved.ndim not in (1, 2) or achieved.shape != desired.shape:
            raise ValueError(
                f"achieved_goal {achieved.shape} and desired_goal {desired.shape} must have the "
                "same shape: one goal vector, or one row per goal"
            )
        infos = [info] if single else list(np.asarray(info, dtype=object).reshape(-1))
        rows = 1 if single else achieved.shape[0]
        if len(infos) != rows:
            raise ValueError(f"got {len(infos)} infos for {rows} goals")
        try:
            previous = np.stack([np.asarray(i["previous_state"], dtype=np.int64) for i in infos])
            actions = np.fromiter((int(i["action"]) for i in infos), dtype=np.int64, count=rows)
        except (KeyError, TypeError) as e:
            raise ValueError(
                f"each info must be a step's info dict with previous_state and action ({e!r}); "
                "with Stable-Baselines3's HerReplayBuffer pass "
                "replay_buffer_kwargs=dict(copy_info_dict=True), else it passes empty infos"
            ) from None
        if (actions < 0).any():
            row = int(np.argmax(actions < 0))
            raise ValueError(
                f"info of row {row} comes from reset() (action -1): compute_reward needs the "
                "info of a step"
            )
        rewards = compute_rewards(
            self.objects,
            self.locations,
            self.reward_name,
            previous,
            actions,
            self._positions("achieved_goal", achieved),
            self._positions("desired_goal", desired),
        )
        return float(rewards[0]) if single else rewards
