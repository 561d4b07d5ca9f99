"""pickplace_rl: the MATLAB lesson "Reinforcement Learning for task planning" environment,
exactly, as Gymnasium environments backed by Rust — the python edge of the flow (env → ... →
cli, python).

- :class:`PickPlaceEnv` (``pickplace_rl/PickPlace-v0``): one environment;
- :class:`PickPlaceGoalEnv` (``pickplace_rl/PickPlaceGoal-v0``): the goal-conditioned view for
  hindsight replay, with a vectorised ``compute_reward``;
- :class:`PickPlaceVectorEnv`: a native batched vector env (also
  ``gymnasium.make_vec("pickplace_rl/PickPlace-v0", num_envs=n,
  vectorization_mode="vector_entry_point")``);
- :func:`plan`: the exact optimal planner;
- :func:`train`: the Rust trainer in-process, into the same run folder as ``pickplace train``
  (:func:`resolve_config`, :func:`presets` for its configs);
- :func:`load_agent`: a trained agent's greedy ``act`` and ``q_values``;
- :mod:`pickplace_rl.sweep`: Ray Tune sweeps over seeds and a grid (``pip install "./python[ray]"``).

Actions are Gymnasium indices everywhere in Python but :attr:`Plan.actions`: index a is the
lesson's action a + 1.
"""

from __future__ import annotations

import gymnasium

from ._native import MAX_LOCATIONS, MAX_OBJECTS, __version__
from .agent import Agent, load_agent
from .env import PickPlaceEnv
from .goal_env import PickPlaceGoalEnv
from .planning import Plan, evaluate, plan
from .training import RunSummary, SeedTable, config_toml, presets, resolve_config, seed_table, train
from .vector import PickPlaceVectorEnv

__all__ = [
    "Agent",
    "MAX_LOCATIONS",
    "MAX_OBJECTS",
    "Plan",
    "PickPlaceEnv",
    "PickPlaceGoalEnv",
    "PickPlaceVectorEnv",
    "RunSummary",
    "SeedTable",
    "__version__",
    "config_toml",
    "evaluate",
    "load_agent",
    "plan",
    "presets",
    "resolve_config",
    "seed_table",
    "train",
]

# `gym.make` gives the environment itself: Gymnasium's order-enforcing and checker wrappers
# would hide `compute_reward` (SB3's `check_env` and `HerReplayBuffer` call it) and
# `action_masks` (sb3-contrib's MaskablePPO), and the env enforces reset-before-step itself.
if "pickplace_rl/PickPlace-v0" not in gymnasium.registry:
    gymnasium.register(
        id="pickplace_rl/PickPlace-v0",
        entry_point="pickplace_rl.env:PickPlaceEnv",
        vector_entry_point="pickplace_rl.vector:PickPlaceVectorEnv",
        order_enforce=False,
        disable_env_checker=True,
    )
if "pickplace_rl/PickPlaceGoal-v0" not in gymnasium.registry:
    gymnasium.register(
        id="pickplace_rl/PickPlaceGoal-v0",
        entry_point="pickplace_rl.goal_env:PickPlaceGoalEnv",
        order_enforce=False,
        disable_env_checker=True,
    )
