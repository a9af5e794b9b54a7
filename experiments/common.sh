# Shared by the experiment scripts: set-up, argument parsing, export of the records.
# Each script: bash experiments/<name>.sh [--runs-dir DIR] [--results-dir DIR] [--paper] [--100k]
#   [--davis DIR] [sarl sweep args...]
# SARL=PATH: the sarl command to use (default .venv/bin/sarl, after scripts/setup.sh); with it
# set, the set-up is the caller's and scripts/setup.sh is not run.
set -euo pipefail
# Paths given relative to where the script was called from, made absolute before the cd.
abspath() { case "$1" in /*) printf '%s' "$1" ;; *) printf '%s/%s' "$PWD" "$1" ;; esac; }
RUNS=""; RESULTS=""; PAPER=0; K100=0; DAVIS=""; EXTRA=()
while [ $# -gt 0 ]; do
  case "$1" in
    --runs-dir) RUNS=$(abspath "$2"); shift 2 ;;
    --results-dir) RESULTS=$(abspath "$2"); shift 2 ;;
    --paper) PAPER=1; shift ;;
    --100k) K100=1; shift ;;
    --davis) DAVIS=$(abspath "$2"); shift 2 ;;
    *) EXTRA+=("$1"); shift ;;
  esac
done
cd "$(dirname "${BASH_SOURCE[0]}")/.."
if [ -z "${SARL:-}" ]; then
  bash scripts/setup.sh
  SARL=.venv/bin/sarl
fi
export MUJOCO_GL=${MUJOCO_GL:-egl}
