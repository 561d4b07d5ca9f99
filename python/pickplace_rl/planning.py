"""python › planning: the exact optimal planner (A*) of the Rust library, from Python."""

from __future__ import annotations

import json
from dataclasses import dataclass
from os import PathLike
from typing import Any, Optional, Sequence, Union

from ._args import int_arg, noise_arg
from ._native import evaluate as _evaluate
from ._native import plan as _plan


@dataclass(frozen=True)
class Plan:
    """An optimal plan: ``actions`` numbered as the lesson numbers them (1 pick, 2 place,
    k >= 3 move to location k - 2), the ``rewards`` of its steps (the environment's, bit for
    bit) and the ``states`` visited (the start first, then one per action)."""

    actions: tuple[int, ...]
    rewards: tuple[float, ...]
    states: tuple[tuple[int, ...], ...]

    @property
    def steps(self) -> int:
        return len(self.actions)

    @property
    def total_return(self) -> float:
        """The rewards summed in order from +0.0, as an episode sums them."""
        total = 0.0
        for r in self.rewards:
            total += r
        return total

    @property
    def env_actions(self) -> tuple[int, ...]:
        """The actions as Gymnasium indices (lesson action - 1), to feed ``env.step``."""
        return tuple(a - 1 for a in self.actions)


def plan(
    state: Sequence[int],
    objects: int = 2,
    locations: int = 6,
    reward: str = "shaped",
    objective: str = "steps",
) -> Plan:
    """An optimal plan from the lesson's state vector ``state``, for the fewest steps
    (``objective="steps"``) or the best undiscounted return (``"return"``), as
    ``pickplace plan`` computes it."""
    vector = [int_arg("state", v) for v in state]
    actions, rewards, states = _plan(
        int_arg("objects", objects), int_arg("locations", locations), vector, str(reward), str(objective)
    )
    return Plan(tuple(actions), tuple(rewards), tuple(tuple(s) for s in states))




def evaluate(
    agent: Optional[Union[str, PathLike]] = None,
    *,
    policy: Optional[str] = None,
    objective: Optional[str] = None,
    objects: Optional[int] = None,
    locations: Optional[int] = None,
    reward: Optional[str] = None,
    noise: Any = None,
    episodes: int = 1000,
    seed: Optional[int] = None,
    all_starts: bool = False,
    state: Optional[Sequence[int]] = None,
    max_steps: Optional[int] = None,
    exact: bool = True,
    per_start: bool = False,
) -> dict:
    """``pickplace eval --json`` as a dict: a trained ``agent`` (a run folder, its ``agent/``
    or an ``agent.safetensors``), else the planning ``policy`` (``"open-loop"``, ``"replan"``,
    ``"optimal"``), else the A* planner optimising ``objective`` (``"steps"`` or
    ``"return"``) on ``objects`` × ``locations``; on ``episodes`` held-out starts (reset seeds
    ``seed`` + i, default 10⁹), every start (``all_starts``) or one ``state``; under ``noise``
    (the env's ``noise=`` forms; an agent's own noise by default). For an agent under fully
    observed noise ``"exact"`` holds its exact figures and its gap to the optimum split into
    mask, objective and learning (``exact=False`` skips it)."""
    text = _evaluate(
        None if agent is None else str(agent),
        policy,
        objective,
        None if objects is None else int_arg("objects", objects),
        None if locations is None else int_arg("locations", locations),
        reward,
        None if noise is None else noise_arg(noise),
        int_arg("episodes", episodes),
        None if seed is None else int_arg("seed", seed),
        bool(all_starts),
        None if state is None else [int_arg("state", v) for v in state],
        None if max_steps is None else int_arg("max_steps", max_steps),
        bool(exact),
        bool(per_start),
    )
    return json.loads(text)
