"""python › sweep: Ray Tune sweeps of the Rust trainer — a config over training seeds and a grid
of dotted-key overrides, one Tune trial per (grid point, seed), each a function trainable that
runs :func:`pickplace_rl.train` into its own run folder and reports every evaluation through
``tune.report``. The sweep ends with the table ``pickplace experiment seeds`` ends with, built
by the same Rust code (:func:`pickplace_rl.seed_table`) from the trials' ``summary.json``.

Command line::

    python -m pickplace_rl.sweep --preset fast-2obj --seeds 0-9 \\
        [--grid agent.optimizer.learn_rate=1e-3,5e-4 ...] [--set key=value ...] \\
        [--address auto | ray://host:10001] [--out DIR] [--resume]

Function: :func:`run`. Needs Ray Tune (``pip install "./python[ray]"``). Usage statistics are
off (``RAY_USAGE_STATS_ENABLED=0``, set before Ray is imported).

Folder layout (``--out``, default ``runs/sweeps/<name>``): ``seed-<s>/`` per seed without a
grid (as ``pickplace experiment seeds``), ``<label>/seed-<s>/`` per grid point and seed with one
(as ``pickplace experiment ablation``, the label naming the point's overrides), ``results.md``
and ``results.json`` (the tables), and ``tune/`` (Tune's experiment state, for ``--resume``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence, Union

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")

from ._native import finished_run as _finished_run  # noqa: E402
from ._native import parse_seeds as _parse_seeds  # noqa: E402
from .training import (  # noqa: E402
    Overrides,
    SeedTable,
    config_toml,
    override_pairs,
    resolve_config,
    seed_table,
    toml_literal,
    train,
)

#: The folder of Tune's experiment state inside a sweep's folder.
TUNE_DIR = "tune"


def parse_seeds(text: str) -> list[int]:
    """Training seeds as ``pickplace experiment seeds --seeds`` reads them: ``0-9``,
    ``0,3,5-7`` (sorted, without repeats) — the Rust library's parser."""
    return _parse_seeds(str(text))


def _split_values(text: str) -> list[str]:
    """``v1,v2`` split at the commas outside brackets and quotes (``[32,32],[64,64]`` is two
    values)."""
    values, depth, quote, start = [], 0, None, 0
    for i, c in enumerate(text):
        if quote:
            quote = None if c == quote else quote
        elif c in "\"'":
            quote = c
        elif c == "[":
            depth += 1
        elif c == "]":
            depth -= 1
        elif c == "," and depth == 0:
            values.append(text[start:i].strip())
            start = i + 1
    values.append(text[start:].strip())
    return values


