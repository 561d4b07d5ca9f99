"""python › tests: Ray Tune sweeps — a two-trial sweep of fast-1obj on a local Ray whose table
is the one ``pickplace experiment seeds`` builds from the trials' ``summary.json`` (the CLI reads
the sweep's folders back and prints the same table), a grid whose folders ``pickplace
experiment ablation`` reads back, every evaluation reported to Tune, and ``resume`` of a sweep.
Skipped only when Ray cannot be imported, and never under ``PICKPLACE_REQUIRE_RAY=1``
(``scripts/test.sh`` installs Ray and sets it)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

import pickplace_rl
from pickplace_rl import sweep

# Parsing and checks that come before Ray starts need no Ray.


def test_seed_lists_and_grids_parse_as_the_cli_reads_them():
    assert sweep.parse_seeds("0-3") == [0, 1, 2, 3]
    assert sweep.parse_seeds("5,1-2,2") == [1, 2, 5]
    for bad in ["", "3-1", "a", "1-", "0-99999", "-1"]:
        with pytest.raises(ValueError, match="expected seeds such as 0-9"):
            sweep.parse_seeds(bad)
    assert sweep.parse_grid(["agent.optimizer.learn_rate=1e-3,5e-4", "agent.hidden=[32,32],[64, 64]"]) == {
        "agent.optimizer.learn_rate": ["1e-3", "5e-4"],
        "agent.hidden": ["[32,32]", "[64, 64]"],
    }
    for bad in ["novalue", "=1,2", "k=", "k=1,,2"]:
        with pytest.raises(ValueError, match="expected key=v1,v2"):
            sweep.parse_grid([bad])
    with pytest.raises(ValueError, match="given twice"):
        sweep.parse_grid(["a.b=1", "a.b=2"])
    assert sweep.label([("agent.optimizer.learn_rate", "1e-3"), ("agent.hidden", "[32, 32]")]) == (
        "agent.optimizer.learn_rate-1e-3+agent.hidden-_32__32_"
    )
    assert sweep.label([]) == "base"


@pytest.mark.parametrize(
    "kwargs,message",
    [
        (dict(preset="nope"), 'unknown preset "nope"'),
        (dict(preset="fast-1obj", grid={"agent.optimizer.lear_rate": [1e-3]}), "lear_rate"),
        (dict(preset="fast-1obj", grid={"agent.optimizer.learn_rate": [-1.0]}), "agent.optimizer.learn_rate = -1"),
        (dict(preset="fast-1obj", grid={"agent.optimizer.learn_rate": []}), "has no values"),
        (dict(preset="fast-1obj", seeds="9-1"), "expected seeds"),
        (dict(preset="fast-1obj", overrides=["nokey"]), "expected key=value"),
    ],
)
def test_a_bad_sweep_is_refused_before_ray_starts(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        sweep.run(out=tmp_path / "sweep", **kwargs)
    assert not (tmp_path / "sweep").exists()


def test_a_trial_reads_back_only_a_run_of_its_config_that_ran_to_its_end(tmp_path):
    """What a restarted trial keeps: the run of exactly its config, not interrupted."""
    config = pickplace_rl.resolve_config("fast-1obj", seed=2)
    summary = pickplace_rl.train(config=config, out=tmp_path / "done", holdout=0)
    assert sweep._finished(tmp_path / "done", config, 0) == summary
    assert sweep._finished(tmp_path / "done", config, 1000) is None, "another held-out count"
    other = pickplace_rl.resolve_config("fast-1obj", seed=3)
    assert sweep._finished(tmp_path / "done", other, 0) is None
    pickplace_rl.train(config=config, out=tmp_path / "stopped", holdout=0, callback=lambda r: False)
    assert sweep._finished(tmp_path / "stopped", config, 0) is None
    assert sweep._finished(tmp_path / "missing", config, 0) is None


# The sweeps themselves.

if os.environ.get("PICKPLACE_REQUIRE_RAY"):  # scripts/test.sh: Ray is installed, never skip
    import ray
else:
    ray = pytest.importorskip("ray", reason="Ray Tune is an extra: pip install './python[ray]'")


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module (two CPUs: two trials at once); sweeps use it as it is."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="WARNING")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def two_trials(local_ray, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "fast-1obj"
    result = sweep.run("fast-1obj", seeds="0-1", out=out, verbose=0)
    return out, result


def summaries(out: Path, folders: list[str]) -> list[dict]:
    return [json.loads((out / f / "summary.json").read_text()) for f in folders]


def test_a_two_trial_sweep_ends_with_the_table_of_its_summaries(two_trials, pickplace_bin):
    out, result = two_trials
    files = summaries(out, ["seed-0", "seed-1"])
    table = result.tables["base"]
    # Its rows are the trials' summary.json, field for field.
    assert [r["seed"] for r in table.rows] == [0, 1]
    for row, s in zip(table.rows, files):
        assert row == {
            "name": "fast-1obj",
            "seed": s["seed"],
            "success_rate": s["holdout"]["success_rate"],
            "mean_steps": s["holdout"]["mean_steps"],
            "optimality_gap": s["holdout"]["optimality_gap"],
            "env_steps": s["total_steps"],
            "episodes": s["episodes"],
            "wall_seconds": s["wall_seconds"],
            "stop": s["stop"]["kind"],
        }
    # The summaries the trials reported are the files.
    assert result.summaries["base"] == {0: files[0], 1: files[1]}
    # The table is the Rust one of those summaries, written as results.md / results.json.
    assert table.markdown == pickplace_rl.seed_table([out / "seed-0", out / "seed-1"]).markdown
    assert table.markdown in (out / "results.md").read_text()
    assert json.loads((out / "results.json").read_text()) == table.to_dict()
    names = [a["metric"] for a in table.aggregates]
    assert names[:2] == ["held-out success (%)", "mean steps"]
    assert table.aggregates[0]["n"] == 2 and table.aggregates[0]["min"] == 1.0
    # `pickplace experiment seeds` over the same folder reads both runs back (same configs) and
    # prints the same table, wall times included.
    cli = subprocess.run(
        [str(pickplace_bin), "experiment", "seeds", "--preset", "fast-1obj", "--seeds", "0-1", "--out", str(out)],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    assert cli.stderr.count("finished before, read back") == 2, cli.stderr
    assert table.markdown in cli.stdout
    assert json.loads((out / "results.json").read_text()) == table.to_dict()


def test_every_evaluation_reaches_tune(two_trials):
    out, result = two_trials
    for r in result.result_grid:
        seed = r.config["seed"]
        evaluations = (out / f"seed-{seed}" / "evaluations.csv").read_text().splitlines()[1:]
        frame = r.metrics_dataframe
        # One report per evaluations.csv row, then the final one.
        assert len(frame) == len(evaluations) + 1
        assert list(frame["final"]) == [False] * len(evaluations) + [True]
        assert [int(e.split(",")[0]) for e in evaluations] == list(frame["episode"][:-1])
        assert r.metrics["holdout_success_rate"] == 1.0


def test_a_finished_sweep_resumes_without_training_again(two_trials):
    out, result = two_trials
    before = {p: p.stat().st_mtime_ns for p in out.glob("seed-*/summary.json")}
    with pytest.raises(ValueError, match="already holds a sweep"):
        sweep.run("fast-1obj", seeds="0-1", out=out, verbose=0)
    again = sweep.run("fast-1obj", seeds="0-1", out=out, resume=True, verbose=0)
    assert {p: p.stat().st_mtime_ns for p in out.glob("seed-*/summary.json")} == before
    assert again.tables["base"].markdown == result.tables["base"].markdown
    with pytest.raises(ValueError, match="holds no sweep to resume"):
        sweep.run("fast-1obj", seeds="0-1", out=out / "elsewhere", resume=True, verbose=0)


def test_a_grid_sweeps_every_point_into_the_ablation_layout(local_ray, tmp_path, pickplace_bin):
    out = tmp_path / "grid"
    result = sweep.run(
        "fast-1obj",
        seeds=[4],
        grid={"agent.optimizer.learn_rate": ["1e-3", 5e-4]},
        out=out,
        verbose=0,
    )
    labels = ["agent.optimizer.learn_rate-1e-3", "agent.optimizer.learn_rate-0.0005"]
    assert sorted(result.tables) == sorted(labels)
    for lab, rate in zip(labels, ["0.001", "0.0005"]):
        assert f"learn_rate = {rate}\n" in (out / lab / "seed-4" / "config.toml").read_text()
        assert result.tables[lab].rows[0]["seed"] == 4
        assert result.tables[lab].markdown == pickplace_rl.seed_table([out / lab / "seed-4"]).markdown
        assert f"### {lab}" in result.markdown
    ours = json.loads((out / "results.json").read_text())
    assert ours == {lab: result.tables[lab].to_dict() for lab in labels}
    # `pickplace experiment ablation` reads the grid's folders back (the same configs) and
    # builds the same tables.
    cli = subprocess.run(
        [str(pickplace_bin), "experiment", "ablation", "--preset", "fast-1obj", "--seeds", "4", "--out", str(out)]
        + [f"--variant={lab}:agent.optimizer.learn_rate={v}" for lab, v in zip(labels, ["1e-3", "5e-4"])],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    assert cli.stderr.count("finished before, read back") == 2, cli.stderr
    for lab in labels:
        assert result.tables[lab].markdown in cli.stdout
    assert json.loads((out / "results.json").read_text()) == ours


def test_an_interrupted_sweep_resumes(local_ray, tmp_path):
    """Ctrl-C to a sweep's driver (here a second driver on the module's Ray, to spare a Ray
    start): it exits 130 naming the unfinished trials; ``resume=True`` runs them again from
    the start of their runs and ends with the table."""
    import signal
    import sys
    import time

    out = tmp_path / "interrupted"
    address = ray.get_runtime_context().gcs_address
    args = ["--preset", "fast-2obj", "--seeds", "0-1", "--episodes", "300", "--holdout", "10", "--out", str(out)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "pickplace_rl.sweep", *args, "--address", address, "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        evaluations = out / "seed-0" / "evaluations.csv"
        deadline = time.monotonic() + 120
        # fast-2obj evaluates every 25 episodes: interrupt after the second evaluation.
        while not (evaluations.exists() and len(evaluations.read_text().splitlines()) >= 3):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "did not finish" in err and "--resume" in err
    # The trial either ended its run as an interrupt (its folder complete) or was stopped by
    # Ray before it could (the files written so far intact): either way a partial run.
    partial = out / "seed-0"
    assert 2 <= len((partial / "evaluations.csv").read_text().splitlines()) - 1 < 12
    if (partial / "summary.json").exists():
        interrupted = json.loads((partial / "summary.json").read_text())
        assert interrupted["stop"]["kind"] == "interrupted" and interrupted["episodes"] < 300
    result = sweep.run("fast-2obj", seeds="0-1", episodes=300, holdout=10, out=out, resume=True, verbose=0)
    for seed in (0, 1):
        summary = json.loads((out / f"seed-{seed}" / "summary.json").read_text())
        assert summary["stop"]["kind"] == "max-episodes" and summary["episodes"] == 300
        episodes = (out / f"seed-{seed}" / "episodes.csv").read_text().splitlines()[1:]
        assert [int(line.split(",")[0]) for line in episodes] == list(range(1, 301))
        assert result.summaries["base"][seed] == summary
