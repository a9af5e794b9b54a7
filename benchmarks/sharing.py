"""One run with every core's thread, or one run per core? Training frames/s both ways.

For each method, ``benchmarks/throughput.py`` (the real training step on the fast path: act,
update, environment step with rendering, after a random prefill) runs

* ``alone``: one process with ``--threads-alone`` torch threads (default: every core);
* ``shared``: ``--procs`` processes at once (default: one per core), one thread each, started
  together so their timed steps overlap.

Prints one JSON line per method with each way's end-to-end frames/s and ``sharing_gain`` =
(sum of the shared processes' frames/s) / (alone frames/s): above 1, a sweep should run that many
runs with one thread each (``--workers N --set num_threads=1``); below 1, one run at a time with
all the threads (``--workers 1``).

    .venv/bin/python benchmarks/sharing.py --methods drq sar --batch 128 --task cartpole-swingup
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess

from throughput_proc import command, one_line  # benchmarks/throughput_proc.py, beside this script


def _launch(cmd: list[str], threads: int) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def main() -> None:
    cores = os.cpu_count() or 1
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", nargs="+", default=["drq", "sar"])
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--task", default="cartpole-swingup")
    p.add_argument("--procs", type=int, default=cores, help=f"processes of the shared way (default {cores})")
    p.add_argument("--threads-alone", type=int, default=cores, help=f"threads of the alone way ({cores})")
    p.add_argument("--steps", type=int, default=10, help="end-to-end training steps timed per process")
    p.add_argument("--rounds", type=int, default=2, help="timed updates per process")
    p.add_argument("--prefill", type=int, default=1000)
    p.add_argument("--set", dest="sets", action="append", default=[], help="METHOD:key=value")
    args = p.parse_args()
    if args.procs < 2:
        p.error("--procs must be at least 2 (the shared way runs that many processes at once)")
    for method in args.methods:
        cmd = command(method, args.batch, args.task, args.steps, args.rounds, args.prefill, args.sets)
        alone = one_line(_launch(cmd, args.threads_alone))
        shared = [one_line(proc) for proc in [_launch(cmd, 1) for _ in range(args.procs)]]
        fps = [r["frames_per_s"] for r in shared]
        print(
            json.dumps(
                {
                    "bench": "sharing",
                    "method": method,
                    "batch": args.batch,
                    "task": args.task,
                    "alone_threads": alone["threads"],
                    "alone_frames_per_s": alone["frames_per_s"],
                    "shared_procs": args.procs,
                    "shared_frames_per_s": fps,
                    "sharing_gain": round(sum(fps) / alone["frames_per_s"], 2),
                    "alone_update_ms": alone["update_ms"],
                    "shared_update_ms": [r["update_ms"] for r in shared],
                    "device_name": alone["device_name"],
                    "bf16_hardware": alone["bf16_hardware"],
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
