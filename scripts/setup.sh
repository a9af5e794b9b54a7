#!/usr/bin/env bash
# Idempotent set-up on a fresh Debian machine: system GL packages, a virtual environment, sarl.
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
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "[setup] installing sarl and its pinned dependencies into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  # torch first and pinned: the CPU wheel (a plain 'torch' would pull a multi-GB CUDA build).
  .venv/bin/python -m pip install -q "torch==2.13.0"
  .venv/bin/python -m pip install -q -e ".[all]"
  # the extras (sb3, torchrl, ...) must leave the pinned CPU torch in place
  .venv/bin/python -c "import torch, sys; v = torch.__version__; sys.exit(0 if v.startswith('2.13.0') else \
    f'[setup] torch {v} replaced the pinned 2.13.0: an extra pulled another torch')"
  touch "$stamp"
fi