def parse_grid(items: Iterable[str]) -> dict[str, list[str]]:
    """``key=v1,v2`` items as {dotted key: [TOML texts]}."""
    grid: dict[str, list[str]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip()
        texts = _split_values(values) if sep else []
        if not key or not texts or any(not v for v in texts):
            raise ValueError(f"grid {item!r}: expected key=v1,v2,..., e.g. agent.optimizer.learn_rate=1e-3,5e-4")
        if key in grid:
            raise ValueError(f"grid key {key!r} is given twice")
        grid[key] = texts
    return grid


def label(point: Sequence[tuple[str, str]]) -> str:
    """The folder name of a grid point: ``key-value`` per override, joined by ``+``, in the
    characters a run folder's name may have (letters, digits, ``-``, ``_``, ``.``, ``+``)."""
    text = "+".join(f"{k}-{v}" for k, v in point) or "base"
    return re.sub(r"[^A-Za-z0-9._+-]", "_", text).lstrip(".")[:100] or "base"


def trial_folder(out: Path, point: Sequence[tuple[str, str]], seed: int, grid: bool) -> Path:
    """Where the run of ``point`` and ``seed`` goes: ``out/seed-<s>`` without a grid (as
    ``pickplace experiment seeds``), ``out/<label>/seed-<s>`` with one (as ``ablation``)."""
    return (out / label(point) if grid else out) / f"seed-{seed}"


def _seed_text(seeds: Sequence[int]) -> str:
    """``0–9`` for a contiguous list, else the list (as ``pickplace experiment seeds``)."""
    if len(seeds) > 1 and seeds[-1] - seeds[0] + 1 == len(seeds):
        return f"{seeds[0]}–{seeds[-1]}"
    return ", ".join(str(s) for s in seeds)


class SweepIncomplete(RuntimeError):
    """A sweep ended before all its trials finished (interrupted, or a trial failed); its
    folder holds what finished, and ``resume=True`` (``--resume``) continues it. ``failed``
    counts the trials that raised."""

    def __init__(self, message: str, failed: int):
        super().__init__(message)
        self.failed = failed


def _finished(root: Path, config: dict, holdout: int) -> Optional[dict]:
    """The summary of a run of exactly ``config`` that ran to its end in ``root`` (not
    interrupted, its held-out evaluation over ``holdout`` starts), if there is one: the Rust
    library's definition (``RunFolder::finished_run_of``), the one ``pickplace experiment``
    reads runs back by."""
    return _finished_run(str(root), config, int(holdout))


def pickplace_run(trial: dict) -> None:
    """One Tune trial: the run of the sweep's config with this trial's seed and grid point,
    into its run folder, every evaluation reported; the last report carries ``summary.json``
    (as text, so a driver on another machine builds the table without the files)."""
    from ray import tune

    spec = trial["spec"]
    point = [tuple(p) for p in trial["point"]]
    seed = trial["seed"]
    root = trial_folder(Path(spec["out"]), point, seed, spec["grid"])
    config = resolve_config(
        spec["preset"],
        spec["config"],
        overrides=list(spec["overrides"]) + point,
        seed=seed,
        episodes=spec["episodes"],
    )
    summary = _finished(root, config, spec["holdout"])
    if summary is None:
        summary = train(
            config=config,
            out=root,
            force=True,
            holdout=spec["holdout"],
            callback=lambda record: tune.report(dict(record, final=False)),
        )
    last = summary.get("last_evaluation") or {}
    holdout = summary.get("holdout") or {}
    tune.report(
        dict(
            last,
            final=True,
            episodes=summary["episodes"],
            total_steps=summary["total_steps"],
            holdout_success_rate=holdout.get("success_rate", float("nan")),
            holdout_mean_steps=holdout.get("mean_steps", float("nan")),
            summary_json=json.dumps(dict(summary)),
        )
    )


@dataclass
class SweepResult:
    """A finished sweep: its folder, one :class:`~pickplace_rl.SeedTable` per grid point
    (by label; ``"base"`` without a grid), the markdown of ``results.md`` and Tune's
    ``ResultGrid``."""

    out: Path
    tables: dict[str, SeedTable]
    markdown: str
    result_grid: Any = field(repr=False)
    #: Per label, per seed: the trial's ``summary.json`` as its final report carried it.
    summaries: dict[str, dict[int, dict]] = field(repr=False, default_factory=dict)


def _grid_points(grid: Mapping[str, Sequence[Any]]) -> list[list[tuple[str, str]]]:
    keys = list(grid)
    texts = [[toml_literal(v) for v in grid[k]] for k in keys]
    for k, vs in zip(keys, texts):
        if not vs:
            raise ValueError(f"grid key {k!r} has no values")
    return [list(zip(keys, combo)) for combo in itertools.product(*texts)]


def run(
    preset: Optional[str] = None,
    *,
    config: Optional[Mapping[str, Any]] = None,
    seeds: Union[str, Iterable[int]] = "0-9",
    grid: Optional[Mapping[str, Sequence[Any]]] = None,
    overrides: Optional[Overrides] = None,
    episodes: Optional[int] = None,
    holdout: int = 1000,
    out: Optional[Union[str, Path]] = None,
    address: Optional[str] = None,
    num_cpus: Optional[int] = None,
    cpus_per_trial: float = 1,
    resume: bool = False,
    verbose: int = 1,
    command: Optional[str] = None,
) -> SweepResult:
    """Sweeps ``preset`` (or the nested dict ``config``, with ``overrides`` applied) over the
    training ``seeds`` (``"0-9"`` or a list) and every combination of the ``grid`` (``{dotted
    key: [values]}``; strings are read as TOML, as on the command line) on Ray Tune, one trial
    per (grid point, seed) with ``cpus_per_trial`` CPUs, and writes ``results.md`` and
    ``results.json`` into ``out`` (default ``runs/sweeps/<name>``).

    ``address``: ``None`` starts a local Ray with ``num_cpus`` (default: this machine's) and
    stops it afterwards, unless Ray is already initialised in this process (then it is used as
    it is); ``"auto"`` joins the cluster started on this machine with ``ray start --head``;
    ``"ray://host:10001"`` a remote cluster through Ray Client (its nodes need this package,
    and ``out`` must be a path they can write: the run folders are written where the trials
    run).

    ``resume=True`` continues the interrupted sweep in ``out`` (``Tuner.restore``): finished
    trials are kept, unfinished ones run again from the start of their run. A run already
    finished in its folder with the same config is read back, never trained again.

    A bad preset, seed list, grid key or value raises ``ValueError`` before Ray starts.
    """
    seed_list = parse_seeds(seeds) if isinstance(seeds, str) else sorted({int(s) for s in seeds})
    if not seed_list:
        raise ValueError("seeds: give at least one training seed")
    base_overrides = override_pairs(overrides)
    points = _grid_points(grid or {})
    has_grid = bool(grid)
    # Every trial's config checked before Ray starts: a typo fails in a second, not a trial.
    # (The seed and the grid never change the name.)
    for point in points:
        name = resolve_config(
            preset, config, overrides=base_overrides + point, seed=seed_list[0], episodes=episodes
        )["name"]
    labels = [label(p) for p in points]
    if len(set(labels)) != len(labels):
        raise ValueError(f"grid points share a folder name: {labels}")
    out_dir = Path(out if out is not None else Path("runs") / "sweeps" / name).absolute()
    tune_dir = out_dir / TUNE_DIR

    try:
        import ray
        from ray import tune
    except ImportError as e:
        raise ImportError(
            f"sweeps need Ray Tune, an extra of this package: pip install './python[ray]' ({e})"
        ) from e

    started = False
    if not ray.is_initialized():
        init: dict[str, Any] = dict(include_dashboard=False, logging_level="WARNING")
        if address is None:
            # "local": a new Ray instance even when `ray start` runs one here (plain
            # `ray.init()` would join that one).
            init.update(address="local", num_cpus=num_cpus or _machine_cpus())
        else:
            init["address"] = address
        ray.init(**init)
        started = True
    try:
        trainable = tune.with_resources(pickplace_run, {"cpu": cpus_per_trial})
        if resume:
            if not tune.Tuner.can_restore(str(tune_dir)):
                raise ValueError(f"resume: {tune_dir} holds no sweep to resume")
            tuner = tune.Tuner.restore(str(tune_dir), trainable=trainable, resume_errored=True)
        else:
            if tune_dir.exists():
                raise ValueError(
                    f"out = {str(out_dir)!r} already holds a sweep ({TUNE_DIR}/): resume it "
                    "(--resume, resume=True) or give another folder"
                )
            spec = dict(
                preset=preset,
                config=dict(config) if config is not None else None,
                overrides=base_overrides,
                episodes=episodes,
                holdout=holdout,
                out=str(out_dir),
                grid=has_grid,
            )
            tuner = tune.Tuner(
                trainable,
                param_space=dict(
                    spec=spec,
                    point=tune.grid_search(points),
                    seed=tune.grid_search(seed_list),
                ),
                tune_config=tune.TuneConfig(
                    trial_dirname_creator=lambda t: f"{label(t.config['point'])}-seed-{t.config['seed']}"
                ),
                run_config=tune.RunConfig(
                    name=TUNE_DIR, storage_path=str(out_dir), verbose=verbose
                ),
            )
        results = tuner.fit()
    finally:
        if started:
            ray.shutdown()
    unfinished = [r for r in results if r.error is not None or not (r.metrics or {}).get("final")]
    if unfinished:
        # (A trial that never started has no config in the result grid: its folder names it.)
        detail = "; ".join(
            f"{Path(r.path).name}: " + (f"failed: {r.error}" if r.error is not None else "not finished")
            for r in unfinished
        )
        raise SweepIncomplete(
            f"{len(unfinished)} of {len(results)} trials did not finish ({detail}); the finished "
            f"runs are in {out_dir}: resume it with --resume (resume=True)",
            failed=sum(r.error is not None for r in unfinished),
        )
    return _tables(out_dir, results, command or _command(preset, seeds, grid, overrides))


def _tables(out_dir: Path, results: Any, command: str) -> SweepResult:
    """The tables of the trials' summaries (from their final reports), one per grid point, as
    ``pickplace experiment seeds`` (no grid) or ``ablation`` (a grid) writes them."""
    by_label: dict[str, dict[int, dict]] = {}
    spec = None
    for r in results:
        spec = r.config["spec"]
        metrics = r.metrics or {}
        by_label.setdefault(label([tuple(p) for p in r.config["point"]]), {})[r.config["seed"]] = json.loads(
            metrics["summary_json"]
        )
    tables = {lab: seed_table([s[k] for k in sorted(s)]) for lab, s in by_label.items()}
    first = next(iter(by_label.values()))
    any_summary = next(iter(first.values()))
    seeds = sorted(first)
    text = (
        f"`{any_summary['name']}` over training seeds {_seed_text(seeds)} (`{command}`); held-out success "
        f"and mean steps on {spec['holdout']:,} held-out starts, failures counted at the step limit:\n\n"
    )
    if spec["grid"]:
        text += "".join(f"### {lab}\n\n{tables[lab].markdown}\n" for lab in sorted(tables))
        json_value: Any = {lab: tables[lab].to_dict() for lab in sorted(tables)}
    else:
        text += tables["base"].markdown
        json_value = tables["base"].to_dict()
    out_dir.mkdir(parents=True, exist_ok=True)
    _write(out_dir / "results.md", text)
    _write(out_dir / "results.json", json.dumps(json_value, indent=2))
    return SweepResult(out_dir, tables, text, results, by_label)


def _machine_cpus() -> int:
    """The CPUs this process may run on (its affinity where the OS says, else the count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _command(preset, seeds, grid, overrides) -> str:
    words = ["pickplace_rl.sweep.run(", f"preset={preset!r}", f", seeds={seeds!r}"]
    if grid:
        words.append(f", grid={dict(grid)!r}")
    if overrides:
        words.append(f", overrides={overrides!r}")
    return "".join(words) + ")"


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m pickplace_rl.sweep",
        description="Sweep a config over training seeds and a grid on Ray Tune; ends with the "
        "table of `pickplace experiment seeds` (mean, IQM [95 % bootstrap interval], min, max).",
        epilog="Examples: python -m pickplace_rl.sweep --preset fast-2obj --seeds 0-9; "
        "... --grid agent.optimizer.learn_rate=1e-3,5e-4 --address auto",
    )
    parser.add_argument("--preset", required=True, help="a built-in preset (pickplace_rl.presets())")
    parser.add_argument("--seeds", default="0-9", help="training seeds, e.g. 0-9 or 0,3,5-7 [0-9]")
    parser.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="a dotted config key and its values (TOML), e.g. agent.optimizer.learn_rate=1e-3,5e-4; "
        "several --grid sweep every combination",
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="a dotted-key override of every trial"
    )
    parser.add_argument("--episodes", type=int, help="override training.max_episodes")
    parser.add_argument("--holdout", type=int, default=1000, help="held-out episodes per run [1000]")
    parser.add_argument("--out", help="the sweep's folder [runs/sweeps/<name>]")
    parser.add_argument(
        "--address",
        help="a Ray cluster: auto (started here with `ray start --head`) or ray://host:10001; "
        "none: a local Ray with this machine's CPUs",
    )
    parser.add_argument("--num-cpus", type=int, help="CPUs of the local Ray [this machine's]")
    parser.add_argument("--cpus-per-trial", type=float, default=1, help="CPUs per trial [1]")
    parser.add_argument("--resume", action="store_true", help="continue the interrupted sweep in --out")
    parser.add_argument("--quiet", action="store_true", help="no Tune progress table")
    args = parser.parse_args(argv)
    command = "python -m pickplace_rl.sweep " + " ".join(
        a if re.fullmatch(r"[\w.,=:/+@%-]+", a) else repr(a) for a in (sys.argv[1:] if argv is None else argv)
    )
    start = time.monotonic()
    try:
        result = run(
            args.preset,
            seeds=args.seeds,
            grid=parse_grid(args.grid),
            overrides=args.set,
            episodes=args.episodes,
            holdout=args.holdout,
            out=args.out,
            address=args.address,
            num_cpus=args.num_cpus,
            cpus_per_trial=args.cpus_per_trial,
            resume=args.resume,
            verbose=0 if args.quiet else 1,
            command=command,
        )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except SweepIncomplete as e:
        print(f"error: {e}", file=sys.stderr)
        return 1 if e.failed else 130
    print(result.markdown)
    print(f"sweep folder: {result.out} ({time.monotonic() - start:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
