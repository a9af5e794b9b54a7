#!/usr/bin/env bash
# The learner against a published number (DrQ paper, Table 1, PlaNet benchmark: DrQ 759 +- 92 at
# 100k environment steps): DrQ on CLEAN cartpole-swingup, 100,000 frames, action repeat 8, with
# the DrQ paper's settings except batch 128 (its 512 costs 4x on a CPU). 2 seeds, fast path.
# Records: results/anchor/. Cost here: ~1.5 h per seed (one thread per run, two runs at a time).
source "$(dirname "$0")/common.sh"
RUNS=${RUNS:-runs/anchor}
"$SARL" sweep --methods drq --tasks cartpole-swingup --seeds 1 2 --frames 100000 --runs-dir "$RUNS" \
  --set env.backgrounds=none --set agent.lr=0.001 --set agent.alpha_lr=0.001 --set agent.alpha_beta1=0.9 \
  --set agent.log_std_min=-10 --set agent.encoder_tau=0.01 --set agent.batch_size=128 \
  --set agent.precision=bf16 --set agent.channels_last=true --set save_video=false "${EXTRA[@]}"
"$SARL" records "$RUNS" --out results/anchor
