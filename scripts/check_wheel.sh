#!/usr/bin/env bash
# The package as a user installs it: build sarl's wheel, install it in a fresh virtual
# environment from pyproject.toml's ranges (not requirements/lock.txt), then run the CLI, a
# 200-frame training run and a Gymnasium id from outside the source tree.
# torch goes in first as the CPU build (`torch==2.13.0`, the wheel that pip's find-links folder
# holds, as scripts/setup.sh takes it): the ranges then keep it. pip's cache is used.
# Takes about 4 min on 2 cores busy with other work (5.5 min with removing the venv after).
# Usage: bash scripts/check_wheel.sh   (CI runs it: .ci/run)
set -euo pipefail
cd "$(dirname "$0")/.."
src=$PWD
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
start=$SECONDS
step() { echo "[wheel] $1 ($((SECONDS - start)) s)"; }

step "building the wheel in a fresh venv"
"$PY" -m venv "$work/venv"
py="$work/venv/bin/python"
"$py" -m pip install -q --upgrade pip
"$py" -m pip wheel -q --no-deps -w "$work/dist" "$src"
wheel=$(ls "$work"/dist/sarl-*.whl)
# Every file of the source package is in the wheel (package data included), and nothing else of sarl.
"$py" - "$wheel" "$src/src" <<'PY'
import sys, zipfile
from pathlib import Path
wheel, root = sys.argv[1], Path(sys.argv[2])
have = {n for n in zipfile.ZipFile(wheel).namelist() if n.startswith("sarl/")}
want = {p.relative_to(root).as_posix() for p in (root / "sarl").rglob("*")
        if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"}
missing, extra = sorted(want - have), sorted(have - want)
if missing or extra:
    sys.exit(f"[wheel] {Path(wheel).name}: missing {missing}, unexpected {extra}")
print(f"[wheel] {Path(wheel).name}: all {len(want)} files of src/sarl")
PY

step "installing torch (CPU) and the wheel from its ranges"
# (--no-compile: no .pyc for the ~20,000 modules installed; Python compiles what it imports)
"$py" -m pip install -q --no-compile "torch==2.13.0"
"$py" -m pip install -q --no-compile "$wheel"
"$py" -m pip check
echo "[wheel] resolved from the ranges: $("$py" -m pip freeze | grep -i -E '^(torch|numpy|mujoco|dm.control|gymnasium|scipy|pandas)==' | tr '\n' ' ')"
"$py" -c "import torch, sys; v = torch.__version__; sys.exit(0 if v.endswith('+cpu') else f'[wheel] torch {v} is not the CPU build')"

step "running the installed package (from $work, not the source tree)"
cd "$work"
export MUJOCO_GL=${MUJOCO_GL:-egl} SDL_VIDEODRIVER=${SDL_VIDEODRIVER:-offscreen}
bin="$work/venv/bin"
"$bin/sarl" --help >/dev/null
settings=$("$bin/sarl" settings)
grep -q "env.difficulty" <<<"$settings" || { echo "[wheel] sarl settings lists no env.difficulty" >&2; exit 1; }
"$bin/sarl" train --task cartpole-swingup --method sar --seed 1 --frames 200 --run-dir "$work/run" \
  --set env.image_size=48 --set env.render_quality=draft --set agent.hidden_dim=32 \
  --set agent.num_filters=8 --set agent.batch_size=16 --set seed_steps=10 \
  --set eval_every_frames=200 --set eval_episodes=1 --set num_threads=1 --set progress=false >/dev/null
for f in eval.csv summary.json config.json; do
  test -s "$work/run/$f" || { echo "[wheel] sarl train wrote no $f in $work/run" >&2; exit 1; }
done
"$py" - <<'PY'
import sys
import gymnasium
import sarl

assert sarl.__file__.startswith(sys.prefix), f"sarl imported from {sarl.__file__}, not the wheel"
env = gymnasium.make("sarl/cartpole-swingup-v0", image_size=32, render_quality="draft")
obs, _ = env.reset(seed=0)
obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
assert obs.shape == (9, 32, 32), obs.shape
env.close()
print("[wheel] gymnasium.make('sarl/cartpole-swingup-v0'):", obs.shape, obs.dtype)
PY
step "the wheel works as installed"
