"""What a checkpoint costs as the run grows: seconds and bytes written at 10k and at 90k stored
transitions, incremental (sarl's checkpoints) against writing the whole buffer each time.

A real agent (the paper's networks, 84x84x9 observations, 6 actions) and a real replay buffer
(capacity 100,000) filled with synthetic frames in 500-step episodes; a checkpoint every
``--interval`` transitions, as a run would write them. For the checkpoints at 10k and at 90k
transitions it prints one JSON line: seconds, bytes written (the new replay chunk, state.pt and
the manifest), and, for comparison, the seconds and bytes of saving the whole buffer as one file.

Usage: .venv/bin/python benchmarks/checkpoint_cost.py [--interval 2000] [--dir DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from sarl.agent import SACAgent
from sarl.checkpoint import CheckpointStore
from sarl.config import AgentConfig
from sarl.machine import cpu_model
from sarl.replay import ReplayBuffer

OBS = (9, 84, 84)
ACTIONS = 6


def fill(buf: ReplayBuffer, n: int, rng: np.random.Generator, episode: int = 500) -> None:
    frame = rng.integers(0, 256, OBS, dtype=np.uint8)
    for _ in range(n):
        if buf.num_transitions_added % episode == 0:
            buf.add_first(frame)
        frame = np.roll(frame, 1, axis=2)  # new pixels each step, no random draw per frame
        buf.add(rng.uniform(-1, 1, ACTIONS).astype(np.float32), float(rng.random()), frame, False)


def files_written(root: Path, before: set[Path]) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and p not in before)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--interval", type=int, default=2000, help="transitions between checkpoints")
    ap.add_argument("--at", type=int, nargs="+", default=[10_000, 90_000], help="report at these sizes")
    ap.add_argument("--dir", default=None, help="scratch folder (default: a temp dir, removed after)")
    args = ap.parse_args()
    root = Path(args.dir or tempfile.mkdtemp(prefix="ckbench-"))
    rng = np.random.default_rng(0)
    agent = SACAgent(OBS, ACTIONS, AgentConfig())
    buf = ReplayBuffer(100_000, OBS, ACTIONS, 3, seed=0)
    store = CheckpointStore(root / "checkpoints")
    try:
        while buf.num_transitions_added < max(args.at):
            fill(buf, args.interval, rng)
            n = buf.num_transitions_added
            before = {p for p in store.root.rglob("*") if p.is_file()} if store.root.exists() else set()
            t0 = time.perf_counter()
            store.save({"agent": agent.full_state_dict()}, n, buf)
            seconds = time.perf_counter() - t0
            if n not in args.at:
                continue
            written = files_written(store.root, before)
            t0 = time.perf_counter()
            buf.save(root / "whole.safetensors")
            torch.save({"agent": agent.full_state_dict()}, root / "whole_state.pt")
            whole_s = time.perf_counter() - t0
            whole_b = (root / "whole.safetensors").stat().st_size + (root / "whole_state.pt").stat().st_size
            machine = {"cpu": cpu_model(), "threads": torch.get_num_threads()}
            print(
                json.dumps(
                    {
                        "transitions": n,
                        "interval": args.interval,
                        "checkpoint_s": round(seconds, 3),
                        "checkpoint_bytes": written,
                        "whole_buffer_s": round(whole_s, 3),
                        "whole_buffer_bytes": whole_b,
                        "checkpoints_folder_bytes": store.bytes_on_disk(),
                        "machine": machine,
                    }
                ),
                flush=True,
            )
    finally:
        if args.dir is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
