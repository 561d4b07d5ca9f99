"""python › vector: a native batched ``gymnasium.vector.VectorEnv``: all sub-environments are
stepped in one Rust call (GIL released) that writes straight into preallocated numpy buffers."""

from __future__ import annotations

import contextlib
import threading
from typing import Any, Iterator

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ._args import int_arg, noise_arg, seed_arg
from ._native import VecCore
from .env import ENCODED, encoded_space, state_space


class PickPlaceVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`pickplace_rl.PickPlaceEnv` (same arguments), stepped
    together in Rust, with Gymnasium's next-step autoreset (``metadata["autoreset_mode"]`` is
    ``AutoresetMode.NEXT_STEP``): the step after a sub-environment's episode ended resets it
    (its action is ignored; reward 0, both flags false, the new start as its observation).

    ``reset(seed=s)`` seeds sub-environment i with ``s + i`` (as ``SyncVectorEnv`` does), a list
    gives one seed (or None) per sub-environment; ``options={"reset_mask": mask}`` resets only
    the masked ones. Observations, rewards and flags are numpy arrays of the batch; ``infos``
    hold ``is_success`` and ``action_mask`` (int8) with their ``_is_success`` / ``_action_mask``
    masks, as ``SyncVectorEnv`` would batch the single environment's infos. With ``copy=False``
    the returned arrays are the env's own buffers, overwritten by the next call. ``noise`` is
    :class:`pickplace_rl.PickPlaceEnv`'s (every sub-environment under the same model, each with
    its own draws); under sensor noise ``infos["true_state"]`` holds the true states, one row
    each.

    ``pickle``, ``copy.deepcopy`` and ``copy.copy`` give independent vector envs that continue
    every sub-environment's episode exactly.

    One thread at a time: the env steps every sub-environment into buffers it shares between
    calls, so a call made while another thread is inside ``reset``, ``step``, ``states`` or
    ``render_ansi`` raises ``RuntimeError`` saying so (give each thread its own env, or
    serialise the calls with a lock of your own).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        objects: int = 2,
        locations: int = 6,
        reward: str = "shaped",
        max_steps: int = 45,
        observation: str = "state",
        copy: bool = True,
        noise: Any = None,
    ) -> None:
        num_envs = int_arg("num_envs", num_envs)
        objects = int_arg("objects", objects)
        locations = int_arg("locations", locations)
        max_steps = int_arg("max_steps", max_steps)
        self._core = VecCore(
            num_envs, objects, locations, str(reward), max_steps, str(observation), noise_arg(noise)
        )
        #: The noise model in the CLI's syntax ("none" without).
        self.noise = self._core.noise()
        self._sensor = self._core.has_sensor()
        self.num_envs = num_envs
        self.objects, self.locations = objects, locations
        self.reward_name, self.max_steps, self.observation = str(reward), max_steps, observation
        self.copy = copy
        self.render_mode = None
        self.single_action_space = spaces.Discrete(locations + 2)
        self.action_space = batch_space(self.single_action_space, num_envs)
        one_hot = observation in ENCODED
        self.single_observation_space = (
            encoded_space(objects, locations, observation)
            if one_hot
            else state_space(objects, locations)
        )
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        width = self.single_observation_space.shape[0]
        self._obs = np.zeros((num_envs, width), dtype=np.float32 if one_hot else np.int64)
        self._rewards = np.zeros(num_envs, dtype=np.float64)
        self._terminated = np.zeros(num_envs, dtype=np.bool_)
        self._truncated = np.zeros(num_envs, dtype=np.bool_)
        self._success = np.zeros(num_envs, dtype=np.bool_)
        self._mask = np.zeros((num_envs, locations + 2), dtype=np.int8)
        self._all = np.ones(num_envs, dtype=np.bool_)
        self._actions = np.zeros(num_envs, dtype=np.int64)
        self._seeded = np.zeros(num_envs, dtype=np.bool_)
        self._busy = threading.Lock()

    def __getstate__(self) -> dict[str, Any]:
        # The lock is this object's, not state: a pickle or a copy gets a fresh one.
        state = self.__dict__.copy()
        del state["_busy"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._busy = threading.Lock()

    def __copy__(self) -> "PickPlaceVectorEnv":
        """An independent copy (its own Rust core and buffers), as ``copy.deepcopy`` gives."""
        import copy

        return copy.deepcopy(self)

    @contextlib.contextmanager
    def _one_thread(self, method: str) -> Iterator[None]:
        if not self._busy.acquire(blocking=False):
            raise RuntimeError(
                f"PickPlaceVectorEnv.{method} was called while another thread is inside this env: "
                "a vector env is used by one thread at a time (give each thread its own env, or "
                "hold a lock around its calls)"
            )
        try:
            yield
        finally:
            self._busy.release()

    def _out(self, array: np.ndarray) -> np.ndarray:
        return array.copy() if self.copy else array

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        with self._one_thread("reset"):
            return self._reset(seed, options)

    def _reset(
        self, seed: int | list[int | None] | None, options: dict[str, Any] | None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is None or isinstance(seed, (list, tuple)):
            seeds = [None] * self.num_envs if seed is None else [seed_arg(s) for s in seed]
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"got {len(seeds)} seeds, expected one per sub-environment ({self.num_envs})"
                )
            super().reset(seed=None)
        else:
            base = seed_arg(seed)
            super().reset(seed=base)
            seeds = [seed_arg(base + i) for i in range(self.num_envs)]
        rows = None
        if options is not None and "reset_mask" in options:
            rows = np.asarray(options["reset_mask"])
            if rows.dtype != np.bool_ or rows.shape != (self.num_envs,):
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), "
                    f"got {rows.dtype} {rows.shape}"
                )
            if not rows.any():
                raise ValueError("options['reset_mask'] resets no sub-environment")
        # A sub-environment never seeded draws its first seed from np_random (entropy unless
        # this env was seeded), as a single env does.
        for i, s in enumerate(seeds):
            if s is None and not self._seeded[i] and (rows is None or rows[i]):
                seeds[i] = int(self.np_random.integers(0, 2**63))
        self._core.reset(seeds, self._obs, self._success, self._mask, rows)
        reset = self._all if rows is None else rows
        self._seeded |= reset
        success, mask = self._success.copy(), self._mask.copy()
        if rows is not None:
            success[~rows] = False
            mask[~rows] = 0
        infos = {
            "is_success": success,
            "_is_success": reset.copy(),
            "action_mask": mask,
            "_action_mask": reset.copy(),
        }
        if self._sensor:
            infos["true_state"] = np.asarray(self._core.true_states(), dtype=np.int64)
            infos["_true_state"] = reset.copy()
        return self._out(self._obs), infos

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        with self._one_thread("step"):
            return self._step(actions)

    def _step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = np.asarray(actions)
        if a.dtype.kind not in "iu":
            raise ValueError(f"actions must be integers (action indices), got dtype {a.dtype}")
        if a.shape != (self.num_envs,):
            raise ValueError(f"actions have shape {a.shape}, expected ({self.num_envs},)")
        # Unsigned values past the int64 range wrap to negatives, which the core refuses.
        np.copyto(self._actions, a, casting="unsafe")
        self._core.step(
            self._actions,
            self._obs,
            self._rewards,
            self._terminated,
            self._truncated,
            self._success,
            self._mask,
        )
        infos = {
            "is_success": self._out(self._success),
            "_is_success": self._all.copy(),
            "action_mask": self._out(self._mask),
            "_action_mask": self._all.copy(),
        }
        if self._sensor:
            infos["true_state"] = np.asarray(self._core.true_states(), dtype=np.int64)
            infos["_true_state"] = self._all.copy()
        return (
            self._out(self._obs),
            self._out(self._rewards),
            self._out(self._terminated),
            self._out(self._truncated),
            infos,
        )

    @property
    def states(self) -> np.ndarray:
        """The lesson's state vectors of every sub-environment, one row each (int64)."""
        with self._one_thread("states"):
            return np.asarray(self._core.states(), dtype=np.int64)

    def render_ansi(self, index: int) -> str:
        """The ASCII frame of sub-environment ``index``."""
        with self._one_thread("render_ansi"):
            return self._core.render_ansi(int_arg("index", index))
