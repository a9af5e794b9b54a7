"""What some environments can do beyond :class:`~sarl.envs.base.PixelEnv`, declared as Protocols.

An environment class declares a capability by deriving from its Protocol and defining its
members on the class itself; callers ask ``isinstance(env, Resumable)`` and never probe for an
attribute. :class:`~sarl.envs.dmc.DMCEnv` declares all of them (it hands each to its
:class:`~sarl.envs.dmc.DMCSimulator`, which has them all); the driving environments declare
none. (The wrappers of :mod:`sarl.envs.wrappers` read attributes they lack from the
environment they wrap; that is no declaration: a class that wants a capability checked by
type defines it.)

* :class:`Resumable`: its random streams as a JSON-ready state and back, so a checkpoint's
  resume plays the episodes the original env would have (``sarl train``).
* :class:`Reseedable`: its random streams restarted from a seed (the gymnasium adapter's
  ``reset(seed=...)``).
* :class:`ResetInfo`: the info of the last reset or step (the gymnasium adapter's ``reset``).
* :class:`VideoCounting`: the background videos of its split, by index, and how far they play
  per agent step (``sarl tsne``).
* :class:`Rerenderable`: stored physical states rendered again over any of those videos, the
  running episode undisturbed, with the task's true state and the background's pixels
  (``sarl tsne``'s states, views and controls).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Resumable(Protocol):
    """An environment whose random streams can be saved and restored (checkpoints)."""

    def rng_state(self) -> dict[str, Any]:
        """The random streams and episode counter, JSON-ready: restored with
        :meth:`set_rng_state` between episodes, the following episodes are the ones this env
        would have played."""
        ...

    def set_rng_state(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`rng_state` (the next ``reset`` starts the next episode)."""
        ...


@runtime_checkable
class Reseedable(Protocol):
    """An environment whose random streams can restart from a seed."""

    def reseed(self, seed: int) -> None:
        """Restart every random stream from ``seed``, as if the env had been built with it."""
        ...


@runtime_checkable
class ResetInfo(Protocol):
    """An environment that keeps the info of its last reset or step."""

    @property
    def last_info(self) -> dict[str, Any]:
        """The info of the last reset or step (a copy)."""
        ...


@runtime_checkable
class VideoCounting(Protocol):
    """An environment that shows its split's background videos, known by index."""

    @property
    def num_videos(self) -> int:
        """Number of background videos of the split (0 when it shows none)."""
        ...

    @property
    def video_names(self) -> list[str]:
        """Names of the split's videos, by index."""
        ...

    @property
    def video_frames_per_step(self) -> int:
        """Video frames a background advances per agent step."""
        ...


@runtime_checkable
class Rerenderable(Protocol):
    """An environment that renders stored physical states again, over any of its videos."""

    def physics_state(self) -> np.ndarray:
        """A copy of the simulator's physical state, float64 (what :meth:`render_stack` takes)."""
        ...

    def true_state(self) -> np.ndarray:
        """The task's state observation, flattened, float64 (the linear probe's target)."""
        ...

    def render_stack(
        self, states: list[np.ndarray], video: int, start_frame: int, direction: int = 1
    ) -> np.ndarray:
        """``frame_stack`` physical states rendered as one stacked observation over background
        ``video`` (-1: none) from ``start_frame``; the env's own state is restored afterwards."""
        ...

    def background_masks(self, states: list[np.ndarray]) -> np.ndarray:
        """Where a background can show in each state's image: ``(len(states), S, S)`` bool."""
        ...
