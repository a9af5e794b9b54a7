"""One run of a sweep, in a worker process or a Ray trial: its lock, its training, its outcome."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sarl.logger import last_logged_frame, recent_rate
from sarl.rundir import RunDir
from sarl.sweep.plan import RunOutcome, RunSpec, TrainFn, _done_frame, _status, decide, run_frames


@contextlib.contextmanager
def _run_lock(path: Path) -> Iterator[bool]:
    """Hold an exclusive non-blocking ``flock`` on ``path``; yields False if another process has it."""
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        while True:
            f = stack.enter_context(open(path, "a+"))
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                yield False
                return
            try:  # the holder before us may have removed the file between our open and flock
                if os.stat(path).st_ino == os.fstat(f.fileno()).st_ino:
                    break
            except FileNotFoundError:
                pass
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        try:
            yield True
        finally:
            # Removed while still held, so no lock file outlives the sweep that made it.
            with contextlib.suppress(OSError):
                path.unlink()
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _lock_held(path: Path) -> bool:
    """Whether another process holds the :func:`_run_lock` of ``path`` now (no lock file is
    created for a run that has none)."""
    if not path.exists():
        return False
    with _run_lock(path) as got:
        return not got


def dry_run_outcome(spec: RunSpec) -> RunOutcome:
    """What the sweep would do with ``spec``, touching no file (``sarl sweep --dry-run``). A run
    another process trains now is ``busy``, at the frame of its train.csv (its status.json holds
    its last checkpoint's), with its frames/s over its last 10 episodes after its seed steps
    (:func:`sarl.logger.recent_rate`) and the time that rate takes to its budget."""
    run_dir = Path(spec.run_dir)
    if _lock_held(spec.lock_path):
        rd = RunDir(run_dir)
        frame = max(_status(run_dir)[1], last_logged_frame(rd.train_csv), rd.read_progress())
        rate = recent_rate(rd.train_csv, from_step=spec.cfg.seed_steps)
        if rate is None:
            msg = f"another process trains it now (it holds {spec.lock_path.name})"
        else:
            left = _duration(max(run_frames(spec.cfg) - frame, 0) / rate)
            msg = f"another process trains it ({spec.lock_path.name}): {rate:.1f} frames/s, {left} to go"
        return RunOutcome(spec, "busy", "busy", frame, 0, 0.0, msg)
    action, msg = decide(spec)
    if action in ("skip", "recorded"):
        return RunOutcome(spec, action, "skipped", _done_frame(spec, action), 0, 0.0, msg)
    return RunOutcome(spec, action, "planned", _status(run_dir)[1], 0, 0.0, msg)


def _duration(seconds: float) -> str:
    """``seconds`` as a person reads a time left: seconds below 90, minutes below 90, else hours."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def execute_run(
    train_fn: TrainFn, spec: RunSpec, max_failures: int = 0, raise_errors: bool = False
) -> RunOutcome:
    """Train ``spec`` unless it is done, retrying up to ``max_failures`` times (resuming each time).

    Args:
        train_fn: the training function (:func:`sarl.train.train` or a stand-in).
        spec: the run.
        max_failures: retries after a failed call.
        raise_errors: re-raise the training function's exception after the last attempt (Ray
            counts trial failures this way) instead of returning a ``failed`` outcome.
    """
    from sarl.signals import RunInterrupted

    if _PREEMPTED is not None and _PREEMPTED.is_set():
        return RunOutcome(spec, "?", "interrupted", message="not started: preempted")
    t0 = time.time()
    run_dir = Path(spec.run_dir)
    with _run_lock(spec.lock_path) as got:
        if not got:
            return RunOutcome(spec, "busy", "busy", message=f"{spec.lock_path} is held by another process")
        first_action, msg = decide(spec)
        if first_action in ("skip", "recorded"):
            return RunOutcome(
                spec, first_action, "skipped", frame=_done_frame(spec, first_action), message=msg
            )
        if first_action in ("conflict", "blocked"):
            return RunOutcome(spec, first_action, first_action, message=msg)
        out = RunOutcome(spec, first_action, "failed", message=msg)
        action = first_action
        while True:
            out.attempts += 1
            try:
                train_fn(spec.cfg, run_dir, resume=action in ("resume", "extend"))
            except RunInterrupted as e:  # preempted: checkpointed; the next sweep resumes it
                out.state, out.frame, out.message = "interrupted", _status(run_dir)[1], str(e)
                out.seconds = time.time() - t0
                return out
            except Exception as e:  # noqa: BLE001 - any failure of a run is recorded, the sweep goes on
                out.errors.append(f"{type(e).__name__}: {e}")
                action, why = decide(spec)
                # not runnable: e.g. the failure left a directory without config.json
                runnable = action in ("new", "resume", "extend")
                if runnable and out.attempts <= max_failures:
                    continue
                out.state, out.frame = "failed", _status(run_dir)[1]
                out.message = out.errors[-1] if runnable else f"{out.errors[-1]}; not retried: {action} {why}"
                out.seconds = time.time() - t0
                if raise_errors:
                    raise
                return out
            state, frame, message = _status(run_dir)
            out.state, out.frame = state, frame
            out.message = message if state != "finished" else ""
            out.seconds = time.time() - t0
            return out


#: In a local sweep's worker: set once the sweep is preempted (:func:`_init_worker`). A worker
#: takes its next run from the pool's queue before the current one ends, where cancelling its
#: future cannot reach it: :func:`execute_run` reads this first and starts nothing.
_PREEMPTED: Any = None


def _init_worker(preempted: Any) -> None:
    global _PREEMPTED
    _PREEMPTED = preempted
