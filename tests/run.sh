#!/usr/bin/env bash
# Builds everything and runs every test: formatting, lints, Rust unit and end-to-end tests,
# the Python harness and the Python package capture_solver (in a git-ignored .venv with
# pinned requirements).
set -euo pipefail
cd "$(dirname "$0")/.."

# Each section prints the seconds since the start, so a slow step shows in the log.
section() { echo "== [${SECONDS} s] $*"; }

# The venv comes first: pyo3 (in capture-solver-py, a workspace member) is configured for its
# interpreter, the same one maturin builds the package for below, so the package's build
# reuses the workspace's.
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
export PYO3_PYTHON="$PWD/.venv/bin/python"

section "cargo fmt --check"
cargo fmt --all --check

section "cargo clippy (warnings are errors)"
cargo clippy --workspace --all-targets --release --locked -- -D warnings

section "cargo build --release"
cargo build --workspace --release --locked
export CAPTURE_SOLVER_BIN="$PWD/target/release/capture-solver"

section "cargo test"
cargo test --workspace --release --locked

section "chromium (the harness opens report.html in it, headless)"
# Debian's package, at /usr/bin/chromium; DejaVu is the font the report's screenshots were
# taken with. As root here; through sudo otherwise.
if ! command -v chromium >/dev/null; then
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium fonts-dejavu-core >/dev/null
fi

section "python harness"
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r python-harness/requirements.txt
# Real clients of our exports: Blender as a Python module (bpy), OpenSim (reads solved.mot)
# and the Khronos glTF validator.
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r python-harness/requirements-blender.txt
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r python-harness/requirements-opensim.txt
npm ci --prefix python-harness --no-audit --no-fund --loglevel=error
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e python-harness
# Two processes, each taking whole files (module fixtures such as the demo run stay once).
.venv/bin/python -m pytest python-harness/tests -q -n 2 --dist loadfile

section "python package (capture-solver-py: PyO3 + maturin; linted and built with the workspace above)"
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r capture-solver-py/requirements.txt
# maturin (pinned above) is the PEP 517 backend; it is found on PATH in the venv.
PATH="$PWD/.venv/bin:$PATH" .venv/bin/python -m pip install --quiet --disable-pip-version-check \
  --no-deps --no-build-isolation --force-reinstall ./capture-solver-py
.venv/bin/python -m pytest capture-solver-py/tests -q -p no:cacheprovider

section "all passed"
