"""SIGTERM and SIGINT (preemption, Ctrl-C): the one place that installs their handlers.

* In the training loop, :class:`StopSignals` turns the first signal into a flag the loop checks
  once per agent step; the run then checkpoints and raises :class:`RunInterrupted`.
* Around the loop, ``sarl train`` installs :func:`stop_set_up`: a signal during set-up stops it
  at once, one after the run began stopping changes nothing.
* A sweep's local pool forwards them to its workers (``sarl.sweep.engines``) through
  :func:`install` and :func:`restore`.
* After an interrupted run the ``sarl`` console script :func:`ignore`\\ s them while the process
  exits (:func:`sarl.cli.console`).

Handlers are installed in the main thread only; elsewhere (e.g. a Ray trial thread) signals keep
their default action.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: Exit status of ``sarl train`` stopped by SIGTERM/SIGINT after checkpointing (EX_TEMPFAIL:
#: "try again"): ``--resume`` continues the run.
EXIT_INTERRUPTED = 75

#: The signals that stop a run with a checkpoint.
STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGTERM, signal.SIGINT)

Handler = Callable[[int, Any], None]


class RunInterrupted(Exception):
    """The run was stopped by a signal after writing a checkpoint; ``--resume`` continues it."""

    def __init__(self, run_dir: Path, signum: int, frame: int):
        self.run_dir, self.signum, self.frame = run_dir, signum, frame
        super().__init__(
            f"{signal.Signals(signum).name} at frame {frame}: checkpoint written, "
            f"continue with: sarl train --resume --run-dir {run_dir}"
        )

    def __reduce__(self) -> tuple:  # picklable across processes (sweep workers)
        return type(self), (self.run_dir, self.signum, self.frame)


def in_main_thread() -> bool:
    """Whether handlers can be installed here (Python runs them in the main thread only)."""
    return threading.current_thread() is threading.main_thread()


def install(handler: Handler | int) -> dict[int, Any]:
    """Set ``handler`` for :data:`STOP_SIGNALS`; returns the handlers it replaced (for
    :func:`restore`)."""
    return {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}


def restore(old: dict[int, Any]) -> None:
    """Put back the handlers :func:`install` returned."""
    for sig, handler in old.items():
        signal.signal(sig, handler)


def ignore() -> None:
    """Ignore :data:`STOP_SIGNALS` from now on."""
    install(signal.SIG_IGN)


class StopSignals:
    """SIGTERM/SIGINT set a flag the loop checks once per agent step (installed in the main
    thread only; elsewhere, e.g. a Ray trial thread, signals keep their default action)."""

    #: Set once a run begins to stop on a signal: a handler outside (``sarl train``'s) then lets
    #: any later signal pass, so the stop ends with its checkpoint and exit status.
    stopping = False

    def __init__(self) -> None:
        self.received: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        StopSignals.stopping = False
        if in_main_thread():
            self._old = install(self._handle)
        return self

    def _handle(self, signum: int, _frame: Any) -> None:
        # The first signal stops the run at the next agent step (or evaluation step), with a
        # checkpoint; any later one, while that is under way, changes nothing.
        if self.received is None:
            self.received = signum
        StopSignals.stopping = True

    def __exit__(self, *exc: Any) -> None:
        restore(self._old)


def stop_set_up(signum: int, _frame: object) -> None:
    """``sarl train``'s handler outside the training loop: a signal stops set-up at once
    (``KeyboardInterrupt``); one after the run began stopping (its checkpoint written, the
    process about to exit) changes nothing."""
    if not StopSignals.stopping:
        raise KeyboardInterrupt(signal.Signals(signum).name)
