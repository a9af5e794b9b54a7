#!/usr/bin/env bash
# The main job on the embedded default: set up (idempotent), train SAR on cartpole-swingup over the
# built-in distracting backgrounds at a small budget, then write a report of the run.
# Usage: bash scripts/quickstart.sh [extra `sarl train` arguments, e.g. --frames 50000]
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} SDL_VIDEODRIVER=${SDL_VIDEODRIVER:-offscreen}
run_dir="runs/quickstart-$(date +%Y%m%d-%H%M%S)"
.venv/bin/sarl train --task cartpole-swingup --method sar --seed 1 --frames 20000 --fast \
  --set eval_every_frames=10000 --set eval_episodes=5 --run-dir "$run_dir" "$@"
.venv/bin/sarl report "$run_dir" --out "$run_dir/report"
echo
echo "Run directory: $run_dir (config, metrics CSVs, checkpoints, eval videos)"
echo "Report:        $run_dir/report/report.html"
