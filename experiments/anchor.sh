#!/usr/bin/env bash
# The learner against a published number (DrQ paper, Table 1, PlaNet benchmark: DrQ 759 +- 92 at
# 100k environment steps): DrQ on CLEAN cartpole-swingup, 100,000 frames, action repeat 8, with
# the DrQ paper's settings except batch 128 (its 512 costs 4x on a CPU). 2 seeds, fast path.
# Cost here: ~1.5-2.3 h per seed (one thread per run, two runs at a time).
#   --variant batch128  (default) the actor step reuses the critic's pass (agent.actor_features=
#                       critic_pass: these runs predate DrQ's order as sarl's default); records:
#                       results/anchor/
#   --variant reencode  the actor step reads the observation encoded again after the critic step,
#                       as DrQ's code does (agent.actor_features=after_critic_step, label
#                       drq-reencode); records: results/anchor_drq_order/
#   --variant batch512  the DrQ paper's batch 512, critic_pass as batch128 (label drq-b512);
#                       records: results/anchor_b512/
source "$(dirname "$0")/common.sh"
VARIANT=batch128; REST=()
for ((i = 0; i < ${#EXTRA[@]}; i++)); do
  if [ "${EXTRA[i]}" = --variant ]; then VARIANT=${EXTRA[i + 1]:-}; i=$((i + 1)); else REST+=("${EXTRA[i]}"); fi
done
case "$VARIANT" in
  batch128) NAME=anchor; VSETS=(--set agent.batch_size=128 --set agent.actor_features=critic_pass) ;;
  reencode) NAME=anchor_drq_order
            VSETS=(--set agent.batch_size=128 --set agent.actor_features=after_critic_step --set label=drq-reencode) ;;
  batch512) NAME=anchor_b512
            VSETS=(--set agent.batch_size=512 --set agent.actor_features=critic_pass --set label=drq-b512) ;;
  *) echo "anchor.sh: unknown --variant '$VARIANT'; valid: batch128, reencode, batch512" >&2; exit 2 ;;
esac
RUNS=${RUNS:-runs/$NAME}
"$SARL" sweep --methods drq --tasks cartpole-swingup --seeds 1 2 --frames 100000 --runs-dir "$RUNS" \
  --set env.backgrounds=none --set agent.lr=0.001 --set agent.alpha_lr=0.001 --set agent.alpha_beta1=0.9 \
  --set agent.log_std_min=-10 --set agent.encoder_tau=0.01 "${VSETS[@]}" \
  --set agent.precision=auto --set agent.channels_last=true --set save_video=false "${REST[@]}"
stop_if_dry_run
"$SARL" records "$RUNS" --out "${RESULTS:-results/$NAME}"
