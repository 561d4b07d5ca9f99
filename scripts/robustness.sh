#!/usr/bin/env bash
# The long robustness campaigns of the README's Reliability section, one after another, each
# printing its counts: 10^6 protocol lines per mode, 10^4 mutated configs run under a watchdog,
# 10^4 corrupted checkpoints, and cargo-mutants over the DQN update and hindsight relabelling.
# Counts: PICKPLACE_ROBUSTNESS_LINES, PICKPLACE_ROBUSTNESS_CONFIGS,
# PICKPLACE_ROBUSTNESS_CHECKPOINTS. Skip the mutation pass with PICKPLACE_NO_MUTANTS=1.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --release --test protocol_robustness -- --ignored --nocapture
cargo test --release --test robustness -- --ignored --nocapture
if [[ -z "${PICKPLACE_NO_MUTANTS:-}" ]]; then
    command -v cargo-mutants >/dev/null || cargo install --locked cargo-mutants
    # The unit tests of the DQN update and of the replay memory judge each mutant.
    cargo mutants --file src/learner/dqn.rs --file src/replay/hindsight.rs -j 1 --timeout 60 \
        -- --lib -- learner::dqn:: replay::
fi
