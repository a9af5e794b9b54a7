#!/usr/bin/env bash
# The paper's comparison: SAR (paper variant) vs DrQ on cartpole-swingup over the built-in
# distracting backgrounds, trained on 2 videos, evaluated every 10,000 frames on 10 episodes over
# the training videos and 10 over the 30 unseen ones. CPU budget (default): 50,000 frames,
# batch 128, SAR with 128 theta samples, 3 seeds. --paper: the paper's settings (the six tasks,
# 500,000 frames, batch 256, 256 theta samples, 5 seeds); --davis DIR: DAVIS 2017 backgrounds.
# Records: results/sar_vs_drq/ (results/sar_vs_drq_paper/ with --paper).
source "$(dirname "$0")/common.sh"
if [ "$PAPER" = 1 ]; then
  RUNS=${RUNS:-runs/sar_vs_drq_paper}; OUT=results/sar_vs_drq_paper
  ARGS=(--tasks ball_in_cup-catch cartpole-swingup cheetah-run reacher-easy hopper-stand cartpole-swingup_sparse
        --seeds 1-5 --frames 500000)
else
  RUNS=${RUNS:-runs/sar_vs_drq}; OUT=results/sar_vs_drq
  ARGS=(--tasks cartpole-swingup --seeds 1 2 3 --frames 50000 --set agent.batch_size=128
        --set sar:method_options.num_theta=128)
fi
[ -n "$DAVIS" ] && ARGS+=(--set env.backgrounds=davis --set "env.video_dir=$DAVIS")
"$SARL" sweep --methods sar drq "${ARGS[@]}" --runs-dir "$RUNS" --set agent.precision=auto \
  --set agent.channels_last=true \
  "${EXTRA[@]}"
"$SARL" records "$RUNS" --out "$OUT"
