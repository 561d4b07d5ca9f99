"""python › tests: the Rust trainer from Python — the same run folder as ``pickplace train``,
the callback per evaluation, stopping (callback, exception, Ctrl-C), the GIL released, and bad
configs as ValueError naming the field."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

import pickplace_rl
from pickplace_rl import resolve_config, train

# Columns of episodes.csv that differ between identical runs (wall clock).
WALL = {"wall_seconds"}
# Fields of summary.json that differ between identical runs.
TIMING = {"wall_seconds", "update_seconds", "mean_update_us", "env_steps_per_second", "wall_over_update_time"}


def rows(path: Path, drop: set[str] = frozenset()) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def untimed(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in TIMING}


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory, pickplace_bin) -> Path:
    """``pickplace train --preset fast-1obj --seed 3`` (the golden test's run)."""
    out = tmp_path_factory.mktemp("cli") / "run"
    subprocess.run(
        [str(pickplace_bin), "train", "--preset", "fast-1obj", "--seed", "3", "--out", str(out), "--quiet"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    return out


def test_train_writes_the_cli_run_folder(tmp_path, cli_run):
    records = []
    summary = train("fast-1obj", seed=3, out=tmp_path / "run", callback=records.append)
    root = tmp_path / "run"
    assert summary.run_dir == root
    # The returned dict is summary.json.
    assert summary == json.loads((root / "summary.json").read_text())
    # The same files as the CLI's run, the same records (but for wall times), the same agent
    # to the byte (weights, metadata and checksum).
    listing = lambda d: sorted(str(p.relative_to(d)) for p in d.rglob("*"))  # noqa: E731
    assert listing(root) == listing(cli_run)
    for name in ["config.toml", "run.json", "agent/agent.safetensors", "agent-final/agent.safetensors"]:
        assert (root / name).read_bytes() == (cli_run / name).read_bytes(), name
    assert rows(root / "episodes.csv", WALL) == rows(cli_run / "episodes.csv", WALL)
    assert rows(root / "evaluations.csv") == rows(cli_run / "evaluations.csv")
    cli_summary = json.loads((cli_run / "summary.json").read_text())
    assert untimed(summary) == untimed(cli_summary)
    # fast-1obj stops once the evaluator solves all its starts; the held-out starts too.
    assert summary["stop"] == {"kind": "criterion", "criterion": "success-rate", "value": 1.0}
    assert summary["holdout"]["success_rate"] == 1.0
    # One callback per evaluations.csv row, with its values.
    expected = [
        {k: (int(v) if k in ("episode", "total_steps") else float(v)) for k, v in r.items()}
        for r in rows(root / "evaluations.csv")
    ]
    assert records == expected
    assert records[-1] == summary["last_evaluation"]


def test_a_config_dict_trains_as_its_preset(tmp_path):
    """The resolved config of a preset, passed back as a dict, is the same run."""
    config = resolve_config("fast-1obj", seed=5)
    assert config["name"] == "fast-1obj" and config["seed"] == 5
    assert config["env"] == {
        "bits": 10,
        "encoding": "one-hot",
        "kind": "pick-place",
        "locations": 3,
        "objects": 1,
        "reward": "shaped",
    }
    a = train(config=config, out=tmp_path / "a", holdout=0)
    b = train("fast-1obj", seed=5, out=tmp_path / "b", holdout=0)
    assert (tmp_path / "a" / "config.toml").read_text() == (tmp_path / "b" / "config.toml").read_text()
    assert rows(tmp_path / "a" / "episodes.csv", WALL) == rows(tmp_path / "b" / "episodes.csv", WALL)
    assert untimed(a) == untimed(b)
    assert a["holdout"] is None
    # A changed field changes the run; config.toml records it.
    config["agent"]["optimizer"]["learn_rate"] = 5e-4
    config["name"] = "lr"
    c = train(config=config, out=tmp_path / "c", holdout=0, episodes=30)
    assert "learn_rate = 0.0005" in (tmp_path / "c" / "config.toml").read_text()
    assert c["name"] == "lr" and c["episodes"] <= 30


def test_evaluation_threads_change_nothing(tmp_path):
    """Greedy evaluations over 1 and 2 threads: the same records, evaluations and agent."""
    runs = [
        train("fast-2obj", episodes=40, out=tmp_path / f"t{t}", holdout=200, threads=t) for t in (1, 2)
    ]
    for name in ("episodes.csv", "evaluations.csv"):
        assert rows(tmp_path / "t1" / name, WALL) == rows(tmp_path / "t2" / name, WALL)
    assert (tmp_path / "t1" / "agent" / "agent.safetensors").read_bytes() == (
        tmp_path / "t2" / "agent" / "agent.safetensors"
    ).read_bytes()
    assert runs[0]["holdout"] == runs[1]["holdout"]


def test_a_callback_returning_false_stops_at_the_episode_boundary(tmp_path):
    seen = []

    def once(record):
        seen.append(record)
        return False

    summary = train("fast-2obj", seed=0, out=tmp_path / "run", callback=once, holdout=10)
    # fast-2obj evaluates every 25 episodes: the first evaluation stops the run after its
    # episode, which the evaluation followed.
    assert len(seen) == 1 and seen[0]["episode"] == 25
    assert summary["stop"] == {"kind": "interrupted"}
    assert summary["episodes"] == 25
    assert json.loads((tmp_path / "run" / "summary.json").read_text()) == summary
    assert pickplace_rl.load_agent(tmp_path / "run" / "agent-final").episode == 25


def test_a_raising_callback_stops_cleanly_and_raises_again(tmp_path):
    class Boom(Exception):
        pass

    boom = Boom("from the callback")

    def raising(record):
        raise boom

    with pytest.raises(Boom) as caught:
        train("fast-2obj", seed=0, out=tmp_path / "run", callback=raising, holdout=10)
    assert caught.value is boom
    # The run folder is complete: the run ended as an interrupt after the evaluation's episode.
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["stop"] == {"kind": "interrupted"} and summary["episodes"] == 25
    assert len(rows(tmp_path / "run" / "episodes.csv")) == 25


def test_the_gil_is_released_while_training(tmp_path):
    """A Python thread keeps running while the trainer trains: with the GIL held it could run
    only at the signal checks (every 100 ms)."""
    counts = [0]
    done = threading.Event()

    def count():
        while not done.is_set():
            counts[0] += 1

    thread = threading.Thread(target=count)
    thread.start()
    try:
        # 40 episodes of fast-2obj without an evaluator: about a second.
        config = resolve_config("fast-2obj", seed=1, episodes=40)
        config["training"]["stop_training_criteria"] = "none"
        config["evaluator"] = None
        start = counts[0]
        summary = train(config=config, out=tmp_path / "run", holdout=0)
        during = counts[0] - start
    finally:
        done.set()
        thread.join()
    assert summary["episodes"] == 40
    # By measurement the thread counts about a million times a second; a held GIL would leave
    # it a few thousand (a 5 ms switch interval at each signal check).
    print("counted", during, "times while training")
    assert during > 100_000, during


def test_ctrl_c_stops_at_the_episode_boundary(tmp_path):
    """SIGINT to a Python process training: KeyboardInterrupt, raised after the run folder has
    been completed with the run ended as an interrupt."""
    out = tmp_path / "run"
    script = textwrap.dedent(
        f"""
        import sys, pickplace_rl
        def started(record):
            print("evaluated", record["episode"], flush=True)
        config = pickplace_rl.resolve_config("fast-2obj", seed=0, episodes=100000)
        config["training"]["stop_training_criteria"] = "none"
        try:
            pickplace_rl.train(config=config, out={str(out)!r}, holdout=0, callback=started)
        except KeyboardInterrupt:
            print("KeyboardInterrupt", flush=True)
            sys.exit(3)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("evaluated")
        proc.send_signal(signal.SIGINT)
        out_text, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 3 and "KeyboardInterrupt" in out_text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stop"] == {"kind": "interrupted"}
    assert 25 <= summary["episodes"] < 100000
    assert len(rows(out / "episodes.csv")) == summary["episodes"]


def test_the_default_folder_is_runs_name_then_numbered(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a = train("fast-1obj", holdout=0)
    b = train("fast-1obj", holdout=0)
    assert a.run_dir == Path("runs/fast-1obj") and b.run_dir == Path("runs/fast-1obj-2")
    assert (tmp_path / "runs" / "fast-1obj-2" / "summary.json").is_file()


def test_an_existing_run_is_refused_unless_forced(tmp_path):
    out = tmp_path / "run"
    train("fast-1obj", out=out, holdout=0)
    with pytest.raises(ValueError, match="already holds a run; give another folder, or force=True"):
        train("fast-1obj", out=out, holdout=0)
    (out / "saved").mkdir()
    summary = train("fast-1obj", seed=1, out=out, holdout=0, force=True)
    assert summary["seed"] == 1 and not (out / "saved").exists()
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty and holds no run"):
        train("fast-1obj", out=other, force=True)
    assert (other / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize(
    "kwargs,error,message",
    [
        (dict(preset="nope"), ValueError, 'unknown preset "nope": expected one of .*fast-1obj'),
        (dict(), ValueError, "give preset .* or config"),
        (dict(preset="fast-1obj", config={}), ValueError, "not both"),
        (
            dict(config={"agent": {"optimizer": {"lear_rate": 1e-3}}}),
            ValueError,
            "unknown field `lear_rate`.* in `agent.optimizer`",
        ),
        (
            dict(config={"agent": {"optimizer": {"learn_rate": -1.0}}}),
            ValueError,
            "config field agent.optimizer.learn_rate = -1 is invalid",
        ),
        (dict(config={"env": {"reward": "dense"}}), ValueError, "unknown variant `dense`.* in `env.reward`"),
        (dict(config={"env": {"objects": "two"}}), ValueError, 'invalid type: string "two".* in `env.objects`'),
        (dict(config={"env": {"objects": 2, "locations": 2}}), ValueError, "locations"),
        (dict(config={"training": {"max_episodes": 2**70}}), ValueError, "training.max_episodes = 1180591620717411303424"),
        (dict(config={"name": "../escape"}), ValueError, 'config field name = "../escape" is invalid'),
        (dict(config={"agent": {"hidden": [64, None]}}), ValueError, r"agent.hidden\[1\] is None"),
        (dict(config={"env": {"objects": {1, 2}}}), TypeError, "env.objects = {1, 2} is a set"),
        (dict(config=[("env", {})]), TypeError, "config must be a dict"),
        (dict(preset="fast-1obj", seed=-1), ValueError, "seed = -1 is invalid"),
        (dict(preset="fast-1obj", episodes=0), ValueError, "episodes = 0 is invalid"),
        (dict(preset="fast-1obj", holdout=-1), ValueError, "holdout = -1 is invalid"),
        (dict(preset="fast-1obj", callback=3), TypeError, "callback must be callable"),
        (dict(preset="fast-1obj", threads=0), ValueError, "threads = 0 is invalid"),
        (dict(preset="fast-1obj", seed=1.5), TypeError, "seed must be an integer"),
    ],
)
def test_bad_arguments_name_the_value(tmp_path, kwargs, error, message):
    with pytest.raises(error, match=message):
        train(out=tmp_path / "run", **kwargs)
    # Nothing was trained.
    assert not (tmp_path / "run").exists()


def test_numpy_values_and_none_in_a_config(tmp_path):
    import numpy as np

    config = resolve_config(
        config={
            "env": {"objects": np.int64(1), "locations": 3},
            "agent": {"optimizer": {"learn_rate": np.float32(0.5)}},
            "evaluator": None,
        }
    )
    assert config["env"]["objects"] == 1
    assert config["agent"]["optimizer"]["learn_rate"] == 0.5
    assert "evaluator" not in config
    assert pickplace_rl.presets()[:2] == ["lesson-1obj-dqn", "lesson-1obj-her"]
    assert 'name = "fast-1obj"' in pickplace_rl.config_toml("fast-1obj")
