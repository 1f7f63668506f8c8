#!/usr/bin/env bash
# Run FGO Studio's tests on a fresh machine: set up (idempotent), then the default test run, then
# the tests marked slow. Extra arguments go to both pytest runs.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
.venv/bin/python -m pytest "$@"
rc=0
.venv/bin/python -m pytest -m slow "$@" || rc=$?
# pytest exits 5 when no test carries the mark; that is not a failure.
[ "$rc" -eq 5 ] && rc=0
exit "$rc"
