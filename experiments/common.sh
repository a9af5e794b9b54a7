# Shared by the experiment scripts: set-up, argument parsing, export of the records.
# Each script: bash experiments/<name>.sh [--runs-dir DIR] [--paper] [--davis DIR] [sarl sweep args...]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
SARL=${SARL:-.venv/bin/sarl}
RUNS=""; PAPER=0; DAVIS=""; EXTRA=()
while [ $# -gt 0 ]; do
  case "$1" in
    --runs-dir) RUNS=$2; shift 2 ;;
    --paper) PAPER=1; shift ;;
    --davis) DAVIS=$2; shift 2 ;;
    *) EXTRA+=("$1"); shift ;;
  esac
done
