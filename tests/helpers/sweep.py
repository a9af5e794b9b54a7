"""Sweeps: a real, tiny training function with sarl.train.train's contract (tests/sweep/test_sweep.py,
tests/sweep/test_ray.py)."""

from __future__ import annotations

import os
from pathlib import Path

EVAL_EVERY = 1000


def inject_failures(runs: Path, task: str, method: str, first: int) -> None:
    """Make the first ``first`` calls of each (task, method) run raise after their first
    evaluation and checkpoint (counted per seed in ``.fails-seed<N>`` beside the runs)."""
    d = runs / task / method
    d.mkdir(parents=True, exist_ok=True)
    (d / ".fail-first").write_text(str(first))


def fake_train(cfg, run_dir, resume: bool = False) -> dict:
    """A real, tiny training function with ``sarl.train.train``'s signature and contract, on the
    real run directory (:class:`sarl.rundir.RunDir`) and checkpoint store.

    Evaluates every 1000 frames (return = 10 * seed + frame / 1000 on both background sets) and
    checkpoints the frame reached. :func:`inject_failures` makes calls raise after the first
    evaluation and checkpoint; a ``.die-early`` file beside the runs makes a call fail before the
    run directory is a run (a stray file in it). Every call is logged to
    ``<run_dir>/../calls.log``.
    """
    from sarl.checkpoint import CheckpointStore
    from sarl.logger import CSVLog
    from sarl.rundir import RunDir

    run_dir = Path(run_dir)
    rd = RunDir(run_dir)
    if (run_dir.parent / ".die-early").exists():  # fails before writing config.json
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "core").write_text("x")
        raise OSError("died early")
    rd.prepare(cfg, resume)
    store = CheckpointStore(rd.checkpoints)
    start = store.latest_state()["counters"]["frame"] if resume and store.has_checkpoint() else 0
    with open(run_dir.parent / "calls.log", "a") as f:
        f.write(f"seed={cfg.seed} resume={resume} start={start} pid={os.getpid()}\n")
    rd.write_config(cfg)
    ar = cfg.env.resolved_action_repeat
    total = (cfg.frames // ar) * ar
    rd.write_status("running", start, start // ar, total)
    log = CSVLog(rd.eval_csv)
    log.truncate_after(start // ar)  # drop rows after the checkpoint, like sarl.train
    plan = run_dir.parent / ".fail-first"
    fails = run_dir.parent / f".fails-seed{cfg.seed}"
    for frame in range(start + EVAL_EVERY, total + 1, EVAL_EVERY):
        for bg in ("train", "unseen"):
            log.write(
                {
                    "frame": frame,
                    "step": frame // ar,
                    "background": bg,
                    "episode": 0,
                    "return": 10 * cfg.seed + frame / 1000,
                    "length": 1000 // ar,
                }
            )
        store.save({"counters": {"frame": frame}}, frame // ar)
        failed = int(fails.read_text()) if fails.exists() else 0
        if plan.exists() and failed < int(plan.read_text()):
            fails.write_text(str(failed + 1))
            rd.write_status("failed", frame, frame // ar, total, "RuntimeError: boom")
            raise RuntimeError("boom")
    rd.write_status("finished", total, total // ar, total)
    return {"frames": total}


def calls(runs: Path, task: str, method: str) -> list[str]:
    log = runs / task / method / "calls.log"
    return (
        [
            " ".join(x for x in line.split() if not x.startswith("pid="))
            for line in log.read_text().splitlines()
        ]
        if log.exists()
        else []
    )
