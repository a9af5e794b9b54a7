"""sarl.signals: the SIGTERM/SIGINT handlers of the training loop, of ``sarl train``'s set-up and
of the console script. (The end-to-end stops: test_train.py's ``test_sigterm_...`` and
``test_two_signals_...``, tests/sweep/test_sweep.py's preemption tests.)"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from sarl import signals
from sarl.signals import EXIT_INTERRUPTED, RunInterrupted, StopSignals, stop_set_up


def test_the_first_signal_is_kept_a_later_one_changes_nothing_and_the_handlers_go_back():
    before = {sig: signal.getsignal(sig) for sig in signals.STOP_SIGNALS}
    with StopSignals() as stop:
        assert not StopSignals.stopping and stop.received is None
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.received == signal.SIGTERM and StopSignals.stopping
        os.kill(os.getpid(), signal.SIGINT)  # a second one while the first is being handled
        assert stop.received == signal.SIGTERM
    assert {sig: signal.getsignal(sig) for sig in signals.STOP_SIGNALS} == before
    StopSignals.stopping = False


def test_outside_the_main_thread_no_handler_is_installed():
    before = {sig: signal.getsignal(sig) for sig in signals.STOP_SIGNALS}
    seen = []

    def enter() -> None:
        with StopSignals() as stop:
            seen.append({sig: signal.getsignal(sig) for sig in signals.STOP_SIGNALS})
            seen.append(stop.received)

    t = threading.Thread(target=enter)
    t.start()
    t.join()
    assert seen == [before, None]


def test_set_up_stops_at_a_signal_unless_the_run_is_already_stopping():
    with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
        stop_set_up(signal.SIGTERM, None)
    StopSignals.stopping = True
    try:
        stop_set_up(signal.SIGINT, None)  # the run's checkpoint is written: let it exit
    finally:
        StopSignals.stopping = False


def test_install_and_restore_both_signals():
    def handler(signum: int, frame: object) -> None:
        pass

    old = signals.install(handler)
    try:
        assert set(old) == {signal.SIGTERM, signal.SIGINT}
        assert all(signal.getsignal(sig) is handler for sig in signals.STOP_SIGNALS)
    finally:
        signals.restore(old)
    assert {sig: signal.getsignal(sig) for sig in signals.STOP_SIGNALS} == old


def test_run_interrupted_says_how_to_resume_and_crosses_processes():
    e = RunInterrupted(Path("runs/x"), signal.SIGTERM, 1040)
    assert (
        str(e)
        == "SIGTERM at frame 1040: checkpoint written, continue with: sarl train --resume --run-dir runs/x"
    )
    back = pickle.loads(pickle.dumps(e))
    assert (back.run_dir, back.signum, back.frame) == (Path("runs/x"), signal.SIGTERM, 1040)
    assert EXIT_INTERRUPTED == 75


def test_the_console_script_ignores_signals_after_an_interrupted_run():
    """After exit status 75 the process ignores SIGTERM/SIGINT while it exits; after any other
    status the handlers stay as they were."""
    probe = """
import signal, sys
import sarl.cli
from sarl import signals
sarl.cli.main = lambda: int(sys.argv[1])
for sig in (signal.SIGTERM, signal.SIGINT):  # (a background job's shell hands SIGINT on ignored)
    signal.signal(sig, signal.SIG_DFL)
rc = sarl.cli.console()
print(rc, *(signal.getsignal(sig) is signal.SIG_IGN for sig in (signal.SIGTERM, signal.SIGINT)))
"""
    out = [
        subprocess.run(
            [sys.executable, "-c", probe, str(rc)], capture_output=True, text=True, timeout=60, check=True
        ).stdout.split()
        for rc in (EXIT_INTERRUPTED, 0)
    ]
    assert out == [["75", "True", "True"], ["0", "False", "False"]]
