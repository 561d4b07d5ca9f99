"""python › training: the Rust trainer in-process — :func:`train` writes the same run folder as
``pickplace train`` (``config.toml``, ``episodes.csv``, ``evaluations.csv``, ``agent/``,
``agent-final/``, plots, ``summary.json``) with the GIL released while it trains, and returns
``summary.json`` as a dict; :func:`resolve_config` gives a preset's (or a dict's) resolved config
as the nested dict of its TOML file."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional, Union

from ._args import int_arg
from ._native import config_toml as _config_toml
from ._native import presets as _presets
from ._native import resolve_config as _resolve_config
from ._native import seed_table as _seed_table
from ._native import train as _train

PathLike = Union[str, "Path"]
#: What :func:`train` calls after every evaluation: one ``evaluations.csv`` row as a dict
#: (``episode``, ``total_steps``, ``statistic``, ``mean_reward``, ``success_rate``,
#: ``mean_steps``). Returning ``False`` stops training at the end of the episode under way.
Callback = Callable[[dict], Any]


class RunSummary(dict):
    """``summary.json`` of a finished run, as a dict equal to ``json.load`` of the file, with
    the run folder as :attr:`run_dir`."""

    run_dir: Path

    def __init__(self, summary: Mapping[str, Any], run_dir: Path):
        super().__init__(summary)
        self.run_dir = run_dir

    def __repr__(self) -> str:
        return f"RunSummary(run_dir={str(self.run_dir)!r}, {dict.__repr__(self)})"


def presets() -> list[str]:
    """The names of the built-in presets (``configs/presets/<name>.toml``)."""
    return list(_presets())


def _config_dict(config: Optional[Mapping[str, Any]]) -> Optional[dict]:
    if config is None:
        return None
    if not isinstance(config, Mapping):
        raise TypeError(f"config must be a dict of the TOML file's structure, got {config!r}")
    return dict(config)


def _optional_int(name: str, value: Any) -> Optional[int]:
    return None if value is None else int_arg(name, value)


#: Dotted-key overrides: ``{"agent.optimizer.learn_rate": 5e-4}``, or ``"key=value"`` strings
#: or ``(key, value)`` pairs.
Overrides = Union[Mapping[str, Any], Iterable[Union[str, tuple]]]


def toml_literal(value: Any) -> str:
    """``value`` as the TOML text of an override: a string as it is (read as TOML as
    ``pickplace experiment seeds --set`` reads it, a bare word that is no TOML value being a
    string: ``"1e-3"`` is a float, ``"sparse"`` a string), bools, numbers and lists as TOML."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_literal(v) if not isinstance(v, str) else json.dumps(v) for v in value) + "]"
    raise TypeError(f"override value {value!r} is a {type(value).__name__}: expected a str, bool, int, float or list")


def override_pairs(overrides: Optional[Overrides]) -> list[tuple[str, str]]:
    """``overrides`` as (dotted key, TOML text) pairs, in order."""
    if overrides is None:
        return []
    if isinstance(overrides, str):
        overrides = [overrides]
    items = overrides.items() if isinstance(overrides, Mapping) else overrides
    pairs = []
    for item in items:
        if isinstance(item, str):
            key, sep, text = item.partition("=")
            if not sep or not key.strip():
                raise ValueError(f"override {item!r}: expected key=value, e.g. agent.optimizer.learn_rate=5e-4")
            pairs.append((key.strip(), text.strip()))
        else:
            key, value = item
            if not isinstance(key, str) or not key:
                raise ValueError(f"override key {key!r}: expected a dotted key such as agent.optimizer.learn_rate")
            pairs.append((key, toml_literal(value)))
    return pairs


def resolve_config(
    preset: Optional[str] = None,
    config: Optional[Mapping[str, Any]] = None,
    *,
    overrides: Optional[Overrides] = None,
    seed: Optional[int] = None,
    episodes: Optional[int] = None,
) -> dict:
    """The resolved config of ``preset`` or of the nested dict ``config`` (the TOML file's
    structure: ``{"env": {"objects": 1, ...}, "agent": {"optimizer": {...}}, ...}``; a key
    whose value is ``None`` is left out), then the dotted-key ``overrides`` (as
    ``pickplace experiment seeds --set``), then ``seed`` and ``episodes``
    (``training.max_episodes``) when given — every field, defaults included, as
    ``pickplace train --print-config`` shows it. A bad name or value raises ``ValueError``
    naming it."""
    return _resolve_config(
        preset,
        _config_dict(config),
        override_pairs(overrides),
        _optional_int("seed", seed),
        _optional_int("episodes", episodes),
    )


def config_toml(
    preset: Optional[str] = None,
    config: Optional[Mapping[str, Any]] = None,
    *,
    overrides: Optional[Overrides] = None,
    seed: Optional[int] = None,
    episodes: Optional[int] = None,
) -> str:
    """:func:`resolve_config` as the TOML text a run folder's ``config.toml`` holds."""
    return _config_toml(
        preset,
        _config_dict(config),
        override_pairs(overrides),
        _optional_int("seed", seed),
        _optional_int("episodes", episodes),
    )


