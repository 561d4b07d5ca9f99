#!/usr/bin/env bash
# scripts/test.sh: installs what the tests need and runs every test — the Rust crate's
# (`cargo test --release`), the Python package's (`pytest python/tests`) and the browser test
# of the training monitor (`scripts/browser-test.sh`: headless Chromium and chromedriver from
# Debian's packages, installed if missing).
#
#   bash scripts/test.sh
#
# Creates the virtualenv .venv/ at the repository root with the machine's python3 if it is
# missing (or $VENV, with $PYTHON), installs maturin, numpy, gymnasium and pytest into it,
# builds the `pickplace` binary and the Python extension (sharing target/, so the library and
# its dependencies compile once), installs the package with its test and Ray extras
# (safetensors, onnx and onnxruntime for the ONNX export's tests; Ray Tune and Ray Client, whose
# wheels take about half a minute from a warm pip cache), then runs both test suites.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
ROOT=$PWD
PYTHON=${PYTHON:-python3}
VENV=${VENV:-$ROOT/.venv}
PIP_FLAGS=(--quiet --disable-pip-version-check --no-input)

step() { printf '\n== %s (%ss)\n' "$1" "$SECONDS"; }

step "virtualenv $VENV"
if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
fi
PY=$VENV/bin/python
"$PY" -m pip install "${PIP_FLAGS[@]}" --upgrade pip
"$PY" -m pip install "${PIP_FLAGS[@]}" "maturin>=1.9.4,<2" numpy gymnasium pytest
"$PY" --version

step "cargo build --release"
cargo build --release

step "pip install ./python[test,ray] (maturin build of the extension; onnx, onnxruntime; Ray Tune)"
# The extension's crate is not in the root's build (python/Cargo.toml has its own empty
# [workspace]); CARGO_TARGET_DIR=target lets it reuse the library already compiled above.
# The build backend (maturin, installed above) runs from the virtualenv's bin/. pip rebuilds
# and reinstalls a local directory every time, so the installed package is always this tree's.
PATH=$VENV/bin:$PATH CARGO_TARGET_DIR=$ROOT/target \
    "$PY" -m pip install "${PIP_FLAGS[@]}" --no-build-isolation "./python[test,ray]"

step "cargo test --release"
cargo test --release

step "pytest python/tests"
# PICKPLACE_REQUIRE_RAY: the sweep tests run (Ray was installed above), never skip.
PICKPLACE_REQUIRE_RAY=1 "$PY" -m pytest -q python/tests

step "browser test of the training monitor (scripts/browser-test.sh)"
bash scripts/browser-test.sh

step "all tests passed"
