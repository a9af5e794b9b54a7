#!/usr/bin/env bash
# Idempotent set-up on a fresh Debian machine: system GL packages, a virtual environment, the
# locked dependencies (requirements/lock.txt), sarl.
# Usage: bash scripts/setup.sh   (then .venv/bin/sarl ... or source .venv/bin/activate)
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
# (mp4 writing needs no system ffmpeg: imageio-ffmpeg ships its own binary)
for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libosmesa6; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  echo "[setup] installing Debian packages: ${need[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $PY"
  "$PY" -m venv .venv
fi
stamp=.venv/.sarl-installed
lock=requirements/lock.txt
# Reinstall when the ranges or the lock change (the stamp is older than either).
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ "$lock" -nt "$stamp" ]; then
  echo "[setup] installing the locked dependencies ($lock) and sarl into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  # Every package at the lock's version, checked against its sha256. torch is the lock's CPU
  # build (torch==X+cpu, found in pip's find-links folder); a plain 'torch' would pull a
  # multi-GB CUDA build. scripts/lock.sh writes the lock from pyproject.toml's ranges.
  .venv/bin/python -m pip install -q --require-hashes --no-deps -r "$lock"
  # sarl itself, editable, built with the lock's setuptools (no download)
  .venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
  .venv/bin/python -m pip check >/dev/null || { .venv/bin/python -m pip check; exit 1; }
  want=$(sed -n 's/^torch==\([^ ]*\).*/\1/p' "$lock")
  .venv/bin/python -c "import torch, sys; v = torch.__version__; sys.exit(0 if v == '$want' else \
    f'[setup] torch {v} is installed, not the lock\'s $want')"
  touch "$stamp"
fi
