"""python › bench: throughput of the Python front, as medians of timed blocks and ratios.

    python python/bench.py [--repeats 7] [--num-envs 1024] [--objects 2 --locations 6]
                           [--pickplace target/release/pickplace] [--json]

Figures (uniformly random actions, the same for every contender; episodes reset when they end):

- single env: ``pickplace_rl.PickPlaceEnv.step`` against ``PurePickPlaceEnv``, a plain
  pure-Python Gymnasium implementation of the lesson's code (python/tests/lesson_reference.py),
  both used directly (no ``gymnasium.make`` wrappers);
- vector env: ``PickPlaceVectorEnv`` with ``--num-envs`` sub-environments against
  ``gymnasium.vector.SyncVectorEnv`` over the pure-Python env;
- env steps/s from Python against the Rust-only figure of ``pickplace bench`` (a bare
  ``PickPlace::step`` loop: no observation, mask or info).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from gymnasium.vector import SyncVectorEnv

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "tests"))

from lesson_reference import PurePickPlaceEnv  # noqa: E402

import pickplace_rl  # noqa: E402


def median_rate(repeats: int, items: int, block) -> float:
    """Median items per second over ``repeats`` runs of ``block`` (which does ``items``)."""
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        block()
        rates.append(items / (time.perf_counter() - t))
    return statistics.median(rates)


def single_env_rate(env, actions: np.ndarray, repeats: int) -> float:
    env.reset(seed=0)
    acts = actions.tolist()

    def block():
        step, reset = env.step, env.reset
        for a in acts:
            _, _, terminated, truncated, _ = step(a)
            if terminated or truncated:
                reset()

    return median_rate(repeats, len(acts), block)


def vector_env_rate(env, actions: np.ndarray, calls: int, repeats: int) -> float:
    env.reset(seed=0)
    pool = len(actions)

    def block():
        step = env.step
        for i in range(calls):
            step(actions[i % pool])

    return median_rate(repeats, calls * env.num_envs, block)


def rust_rate(binary: Path, task: str) -> float | None:
    if not binary.exists():
        return None
    out = subprocess.run(
        [str(binary), "bench", "--json", "--repeats", "3"], capture_output=True, text=True, check=True
    )
    figures = dict(json.loads(out.stdout)["env_steps_per_second"])
    return figures.get(task)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--objects", type=int, default=2)
    parser.add_argument("--locations", type=int, default=6)
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--single-steps", type=int, default=100_000)
    parser.add_argument("--pickplace", type=Path, default=HERE.parent / "target" / "release" / "pickplace")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    n, m, k = args.objects, args.locations, args.num_envs
    kw = dict(objects=n, locations=m, max_steps=45)
    rng = np.random.default_rng(0)
    actions = rng.integers(m + 2, size=args.single_steps)

    rust_single = single_env_rate(pickplace_rl.PickPlaceEnv(**kw), actions, args.repeats)
    rust_single_hot = single_env_rate(
        pickplace_rl.PickPlaceEnv(observation="one-hot", **kw), actions, args.repeats
    )
    pure_single = single_env_rate(PurePickPlaceEnv(**kw), actions[: args.single_steps // 5], args.repeats)

    batches = rng.integers(m + 2, size=(64, k))
    vec = pickplace_rl.PickPlaceVectorEnv(k, **kw)
    vec_rate = vector_env_rate(vec, batches, 2000, args.repeats)
    vec_nocopy = vector_env_rate(pickplace_rl.PickPlaceVectorEnv(k, copy=False, **kw), batches, 2000, args.repeats)
    vec_hot = vector_env_rate(
        pickplace_rl.PickPlaceVectorEnv(k, observation="one-hot", **kw), batches, 2000, args.repeats
    )
    sync = SyncVectorEnv([lambda: PurePickPlaceEnv(**kw) for _ in range(k)])
    sync_rate = vector_env_rate(sync, batches, 20, args.repeats)
    rust_only = rust_rate(args.pickplace, f"({n},{m})")

    figures = {
        "task": [n, m],
        "repeats": args.repeats,
        "single_env_steps_per_s": rust_single,
        "single_env_one_hot_steps_per_s": rust_single_hot,
        "pure_python_env_steps_per_s": pure_single,
        "single_env_ratio": rust_single / pure_single,
        "num_envs": k,
        "vector_env_steps_per_s": vec_rate,
        "vector_env_no_copy_steps_per_s": vec_nocopy,
        "vector_env_one_hot_steps_per_s": vec_hot,
        "sync_vector_env_pure_python_steps_per_s": sync_rate,
        "vector_env_ratio": vec_rate / sync_rate,
        "rust_only_steps_per_s": rust_only,
        "cpus": os.cpu_count(),
    }
    if args.json:
        print(json.dumps(figures))
        return
    f = figures
    print(f"task ({n},{m}), medians of {args.repeats} blocks, uniformly random actions")
    print(f"single env (Rust, state obs)         {f['single_env_steps_per_s']:>14,.0f} steps/s")
    print(f"single env (Rust, one-hot obs)       {f['single_env_one_hot_steps_per_s']:>14,.0f} steps/s")
    print(f"single env (pure Python)             {f['pure_python_env_steps_per_s']:>14,.0f} steps/s")
    print(f"  ratio                              {f['single_env_ratio']:>14.1f} x")
    print(f"vector env, {k} sub-envs             {f['vector_env_steps_per_s']:>14,.0f} steps/s")
    print(f"vector env, copy=False               {f['vector_env_no_copy_steps_per_s']:>14,.0f} steps/s")
    print(f"vector env, one-hot obs              {f['vector_env_one_hot_steps_per_s']:>14,.0f} steps/s")
    print(f"SyncVectorEnv over pure Python       {f['sync_vector_env_pure_python_steps_per_s']:>14,.0f} steps/s")
    print(f"  ratio                              {f['vector_env_ratio']:>14.1f} x")
    if rust_only is not None:
        print(f"Rust only (pickplace bench)          {rust_only:>14,.0f} steps/s")
        print(f"  single env from Python / Rust      {rust_single / rust_only:>14.4f}")
        print(f"  vector env from Python / Rust      {vec_rate / rust_only:>14.4f}")
    else:
        print(f"Rust only: {args.pickplace} not found (cargo build --release)")


if __name__ == "__main__":
    main()
