"""python › agent: a trained agent loaded from its checkpoint, acting greedily as
``pickplace eval`` does — the crate's own network and masking, from Python."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from ._native import AgentCore


class Agent:
    """A trained agent (load it with :func:`load_agent`).

    Observations are what :class:`~pickplace_rl.PickPlaceEnv` gives: the lesson's state vector
    (``observation="state"``) or, for an agent trained on an encoding of the one-hot family,
    the ``"one-hot"`` and ``"one-hot-sorted"`` rows and, for a ``"relational"`` agent, also
    the ``"relational"`` ones — one observation, or a batch as rows of a 2-d array. A
    bit-flip agent takes its bits then its goal, as 0/1.

    Actions are the environment's **Gymnasium indices**: :meth:`act` returns index ``a``, the
    lesson's action ``a + 1`` (0 pick, 1 place, k >= 2 move to location k - 1), so
    ``env.step(agent.act(obs))`` is the agent's move.
    """

    def __init__(self, core: AgentCore):
        self._core = core

    @staticmethod
    def _rows(obs: Any) -> tuple[np.ndarray, bool]:
        array = np.asarray(obs, dtype=np.float64)
        if array.ndim == 1:
            return array.reshape(1, -1), True
        if array.ndim == 2:
            return np.ascontiguousarray(array), False
        raise ValueError(
            f"obs has shape {array.shape}: expected one observation (1-d) or a batch of rows (2-d)"
        )

    def q_values(self, obs: Any) -> np.ndarray:
        """Q(obs, ·) of the agent's critic: float32, shape ``(actions,)`` for one observation,
        ``(rows, actions)`` for a batch; column ``a`` is Gymnasium index ``a``.

        A belief agent (``config["env"]["belief"]``) reads each row as a state known exactly
        (a certain belief); its filter over an episode's readings runs in
        :func:`pickplace_rl.evaluate` and the CLI's ``eval``/``sim``."""
        rows, single = self._rows(obs)
        q = self._core.q_values(rows)
        return q[0] if single else q

    def act(self, obs: Any, mask: Optional[bool] = None) -> Union[int, np.ndarray]:
        """The greedy action: the Gymnasium index (the lesson's action minus 1) of the largest
        Q-value, the first on ties, as the Rust greedy policy chooses it. ``mask`` (default:
        the agent's own ``agent.mask_invalid_actions``, as it acted when evaluated) chooses
        among the valid actions only. An ``int`` for one observation, an int64 array for a
        batch."""
        rows, single = self._rows(obs)
        use_mask = self.mask_invalid_actions if mask is None else bool(mask)
        actions = self._core.act(rows, use_mask)
        return int(actions[0]) if single else actions

    def action_mask(self, obs: Any) -> np.ndarray:
        """The valid actions of ``obs`` (bool; the env's ``info["action_mask"]`` as bools)."""
        rows, single = self._rows(obs)
        masks = self._core.action_masks(rows)
        return masks[0] if single else masks

    def export_onnx(
        self,
        path: Union[str, Path],
        *,
        state_vector: bool = False,
        mask: bool = False,
        q_only: bool = False,
    ) -> dict:
        """Writes the agent's critic as an ONNX file (opset 13), as ``pickplace export --onnx``
        does (the same bytes), in Rust: no ONNX package is needed to write it.

        The graph reads the agent's encoded observation (``observation``, what
        :meth:`q_values` feeds the critic) or, with ``state_vector=True``, the lesson's state
        vector (``state``, float32), encoding it inside the graph. Its outputs are
        ``q_values`` (float32 ``[batch, actions]``; column ``a`` is Gymnasium index ``a``,
        the lesson's action ``a + 1``) and, unless ``q_only``, ``action`` (int64 ``[batch]``):
        the **1-based lesson action** (Gymnasium index + 1) of the largest Q-value among the
        allowed actions, the first on ties — the ``mask`` input's (float32, 1 allowed / 0
        not) with ``mask=True``; in the state-vector graph of a masking agent, its own mask
        from the state; else every action. Returns the file's ``path``, ``bytes``, ``opset``,
        ``inputs`` and ``outputs`` (each a dict of ``name``, ``dtype``, ``shape``, ``doc``).
        See the guide's page docs/export.md, with the MATLAB import."""
        return self._core.export_onnx(Path(path), bool(state_vector), bool(mask), bool(q_only))

    @property
    def mask_invalid_actions(self) -> bool:
        """Whether the agent's config masks invalid actions (what :meth:`act` does by default)."""
        return self._core.mask_invalid_actions

    @property
    def sizes(self) -> list[int]:
        """Layer widths: observation length, hidden…, actions (``agent.safetensors`` holds
        ``layers.{l}.weight`` of shape ``[sizes[l+1], sizes[l]]`` and ``layers.{l}.bias``)."""
        return list(self._core.sizes)

    @property
    def critic(self) -> str:
        """The critic's kind: ``"mlp"``, or ``"entity"`` for the object-centric critic
        (``agent.critic = "entity"``), whose ``sizes`` are its row's inputs, φ's widths, the
        heads' hidden widths and its actions, and whose tensors are ``phi.{l}``, ``psi.{l}``
        and ``rho.{l}``."""
        return self._core.critic

    @property
    def num_actions(self) -> int:
        return self.sizes[-1]

    @property
    def episode(self) -> int:
        """The training episode after which it was saved."""
        return self._core.episode

    @property
    def config(self) -> dict:
        """The run's resolved config, as the nested dict of its ``config.toml``."""
        return self._core.config

    @property
    def path(self) -> Path:
        return Path(self._core.path)

    def __repr__(self) -> str:
        env = self.config["env"]
        task = (
            f"bit-flip {env['bits']} bits"
            if env["kind"] == "bit-flip"
            else f"({env['objects']},{env['locations']}) {env['encoding']}"
        )
        return f"Agent({str(self.path)!r}, {task}, sizes={self.sizes}, episode={self.episode})"


def load_agent(path: Union[str, Path]) -> Agent:
    """The agent of ``path``: a run folder (its ``agent/``), ``agent/``, ``agent-final/``,
    ``saved/episode-<k>/`` or an ``agent.safetensors`` file. A missing, corrupt or foreign
    checkpoint raises ``ValueError`` naming the file and why."""
    return Agent(AgentCore(Path(path)))
