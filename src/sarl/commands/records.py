"""``sarl records RUNS_ROOT --out DEST``: copy the records of finished runs for committing.

Each run directory under ``RUNS_ROOT`` (config.json + eval.csv) is copied to the same relative
place under ``DEST`` with only its record (:data:`sarl.rundir.RECORD_FILES`: config, meta,
status, summary, train.csv, eval.csv, invariance.json; no checkpoints, buffers or videos), and
machine paths made relative, so ``sarl report DEST`` rebuilds tables and curves on any machine.
The final encoder, actor and critic go along as ``weights.safetensors`` (float16, from the run's
newest checkpoint: :mod:`sarl.weights`), so ``sarl eval DEST/...`` and ``sarl tsne DEST/...``
work from the records alone.
A run's invariance.json keeps the name of the t-SNE figure it was drawn in only if that figure
is under ``DEST`` too, with the same bytes (copy it there first); otherwise the name is None.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``sarl records``."""
    p.add_argument("runs_root", type=Path, help="a run directory or a folder of run directories")
    p.add_argument("--out", type=Path, required=True, help="where the records go (e.g. results/<experiment>)")
    p.add_argument("--all", action="store_true", help="also runs that are not finished")


def run(args: argparse.Namespace) -> int:
    """Export; prints one line per run. A run whose exported files differ from its record is left
    as it is and named in the error raised after every other run is exported."""
    from sarl.build import load_agent
    from sarl.checkpoint import CheckpointStore
    from sarl.rundir import RunDir, export_records, find_runs
    from sarl.weights import WEIGHTS, weights_bytes

    root = args.runs_root
    runs = find_runs(root)
    if not runs:
        raise FileNotFoundError(f"no run directory (config.json + eval.csv) under {root}")
    conflicts = []
    for run in runs:
        status = RunDir(run).read_status()
        state = status.state if status is not None else "unknown"
        rel = run.relative_to(root)
        if state != "finished" and not args.all:
            print(f"skipped  {rel} ({state}; --all exports it anyway)")
            continue
        extra = {}
        if CheckpointStore(RunDir(run).checkpoints).has_checkpoint():
            agent, _ = load_agent(run, prefer="checkpoint")  # (its newest usable checkpoint)
            extra[WEIGHTS] = weights_bytes(agent, agent.obs_shape, agent.action_dim)
        elif (run / WEIGHTS).is_file():  # a records folder exported again
            extra[WEIGHTS] = (run / WEIGHTS).read_bytes()
        else:
            print(f"no weights {rel}: no checkpoint to take them from")
        try:
            written = export_records(run, args.out / rel, root, extra=extra)
        except FileExistsError as e:
            print(f"differs  {rel}: left as it is")
            conflicts.append(str(e))
            continue
        print(f"{'exported' if written else 'same    '} {rel} -> {args.out / rel} ({len(written)} files)")
    if conflicts:
        raise FileExistsError("; ".join(conflicts))
    return 0
