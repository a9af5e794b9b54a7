#!/usr/bin/env bash
# Set up (idempotent) and run the whole test suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} SDL_VIDEODRIVER=${SDL_VIDEODRIVER:-offscreen} RAY_AUTH_MODE=disabled
.venv/bin/python -m ruff check src tests benchmarks examples scripts
.venv/bin/python -m ruff format --check src tests benchmarks examples scripts
# Type check of src/sarl at pyproject.toml's [tool.mypy] strictness
.venv/bin/python -m mypy
# One pytest-xdist worker per core (tests/conftest.py gives each its share of the threads and
# starts the longest tests first); `-n 0` after it runs the suite in one process.
exec .venv/bin/python -m pytest -n auto "$@"
