"""What the paper's protocol costs on this machine: measured training frames/s x the paper's budget.

For each method, ``benchmarks/throughput.py`` times the real training step on the fast path (act,
update, environment step with rendering) at the paper's batch of 256, every other setting the
method's default (SAR: the paper variant with 256 theta samples), with all of the machine's
threads. It does that on one task per action repeat among the paper's six tasks (default
cartpole-swingup for 8 and cheetah-run for 4): at a fixed update cost, the action repeat sets
the updates per frame. A task's hours are ``--frames`` over the frames/s of the task itself
when it was measured, or else of the measured task with its action repeat. A method's hours per
seed sum the six tasks; ``--seeds`` multiplies them.

Not counted: evaluation (10 + 10 episodes every 10,000 frames: twice the training frames, at
acting and rendering cost only, about 1-2% of the training time) and checkpoints.

Prints one JSON line per method, then one ``"method": "total"`` line over the methods; a bar on
stderr counts the measurements (one ``throughput.py`` process each, 1-3 min on a 2-core CPU).

    .venv/bin/python benchmarks/paper_cost.py --methods drq sar cresp curl dbc --save FILE
    .venv/bin/python benchmarks/paper_cost.py --from FILE   # again from saved throughput.py lines
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

from sarl.config import PAPER_TASKS, action_repeat_for
from throughput_proc import command, one_line  # benchmarks/throughput_proc.py, beside this script

#: Frames of the end-to-end timing per (method, task): as many agent steps as make this many frames.
TIMED_FRAMES = 32


def measure(method: str, task: str, batch: int, rounds: int, prefill: int) -> dict:
    """One ``throughput.py`` line: ``method`` at ``batch`` on the fast path, on ``task``."""
    steps = max(1, TIMED_FRAMES // action_repeat_for(task))
    cmd = command(method, batch, task, steps, rounds, prefill)
    return one_line(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))


def read_lines(paths: Iterable[Path]) -> list[dict]:
    """The ``throughput`` JSON lines of ``paths`` (other lines are skipped)."""
    out = []
    for path in paths:
        for line in Path(path).read_text().splitlines():
            if line.startswith("{"):
                rec = json.loads(line)
                if rec.get("bench") == "throughput":
                    out.append(rec)
    return out


def frames_per_s_by_task(
    lines: Sequence[dict], method: str, tasks: Sequence[str], batch: int
) -> dict[str, tuple[str, float]]:
    """For each of ``tasks``: (the task measured, its frames/s) for ``method`` at ``batch`` on the
    fast path, the task's own measurement first, else one at its action repeat. Raises
    ``ValueError`` naming what to measure when a task has neither."""
    measured = {
        line["task"]: float(line["frames_per_s"])
        for line in lines
        if line["method"] == method and line["batch"] == batch and line["path"] == "fast"
    }
    out = {}
    for task in tasks:
        if task in measured:
            out[task] = (task, measured[task])
            continue
        repeat = action_repeat_for(task)
        same = [t for t in measured if action_repeat_for(t) == repeat]
        if not same:
            raise ValueError(
                f"no {method} measurement at batch {batch} for action repeat {repeat} ({task}); "
                f"measured: {sorted(measured) or 'none'}. Measure a task with action repeat {repeat}, "
                f"e.g. --tasks {task}"
            )
        out[task] = (same[0], measured[same[0]])
    return out


def cost(
    lines: Sequence[dict], method: str, tasks: Sequence[str], batch: int, frames: int, seeds: int
) -> dict:
    """The hours ``method`` needs for ``frames`` per task on ``tasks``, per seed and for ``seeds``."""
    fps = frames_per_s_by_task(lines, method, tasks, batch)
    hours = {task: frames / f / 3600 for task, (_, f) in fps.items()}
    per_seed = sum(hours.values())
    return {
        "bench": "paper_cost",
        "method": method,
        "batch": batch,
        "frames": frames,
        "frames_per_s": {task: round(f, 3) for task, (_, f) in fps.items()},
        "measured_on": {task: t for task, (t, _) in fps.items()},
        "hours_per_task": {task: round(h, 1) for task, h in hours.items()},
        "hours_per_seed": round(per_seed, 1),
        "seeds": seeds,
        "hours": round(per_seed * seeds, 1),
        "days": round(per_seed * seeds / 24, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", nargs="+", default=["drq", "sar"])
    p.add_argument(
        "--tasks",
        nargs="+",
        default=["cartpole-swingup", "cheetah-run"],
        help="tasks to measure (one per action repeat of the paper's tasks is enough)",
    )
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--frames", type=int, default=500_000, help="training frames per task and seed")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--rounds", type=int, default=3, help="timed updates per measurement")
    p.add_argument("--prefill", type=int, default=600)
    p.add_argument(
        "--from", dest="from_", type=Path, nargs="+", help="throughput.py lines to use instead of measuring"
    )
    p.add_argument("--save", type=Path, help="append the throughput.py lines measured here to this file")
    args = p.parse_args()
    if args.from_ and args.save:
        p.error("--save records new measurements: with --from nothing is measured")
    if args.from_:
        lines = read_lines(args.from_)
    else:
        if args.save is not None and args.save.exists():
            p.error(f"{args.save} exists: name a new file (measurements are not mixed into an old record)")
        from tqdm.auto import tqdm

        lines = []
        pairs = [(m, t) for m in args.methods for t in args.tasks]
        for method, task in tqdm(pairs, desc="measure", unit="run", file=sys.stderr, dynamic_ncols=True):
            line = measure(method, task, args.batch, args.rounds, args.prefill)
            lines.append(line)
            if args.save is not None:
                with args.save.open("a") as f:
                    f.write(json.dumps(line) + "\n")
    try:
        results = [cost(lines, m, PAPER_TASKS, args.batch, args.frames, args.seeds) for m in args.methods]
    except ValueError as e:
        p.error(str(e))
    for res in results:
        print(json.dumps(res), flush=True)
    total = sum(r["hours"] for r in results)
    machine = {k: lines[0][k] for k in ("device_name", "threads", "bf16_hardware") if k in lines[0]}
    print(
        json.dumps(
            {
                "bench": "paper_cost",
                "method": "total",
                "methods": args.methods,
                "seeds": args.seeds,
                "hours": round(total, 1),
                "days": round(total / 24, 1),
                **machine,
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
