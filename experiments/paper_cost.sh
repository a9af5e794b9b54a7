#!/usr/bin/env bash
# What the paper's protocol costs on this machine (docs/results.md, section 4): the five methods'
# training frames/s on the fast path at batch 256 (the methods' defaults), on cartpole-swingup
# (action repeat 8) and cheetah-run (action repeat 4), then the hours of the six tasks x 500,000
# frames x 5 seeds. Record: results/paper_cost/NAME.jsonl (an existing one is refused). About
# 17 min on the 2-core CPU without bf16 hardware; give it the machine to itself.
# Usage: bash experiments/paper_cost.sh NAME [benchmarks/paper_cost.py arguments...]
source "$(dirname "$0")/common.sh"
if [ ${#EXTRA[@]} -lt 1 ] || [[ "${EXTRA[0]}" == -* ]]; then
  echo "usage: bash experiments/paper_cost.sh NAME [paper_cost.py arguments]: NAME names the record," \
    "results/paper_cost/NAME.jsonl (e.g. the machine: xeon-2ghz-no-bf16)" >&2
  exit 2
fi
OUT=${RESULTS:-results/paper_cost}
[ -x .venv/bin/python ] || bash scripts/setup.sh  # (it measures through the repository's .venv)
mkdir -p "$OUT"
.venv/bin/python benchmarks/paper_cost.py --methods drq sar cresp curl dbc \
  --save "$OUT/${EXTRA[0]}.jsonl" "${EXTRA[@]:1}"
