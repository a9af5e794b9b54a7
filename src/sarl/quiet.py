"""Quiet by default: known third-party noise is filtered where it is raised.

A run prints its progress bar, its results and real errors. Messages that third-party code
emits on every environment it builds, and that say nothing about the run, are dropped by a
``logging.Filter`` attached to the emitting logger only while sarl calls that code (never a
global ``warnings`` or logging switch-off). ``sarl --verbose ...`` (or ``SARL_VERBOSE=1``,
inherited by sweep workers) shows everything.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator

#: (logger name, message substring, why it is noise). dm_control's cheetah model uses the
#: ``settotalmass`` compiler attribute, which MuJoCo 3.3+ deprecates; dm_control passes MuJoCo's
#: warning to absl logging once per model compile, i.e. for every cheetah env built.
KNOWN_NOISE: tuple[tuple[str, str, str], ...] = (
    (
        "absl",
        "compiler attribute 'settotalmass' is deprecated",
        "dm_control's cheetah model; harmless, printed for every env built",
    ),
)

ENV_VAR = "SARL_VERBOSE"


def verbose() -> bool:
    """True when everything should be shown (``--verbose`` / ``SARL_VERBOSE=1``)."""
    return os.environ.get(ENV_VAR, "") not in ("", "0")


def set_verbose(on: bool) -> None:
    """Show (``True``) or filter (``False``) known noise, here and in child processes."""
    os.environ[ENV_VAR] = "1" if on else "0"


class _DropKnown(logging.Filter):
    def __init__(self, substrings: tuple[str, ...]):
        super().__init__()
        self.substrings = substrings

    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        return not any(s in msg for s in self.substrings)


@contextlib.contextmanager
def known_noise_filtered() -> Iterator[None]:
    """While the block runs, drop :data:`KNOWN_NOISE` from the loggers that emit it (unless
    :func:`verbose`)."""
    if verbose():
        yield
        return
    installed = []
    for name in sorted({n for n, _, _ in KNOWN_NOISE}):
        f = _DropKnown(tuple(s for n, s, _ in KNOWN_NOISE if n == name))
        logging.getLogger(name).addFilter(f)
        installed.append((name, f))
    try:
        yield
    finally:
        for name, f in installed:
            logging.getLogger(name).removeFilter(f)
