#!/usr/bin/env bash
# Run FGO Studio's tests on a fresh machine: set up (idempotent), then the default test run, then
# the tests marked slow. Extra arguments go to both pytest runs.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# Lint for real bugs (rules in pyproject.toml) and check that imports point one way (docs/design.md).
.venv/bin/python -m ruff check fgo_studio recorders trainers viewers tests scripts
.venv/bin/python scripts/check_layers.py
export MUJOCO_GL=${MUJOCO_GL:-egl}
.venv/bin/python -m pytest "$@"
rc=0
.venv/bin/python -m pytest -m slow "$@" || rc=$?
# pytest exits 5 when no test carries the mark; that is not a failure.
[ "$rc" -eq 5 ] && rc=0
exit "$rc"
