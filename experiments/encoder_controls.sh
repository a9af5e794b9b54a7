#!/usr/bin/env bash
# Does the measure measure? The invariance score and the linear probe (docs/analysis.md) of
# encoders whose answer is known, all on one shared set of states of cartpole-swingup, rendered
# over 3 of its unseen built-in backgrounds with the default (skybox) compositing:
#   (a) a randomly initialised encoder (`--controls random`);
#   (b) every encoder on views whose background pixels are one grey (`masked`: invariant by
#       construction, so its invariance must read ~0);
#   (c) the final encoders of clean DrQ runs: the anchor's DrQ-order runs, seeds 4 and 5
#       (results/anchor_drq_order, trained first by `anchor.sh --variant reencode` where their
#       records have no weights yet) and seed 5 carried on further (below), over the unseen
#       backgrounds they never saw (`--set env.backgrounds=builtin`) and on clean renders
#       (`clean`: a well-trained encoder's probe must be clearly above the random one's);
#   (d) the final SAR and DrQ encoders of the comparison at 100k frames
#       (results/sar_vs_drq_100k), those whose records hold weights.
# The states are collected with the policy of the first run, kept in tsne_states.npz, and read
# back by every later call, so rows added later (more seeds, (d)) are measured on the same states.
# Records: results/encoder_controls/ (controls.md: the table docs/analysis.md shows; controls.json:
# every number; controls.png: the t-SNE of the runs over the unseen backgrounds; tsne_states.npz;
# longer/: the records of seed 5 carried on).
# Deterministic for a machine (seed 0): a second call rewrites the same files.
# SOURCE=DIR: the clean records (default results/anchor_drq_order); COMPARISON=DIR: (d)'s
# (default results/sar_vs_drq_100k). Other arguments go to anchor.sh's sweep (e.g. --workers 2
# --set num_threads=1).
source "$(dirname "$0")/common.sh"
OUT=${RESULTS:-results/encoder_controls}
SOURCE=${SOURCE:-results/anchor_drq_order}; COMPARISON=${COMPARISON:-results/sar_vs_drq_100k}
SEEDS=(4 5)
need=()
for s in "${SEEDS[@]}"; do
  [ -e "$SOURCE/cartpole-swingup/drq/seed$s/weights.safetensors" ] || need+=("$s")
done
if [ ${#need[@]} -gt 0 ]; then
  SARL="$SARL" bash experiments/anchor.sh --variant reencode --seeds "${need[@]}" \
    --runs-dir "${RUNS:-runs/anchor_drq_order}" --results-dir "$SOURCE" "${EXTRA[@]}"
fi
stop_if_dry_run
runs=()
for s in "${SEEDS[@]}"; do runs+=("$SOURCE/cartpole-swingup/drq/seed$s"); done
# (c) asks for a clean run returning >= 700: seeds 4 and 5 ended at 339.7 and 592.1 at 100,000
# frames, so seed 5 is carried on to LONGER_FRAMES (default 120,000): a copy of its run directory
# resumed from its last checkpoint, recorded under $OUT/longer (the anchor's records keep the run
# at 100,000).
LONGER_FRAMES=${LONGER_FRAMES:-120000}
longer="$OUT/longer/cartpole-swingup/drq/seed5"
if [ ! -e "$longer/weights.safetensors" ]; then
  base=${RUNS:-runs/anchor_drq_order}
  src="$base/cartpole-swingup/drq/seed5"; dst="${base}_longer/cartpole-swingup/drq/seed5"
  if [ ! -e "$dst" ]; then mkdir -p "$(dirname "$dst")"; cp -a "$src" "$dst"; fi
  "$SARL" train --resume --run-dir "$dst" --frames "$LONGER_FRAMES" --set num_threads=1 "${NO_PROGRESS[@]}"
  "$SARL" records "${base}_longer" --out "$OUT/longer"
fi
runs+=("$longer")
panels=("${runs[0]}")  # the figure: the first clean run, and the first SAR and DrQ run of (d)
shopt -s nullglob
for m in sar drq; do
  found=("$COMPARISON"/cartpole-swingup/$m/seed*/weights.safetensors)
  for w in "${found[@]}"; do runs+=("$(dirname "$w")"); done
  if [ ${#found[@]} -gt 0 ]; then panels+=("$(dirname "${found[0]}")"); fi
done
mkdir -p "$OUT"
"$SARL" tsne "${runs[@]}" --panels "${panels[@]}" --set env.backgrounds=builtin --no-run-files \
  --controls random masked clean --states-file "$OUT/tsne_states.npz" --out "$OUT/controls.png" --force \
  "${NO_PROGRESS[@]}"
