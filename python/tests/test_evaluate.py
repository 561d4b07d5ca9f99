"""python › tests: ``pickplace_rl.evaluate`` is ``pickplace eval --json`` — the same figures for
a planning policy under noise and for an agent's exact gap split, and the CLI's errors."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

import pickplace_rl

FIXTURE = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "runs" / "format1-94d868a-fast-1obj"

# Decision times differ between any two runs; every other figure is deterministic.
TIMED = {"us_per_decision", "decision_us", "planning"}


def cli(binary: Path, *args: str) -> dict:
    out = subprocess.run([str(binary), "eval", *args, "--json"], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def untimed(report: dict) -> dict:
    return {k: v for k, v in report.items() if not any(t in k for t in TIMED)}


def test_a_policy_under_noise_equals_the_cli(pickplace_bin):
    ours = pickplace_rl.evaluate(policy="replan", objects=2, locations=6, noise={"push": 0.3},
                                 max_steps=30, episodes=100)
    theirs = cli(pickplace_bin, "--policy", "replan", "--objects", "2", "--locations", "6",
                 "--noise", "push=0.3", "--max-steps", "30", "--episodes", "100")
    assert untimed(ours) == untimed(theirs)
    assert ours["success_rate"] == theirs["success_rate"] and ours["mean_steps"] == theirs["mean_steps"]


def test_an_agents_exact_split_equals_the_cli(pickplace_bin):
    ours = pickplace_rl.evaluate(FIXTURE, noise="grasp=0.2", episodes=50)
    theirs = cli(pickplace_bin, "--agent", str(FIXTURE), "--noise", "grasp=0.2", "--episodes", "50")
    assert ours["exact"] == theirs["exact"]
    x = ours["exact"]
    whole = x["agent"]["mean_steps"] - x["task_optimum"]["mean_steps"]
    parts = sum(x[g]["steps"] for g in ("mask_gap", "objective_gap", "learning_gap"))
    assert abs(whole - parts) < 1e-9
    assert "exact" not in pickplace_rl.evaluate(FIXTURE, noise="grasp=0.2", episodes=5, exact=False)


def test_bad_evaluations_are_value_errors():
    with pytest.raises(ValueError, match="unreachable goal"):
        pickplace_rl.evaluate(policy="replan", objects=2, locations=6, state=[1, 0, 2, 3, 4, 4])
    with pytest.raises(ValueError, match="not both"):
        pickplace_rl.evaluate(FIXTURE, policy="replan")
    with pytest.raises(ValueError, match="needs objects and locations"):
        pickplace_rl.evaluate(policy="optimal")
    with pytest.raises(ValueError, match="episodes must be at least 1"):
        pickplace_rl.evaluate(policy="optimal", objects=1, locations=3, episodes=0)
    with pytest.raises(ValueError):
        pickplace_rl.evaluate(policy="teleport", objects=1, locations=3)
