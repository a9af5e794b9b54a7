#!/usr/bin/env bash
# Does the fast path (bf16 autocast + channels_last) learn as well as exact fp32? DrQ on
# cartpole-swingup over the built-in distracting backgrounds, 30,000 frames, batch 64, 3 seeds
# per path, 10 eval episodes per set. Records: results/fast_vs_fp32/{fast,fp32}/.
source "$(dirname "$0")/common.sh"
RUNS=${RUNS:-runs/fast_vs_fp32}
# The records predate agent.actor_features: they reused the critic's pass (critic_pass); and
# env.compositing: they pasted the backgrounds over the frame (paste).
COMMON=(--methods drq --tasks cartpole-swingup --seeds 1 2 3 --frames 30000 --set agent.batch_size=64
        --set agent.actor_features=critic_pass --set save_video=false --set env.compositing=paste)
"$SARL" sweep "${COMMON[@]}" --runs-dir "$RUNS/fast" --set label=drq-fast --set agent.precision=bf16 \
  --set agent.channels_last=true "${EXTRA[@]}"
"$SARL" sweep "${COMMON[@]}" --runs-dir "$RUNS/fp32" --set label=drq-fp32 "${EXTRA[@]}"
stop_if_dry_run
"$SARL" records "$RUNS" --out "${RESULTS:-results/fast_vs_fp32}"
