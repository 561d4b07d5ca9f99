"""python › argument checks shared by the environments: integers arrive as Python ints
(numpy integers accepted, bools and floats refused) before the Rust core validates their range."""

from __future__ import annotations

import operator
from collections.abc import Mapping
from typing import Any

_I64 = 2**63


def int_arg(name: str, value: Any) -> int:
    """``value`` as an int, or a ``TypeError`` / ``ValueError`` naming ``name``."""
    if isinstance(value, bool):
        raise TypeError(f"{name} must be an integer, got the bool {value!r}")
    try:
        number = operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {value!r}") from None
    if not -_I64 <= number < _I64:
        raise ValueError(f"{name} = {number} is out of range")
    return number


def seed_arg(seed: Any) -> int | None:
    """A reset seed: ``None`` or an integer in 0..2**64."""
    if seed is None:
        return None
    if isinstance(seed, bool):
        raise TypeError(f"seed must be an integer or None, got the bool {seed!r}")
    try:
        number = operator.index(seed)
    except TypeError:
        raise TypeError(f"seed must be an integer or None, got {seed!r}") from None
    if not 0 <= number < 2**64:
        raise ValueError(f"seed must be between 0 and 2**64 - 1, got {number}")
    return number


def render_mode_arg(render_mode: Any, modes: list[str]) -> str | None:
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"unknown render_mode {render_mode!r}: expected None or one of {modes}")
    return render_mode


def noise_arg(noise: Any) -> str:
    """A noise model in the CLI's ``--noise`` syntax: ``None`` (none), that string itself
    (``"grasp=0.1,push=0.05"``, per-location arrays colon-separated: ``"slip_at=0.8:0:0:0"``),
    or a dict of the same keys (``{"push": 0.3}``, ``{"slip_at": [0.8, 0, 0, 0]}``; numbers or
    lists of numbers). The Rust core checks names, probabilities and array lengths."""
    if noise is None:
        return ""
    if isinstance(noise, str):
        return noise
    if isinstance(noise, Mapping):
        items = []
        for key, value in noise.items():
            if not isinstance(key, str):
                raise TypeError(f"noise key {key!r} must be a string such as 'push'")
            if isinstance(value, (list, tuple)) or (hasattr(value, "tolist") and not isinstance(value, (int, float))):
                values = value.tolist() if hasattr(value, "tolist") else list(value)
                items.append(f"{key}=" + ":".join(_noise_number(key, v) for v in values))
            else:
                items.append(f"{key}={_noise_number(key, value)}")
        return ",".join(items)
    raise TypeError(f"noise must be None, a str such as 'push=0.3' or a dict, got {noise!r}")


def _noise_number(key: str, value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__float__"):
        raise TypeError(f"noise {key} = {value!r}: expected a probability (a number)")
    return repr(float(value))
