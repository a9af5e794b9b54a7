"""The ``sarl`` command line in a subprocess, one thread (test_weights.py, commands/test_tsne.py)."""

from __future__ import annotations

import os
import subprocess
import sys


def sarl(*args: str) -> subprocess.CompletedProcess:
    """``python -m sarl.cli ARGS`` with ``OMP_NUM_THREADS=1``; its output captured."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-m", "sarl.cli", *args], capture_output=True, text=True, timeout=600, env=env
    )
