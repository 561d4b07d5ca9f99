"""pickplace_rl: the MATLAB lesson "Reinforcement Learning for task planning" environment,
exactly, as Gymnasium environments backed by Rust — the python edge of the flow (env → ... →
cli, python).

- :class:`PickPlaceEnv` (``pickplace_rl/PickPlace-v0``): one environment;
- :class:`PickPlaceGoalEnv` (``pickplace_rl/PickPlaceGoal-v0``): the goal-conditioned view for
  hindsight replay, with a vectorised ``compute_reward``;
- :class:`PickPlaceVectorEnv`: a native batched vector env (also
  ``gymnasium.make_vec("pickplace_rl/PickPlace-v0", num_envs=n,
  vectorization_mode="vector_entry_point")``);
- :func:`plan`: the exact optimal planner.
"""

from __future__ import annotations

import gymnasium

from ._pickplace import MAX_LOCATIONS, MAX_OBJECTS, __version__
from .env import PickPlaceEnv
from .goal_env import PickPlaceGoalEnv
from .planning import Plan, plan
from .vector import PickPlaceVectorEnv

__all__ = [
    "MAX_LOCATIONS",
    "MAX_OBJECTS",
    "Plan",
    "PickPlaceEnv",
    "PickPlaceGoalEnv",
    "PickPlaceVectorEnv",
    "__version__",
    "plan",
]

if "pickplace_rl/PickPlace-v0" not in gymnasium.registry:
    gymnasium.register(
        id="pickplace_rl/PickPlace-v0",
        entry_point="pickplace_rl.env:PickPlaceEnv",
        vector_entry_point="pickplace_rl.vector:PickPlaceVectorEnv",
    )
if "pickplace_rl/PickPlaceGoal-v0" not in gymnasium.registry:
    gymnasium.register(
        id="pickplace_rl/PickPlaceGoal-v0",
        entry_point="pickplace_rl.goal_env:PickPlaceGoalEnv",
    )
