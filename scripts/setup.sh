#!/usr/bin/env bash
# Set up FGO Studio on a fresh Debian machine (as root): system packages, a virtualenv in .venv,
# torch (CPU build pinned first, so no multi-GB CUDA build is pulled), then the project with its
# test extras. Safe to run again: finished steps are skipped quickly.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(libegl1 libgl1 libgles2 libosmesa6 libglib2.0-0 libgomp1 libusb-1.0-0 chromium openssl)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "[setup] apt-get install ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first: the CPU build of 2.13.0 is on disk on the project's machines.
.venv/bin/python -c "import torch" 2>/dev/null || .venv/bin/python -m pip install -q "torch==2.13.0"
# ray: the benchmark grid's optional executor (its slow test starts a local 2-CPU instance).
.venv/bin/python -m pip install -q -e ".[test,ray]"
echo "[setup] done: $(.venv/bin/python -c 'import torch, mujoco, robosuite; print("torch", torch.__version__, "mujoco", mujoco.__version__, "robosuite", robosuite.__version__)' 2>/dev/null | tail -1)"
