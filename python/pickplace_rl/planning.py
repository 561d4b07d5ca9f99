"""python › planning: the exact optimal planner (A*) of the Rust library, from Python."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from ._args import int_arg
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


