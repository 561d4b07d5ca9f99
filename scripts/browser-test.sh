#!/usr/bin/env bash
# The training monitor in a real browser: headless Chromium (Debian's `chromium`) driven by
# Debian's /usr/bin/chromedriver through selenium. Installs what is missing — the two Debian
# packages, and a venv (target/browser-venv) with tests/browser/requirements.txt — builds the
# release binary (into CARGO_TARGET_DIR when set; PICKPLACE_BIN, when set, names the binary to
# test instead), and runs tests/browser/ with pytest. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."

as_root() {
    if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi
}

if ! command -v chromium >/dev/null 2>&1 || [ ! -x /usr/bin/chromedriver ]; then
    export DEBIAN_FRONTEND=noninteractive
    as_root apt-get update -q
    as_root apt-get install -y -q --no-install-recommends chromium chromium-driver
fi

venv=target/browser-venv
if [ ! -x "$venv/bin/python" ]; then
    if ! python3 -m venv "$venv"; then
        # Debian's own python3 needs python3-venv for `-m venv`.
        rm -rf "$venv"
        as_root apt-get install -y -q --no-install-recommends python3-venv
        python3 -m venv "$venv"
    fi
fi
"$venv/bin/python" -m pip install -q --disable-pip-version-check -r tests/browser/requirements.txt

cargo build --release --bin pickplace
# The binary just built (in CARGO_TARGET_DIR when set), unless PICKPLACE_BIN names another.
export PICKPLACE_BIN="${PICKPLACE_BIN:-${CARGO_TARGET_DIR:-$PWD/target}/release/pickplace}"
export PICKPLACE_BROWSER_OUT="$PWD/target/browser-test"
# Selenium must never look for a driver or a browser online.
export SE_OFFLINE=true SE_AVOID_STATS=true
exec "$venv/bin/python" -m pytest -q -p no:cacheprovider tests/browser "$@"
