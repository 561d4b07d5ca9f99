"""python › tests: shared fixtures — the `pickplace` binary and JSON-lines sessions with it."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def pickplace_bin() -> Path:
    """The release binary (``cargo build --release``), or $PICKPLACE_BIN."""
    path = Path(os.environ.get("PICKPLACE_BIN", REPO / "target" / "release" / "pickplace"))
    if not path.exists():
        pytest.fail(f"{path} does not exist: run `cargo build --release` first (scripts/test.sh does)")
    return path


def serve(binary: Path, requests: list[dict], *args: str) -> list[dict]:
    """Runs ``pickplace env serve ARGS``: writes every request, closes stdin, then reads every
    answer (the protocol may answer only at the end of input)."""
    lines = "".join(json.dumps(r) + "\n" for r in requests)
    out = subprocess.run(
        [str(binary), "env", "serve", *args],
        input=lines,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    answers = [json.loads(line) for line in out.stdout.splitlines() if line.strip()]
    assert len(answers) == len(requests), out.stderr
    return answers
