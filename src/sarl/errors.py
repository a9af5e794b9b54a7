"""The error a user can fix outside sarl: what was asked needs something this machine lacks or
an outside service did not give (a GL library, an optional extra, a CARLA server or one of its
cameras). The message says what to install, start or change. ``sarl`` commands print it as one
line; any other ``RuntimeError`` is a fault and keeps its traceback."""

from __future__ import annotations


class SetupError(RuntimeError):
    """Something outside sarl is missing or failed; the message says what to install or start."""
