#!/usr/bin/env bash
# The main job on the embedded default: set up (idempotent), train SAR on cartpole-swingup over the
# built-in distracting backgrounds at a small budget (on 2 cores: 6 min on an Intel Xeon with AMX,
# where --fast computes in bf16; 19 min on an AMD EPYC (family 25, model 17); about 50 min on an
# AMD EPYC (family 25, model 1), without bf16 hardware: README.md, "How long"), then write a report.
# Usage: bash scripts/quickstart.sh [extra `sarl train` arguments, e.g. --frames 50000]
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} SDL_VIDEODRIVER=${SDL_VIDEODRIVER:-offscreen}
run_dir="runs/quickstart-$(date +%Y%m%d-%H%M%S)"
# 8,000 frames = 1,000 agent steps: 500 random seed steps, then 500 SAR updates at batch 128
# Paper scale is --frames 500000 with the defaults.
.venv/bin/sarl train --task cartpole-swingup --method sar --seed 1 --frames 8000 --fast \
  --set seed_steps=500 --set agent.batch_size=128 --set eval_every_frames=4000 --set eval_episodes=5 \
  --run-dir "$run_dir" "$@"
.venv/bin/sarl report "$run_dir" --out "$run_dir/report"
echo
echo "Run directory: $run_dir (config, metrics CSVs, checkpoints, eval videos)"
echo "Report:        $run_dir/report/report.html"
