#!/usr/bin/env bash
# Write requirements/lock.txt: every package the suite runs with (sarl[all] and what they pull
# in), at one exact version each, with the sha256 of every file pip may pick. scripts/setup.sh
# installs it. Versions already in the lock are kept; `bash scripts/lock.sh --upgrade` moves
# each to the newest release that pyproject.toml's ranges allow.
# torch is the CPU build (torch==X+cpu): its wheel comes from pip's find-links folder
# (`pip config get global.find-links`), as `pip install torch==X` gets it in scripts/setup.sh.
# Needs uv (pip install uv, into any venv; UV=/path/to/uv picks one).
set -euo pipefail
cd "$(dirname "$0")/.."
UV=${UV:-uv}
links=()
for dir in $(python3 -m pip config get global.find-links 2>/dev/null || true) ${PIP_FIND_LINKS:-}; do
  [ -d "$dir" ] && links+=(--find-links "$dir")
done
"$UV" pip compile pyproject.toml --extra all --generate-hashes --python-version 3.11 \
  "${links[@]}" --index-strategy unsafe-best-match \
  --custom-compile-command "bash scripts/lock.sh" -o requirements/lock.txt "$@"
grep -q '^torch==[^ ]*+cpu ' requirements/lock.txt || {
  echo "[lock] requirements/lock.txt has no CPU torch (torch==X+cpu): is the CPU wheel in a find-links folder?" >&2
  exit 1
}
