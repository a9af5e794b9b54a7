"""``benchmarks/throughput.py`` as a child process: its command line and its one result line.

For the benchmarks that run it once per measurement (``sharing.py``, ``paper_cost.py``), each in
a fresh process with the threads it is given. Light on purpose: no torch in the parent.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

THROUGHPUT = Path(__file__).resolve().parent / "throughput.py"


def command(
    method: str, batch: int, task: str, steps: int, rounds: int, prefill: int, sets: Sequence[str] = ()
) -> list[str]:
    """The ``throughput.py`` command that measures ``method`` at ``batch`` on the fast path."""
    cmd = [sys.executable, str(THROUGHPUT), "--methods", method, "--batches", str(batch)]
    cmd += ["--paths", "fast", "--task", task, "--steps", str(steps), "--rounds", str(rounds)]
    cmd += ["--prefill", str(prefill)]
    for s in sets:
        cmd += ["--set", s]
    return cmd


def one_line(proc: subprocess.Popen) -> dict:
    """Wait for ``proc`` (started with text pipes for stdout and stderr) and return its one JSON
    line. Raises ``RuntimeError`` with the end of its output if it failed or printed another
    number of lines."""
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"throughput.py exited {proc.returncode}:\n{err[-2000:]}")
    lines = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    if len(lines) != 1:
        raise RuntimeError(f"expected one JSON line from throughput.py, got {len(lines)}:\n{out[-2000:]}")
    return lines[0]
