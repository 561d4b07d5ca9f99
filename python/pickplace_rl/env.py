"""python › env: the lesson's pick-and-place environment as a ``gymnasium.Env``, stepped by the
Rust core (``pickplace_rl._pickplace.EnvCore``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ._args import int_arg, noise_arg, render_mode_arg, seed_arg
from ._native import EnvCore, observation_len, observation_names

RENDER_MODES = ["ansi", "rgb_array"]


def state_space(objects: int, locations: int) -> spaces.Box:
    """The lesson's state vector ``[arm_pos, arm_state, objects_pos.., target_pos..]``."""
    low = np.array([1, 0] + [0] * objects + [1] * objects, dtype=np.int64)
    high = np.array([locations, objects] + [locations] * (2 * objects), dtype=np.int64)
    return spaces.Box(low, high, dtype=np.int64)


def one_hot_space(objects: int, locations: int) -> spaces.Box:
    """The one-hot encoding: arm over 1..M, arm state over 0..N, each object over 0..M
    (0 = carried), each target over 1..M."""
    return encoded_space(objects, locations, "one-hot")


def encoded_space(objects: int, locations: int, observation: str) -> spaces.Box:
    """The float32 encodings: ``"one-hot"`` and ``"one-hot-sorted"`` (the same codes with the
    objects listed by target, so that renumbering the objects does not change the observation),
    and ``"relational"`` (``"one-hot-sorted"`` plus four 0/1 relations per object: on its target,
    under the arm, its target under the arm, its target taken by another object). Their lengths
    are the Rust library's (``observation_len``)."""
    return spaces.Box(0.0, 1.0, shape=(observation_len(objects, locations, observation),), dtype=np.float32)


#: The observations that are float32 encodings (the others: the int64 state vector), as the
#: Rust library names them.
ENCODED = tuple(name for name in observation_names() if name != "state")


class NoiseModel:
    """The uncertain world's model of an environment, as ``pickplace env serve`` answers it:
    shared by :class:`PickPlaceEnv` and :class:`pickplace_rl.PickPlaceGoalEnv`."""

    _core: Any

    def __copy__(self) -> Any:
        """An independent copy, as ``copy.deepcopy`` gives: a shallow copy would share the Rust
        core, so that stepping one moved the other. The episode, the step count and the
        generator's position are copied (so is ``np_random``); the copy goes on exactly as the
        original would. Pickles carry the same."""
        import copy

        return copy.deepcopy(self)

    @property
    def noise(self) -> str:
        """The noise model in the CLI's syntax (``"none"`` without)."""
        return self._core.noise()

    @property
    def true_state(self) -> list[int]:
        """The lesson's vector of the true state (the observation differs under sensor noise)."""
        return self._core.true_state()

    def outcomes(self, action: int, state: Any = None) -> list[tuple[list[int], float, float, bool]]:
        """Every true next state of Gymnasium action ``action`` from the lesson's vector
        ``state`` (default: the current true state), as ``(state, probability, reward,
        terminated)``: what ``step`` samples from (probabilities sum to 1)."""
        return self._core.outcomes(int_arg("action", action), _state_arg(state))

    def observations(self, state: Any = None) -> list[tuple[list[int], float]]:
        """The sensor model's readings of ``state`` (default: the current true state), as
        ``(observed state, probability)``."""
        return self._core.observations(_state_arg(state))


def _state_arg(state: Any) -> list[int] | None:
    return None if state is None else [int_arg("state", v) for v in state]


class PickPlaceEnv(NoiseModel, gym.Env):
    """The MATLAB lesson's ``PickPlaceDiscreteEnv``: a robot arm on a row of ``locations``
    carries ``objects`` objects to their targets.

    Actions are ``Discrete(locations + 2)``; **action index a is the lesson's action a + 1**:
    0 pick, 1 place, k >= 2 move the arm to location k - 1.

    Observations (``observation="state"``) are the lesson's 1-based state vector
    ``[arm_pos, arm_state, objects_pos(1..N), target_pos(1..N)]`` as int64, ``arm_state`` 0 when
    the arm is empty and k while it holds object k, an object's position 0 while it is carried.
    ``observation="one-hot"`` gives the one-hot encoding as float32 (35 values for (2, 6));
    ``"one-hot-sorted"`` and ``"relational"`` give the Rust library's other two encodings, which
    the agents of ``fast-2obj`` … ``fast-5obj`` read (see :func:`encoded_space`).

    ``reward`` is ``"shaped"`` (the lesson's ``RewardFunc``) or ``"sparse"``, bit for bit the Rust
    library's. An episode is ``terminated`` when every object lies on its target and
    ``truncated`` (never both) after ``max_steps`` steps. ``info`` has ``is_success`` and
    ``action_mask`` (int8, 1 for the actions that change the state: a valid pick or place, moves
    to other locations).

    ``reset(seed=s)`` gives the same start as the Rust ``PickPlace::reset(Some(s))`` and
    ``pickplace env serve``; ``reset()`` continues the generator (seeded from entropy by
    Gymnasium's ``np_random`` if the environment was never seeded).

    ``noise`` puts it in the uncertain world (see :func:`pickplace_rl._args.noise_arg`): the
    CLI's string (``"push=0.3"``, ``"slip_at=0.8:0:0:0"``) or a dict (``{"push": 0.3}``), with
    the draws of ``pickplace env serve --noise`` for the same seed. Under sensor noise the
    observation is what the sensor reports and ``info["true_state"]`` the lesson's vector of the
    true state. :meth:`outcomes` and :meth:`observations` give the model itself.

    ``pickle``, ``copy.deepcopy`` and ``copy.copy`` give independent environments that continue
    the episode in progress exactly (the generator's position included).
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
            objects, locations, str(reward), max_steps, str(observation), False, noise_arg(noise)
        )
        self.objects, self.locations = objects, locations
        self.reward_name, self.max_steps, self.observation = reward, max_steps, observation
        self.action_space = spaces.Discrete(locations + 2)
        self.observation_space = (
            encoded_space(objects, locations, observation)
            if observation in ENCODED
            else state_space(objects, locations)
        )
        self._seeded = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        seed = seed_arg(seed)
        super().reset(seed=seed)
        if seed is None and not self._seeded:
            seed = int(self.np_random.integers(0, 2**63))
        self._seeded = True
        return self._core.reset(seed)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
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

    def set_state(self, state: Any) -> tuple[Any, dict[str, Any]]:
        """Starts an episode from the lesson's state vector ``state`` (checked; the step count
        restarts); returns ``(obs, info)`` like ``reset``."""
        return self._core.set_state([int_arg("state", v) for v in state])

    def action_masks(self) -> np.ndarray:
        """The valid-action mask of the current state as bools (sb3-contrib's MaskablePPO asks
        for it under this name)."""
        return self._core.action_mask()