def _fresh_sibling(base: Path) -> Path:
    """``base``, or the first of ``base-2``, ``base-3``, … that does not exist (as the CLI)."""
    if not base.exists():
        return base
    k = 2
    while base.with_name(f"{base.name}-{k}").exists():
        k += 1
    return base.with_name(f"{base.name}-{k}")


def train(
    preset: Optional[str] = None,
    config: Optional[Mapping[str, Any]] = None,
    *,
    overrides: Optional[Overrides] = None,
    seed: Optional[int] = None,
    episodes: Optional[int] = None,
    out: Optional[PathLike] = None,
    force: bool = False,
    holdout: int = 1000,
    callback: Optional[Callback] = None,
    threads: int = 1,
) -> RunSummary:
    """Trains the Rust DQN / HER agent of ``preset`` or of the nested dict ``config`` (see
    :func:`resolve_config`; ``overrides`` sets dotted keys, ``seed`` and ``episodes`` the run
    seed and ``training.max_episodes``) in this process, exactly as ``pickplace train`` does: the same
    records for the same config, into the same run folder — ``out`` (a new or empty folder; one
    holding a run only with ``force=True``, which clears it), by default ``runs/<name>``. Then
    ``holdout`` greedy episodes on held-out starts (0: none).

    The GIL is released while training, so other Python threads run. ``callback(record)``, if
    given, is called after every evaluation with its ``evaluations.csv`` row as a dict;
    returning ``False`` stops training at the end of the episode under way (the run ends as
    ``interrupted``). If it raises, or Ctrl-C raises ``KeyboardInterrupt``, training stops the
    same way, the run folder is completed, and the exception is raised again.

    ``threads`` (1 to 256, default 1) spreads the greedy evaluations (the evaluator's starts and
    the held-out ones) over that many threads, as ``pickplace train`` does with
    ``PICKPLACE_THREADS``: the results are the same, bit for bit, for any count.

    Returns ``summary.json`` as a dict (:class:`RunSummary`, with the folder as ``run_dir``).
    A bad preset, field or value raises ``ValueError`` naming it; a run that diverged returns
    normally, its ``summary["stop"]["kind"]`` is ``"diverged"``.
    """
    seed = _optional_int("seed", seed)
    episodes = _optional_int("episodes", episodes)
    holdout = int_arg("holdout", holdout)
    threads = int_arg("threads", threads)
    config = _config_dict(config)
    pairs = override_pairs(overrides)
    if callback is not None and not callable(callback):
        raise TypeError(f"callback must be callable, got {callback!r}")
    name = _resolve_config(preset, config, pairs, seed, episodes)["name"]
    # The folder is checked (and, with force, cleared) by the Rust session under its lock, as
    # `pickplace train --out` checks it: a new or empty folder as it is, a run only with force,
    # anything else refused.
    root = _fresh_sibling(Path("runs") / name) if out is None else Path(out)
    summary = _train(
        str(root), preset, config, pairs, seed, episodes, holdout, callback, bool(force), threads
    )
    return RunSummary(summary, root)


class SeedTable:
    """The table ``pickplace experiment seeds`` ends with, built by the same Rust code
    (``aggregate::SeedTable``) from run summaries: one row per run (sorted by seed), then the
    mean, the IQM with its 95 % bootstrap interval, the min and the max over the runs."""

    def __init__(self, markdown: str, table: dict):
        #: The markdown table, as in ``results.md``.
        self.markdown = markdown
        #: Rows (``name``, ``seed``, ``success_rate``, ``mean_steps``, ``optimality_gap``,
        #: ``env_steps``, ``episodes``, ``wall_seconds``, ``stop``), as in ``results.json``.
        self.rows: list[dict] = table["rows"]
        #: Per figure: ``metric``, ``n``, ``mean``, ``iqm``, ``iqm_interval``, ``min``, ``max``.
        self.aggregates: list[dict] = table["aggregates"]
        self._table = table

    def to_dict(self) -> dict:
        """The table as ``results.json`` holds it."""
        return self._table

    def __str__(self) -> str:
        return self.markdown


def seed_table(summaries: Iterable[Union[Mapping[str, Any], PathLike]]) -> SeedTable:
    """The multi-seed table of ``summaries``: ``summary.json`` dicts (as :func:`train` returns
    them), or run folders / ``summary.json`` paths to read them from."""
    texts = []
    for s in summaries:
        if isinstance(s, Mapping):
            texts.append(json.dumps(dict(s)))
        else:
            path = Path(s)
            texts.append((path / "summary.json" if path.is_dir() else path).read_text())
    markdown, table = _seed_table(texts)
    return SeedTable(markdown, json.loads(table))
