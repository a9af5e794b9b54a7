"""Progress bars in frames for hours-long training (``sarl train``'s and ``sarl sweep``'s).

Their rate and ETA come from a recent window (:class:`RecentRate`) over the frames that cost
training: the frames trained in the last half of the time since training began (at least the
last :data:`MIN_WINDOW_S` seconds). A window that long spans the minutes-long evaluations
between training steps, where a moving average over single updates would jump at every one,
and still follows a rate that changes over the run.

Frames that cost no training (those already trained when a run resumes, the random seed steps,
some 100x faster than training steps) go into the bar's ``initial``: counted as done, not into
the rate, and the window starts when training does, so neither the seed frames nor the time
they took moves the ETA.
"""

from __future__ import annotations

import functools
import sys
from collections import deque
from typing import Any

#: The rate window is the last :data:`WINDOW_FRACTION` of the time since training began, and at
#: least this many seconds.
MIN_WINDOW_S = 60.0
#: See :data:`MIN_WINDOW_S`.
WINDOW_FRACTION = 0.5
#: The most time points a :class:`RecentRate` keeps (spaced over the time since training began).
MAX_SAMPLES = 1000


class RecentRate:
    """The rate of a growing count (frames trained) over a recent window of time.

    :meth:`add` the count at each time; :meth:`rate` is the count gained over the window ending
    at the last point, per second: the window is the last :data:`WINDOW_FRACTION` of the time
    since the count last stood at 0 (training began), at least :data:`MIN_WINDOW_S`."""

    def __init__(
        self,
        min_window_s: float = MIN_WINDOW_S,
        fraction: float = WINDOW_FRACTION,
        max_samples: int = MAX_SAMPLES,
    ):
        self.min_window_s, self.fraction, self.max_samples = min_window_s, fraction, max_samples
        self.start: float | None = None  # when the count last stood at 0
        self.points: deque[tuple[float, float]] = deque()
        self.last: tuple[float, float] | None = None

    def add(self, t: float, count: float) -> None:
        """The count at time ``t`` (seconds, not decreasing). A count of 0, or one below the
        last, starts the window again."""
        if count <= 0 or self.last is None or count < self.last[1]:
            self.start, self.points, self.last = t, deque([(t, max(count, 0.0))]), (t, max(count, 0.0))
            return
        self.last = (t, count)
        assert self.start is not None  # set with self.last
        if t - self.points[-1][0] >= (t - self.start) / self.max_samples:
            self.points.append((t, count))
        since = self._since(t)
        while len(self.points) > 1 and self.points[1][0] <= since:
            self.points.popleft()  # (the window's start only moves on)

    def _since(self, t: float) -> float:
        assert self.start is not None
        return t - max(self.min_window_s, self.fraction * (t - self.start))

    def rate(self) -> float | None:
        """Count per second over the window; ``None`` before any count was gained in it."""
        if self.last is None:
            return None
        t, count = self.last
        t0, c0 = self.points[0]
        if t <= t0 or count <= c0:
            return None
        return (count - c0) / (t - t0)


@functools.cache
def _bar_class() -> type:
    """``tqdm.auto.tqdm`` (a widget in a notebook) whose rate is its :class:`RecentRate` over the
    frames past ``initial``."""
    from tqdm.auto import tqdm

    class FrameBar(tqdm):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            self.recent = RecentRate()
            super().__init__(*args, **kwargs)

        @property
        def format_dict(self) -> dict[str, Any]:
            d = super().format_dict
            self.recent.add(self._time(), d["n"] - d["initial"])
            # a rate of 0 shows as '?': nothing trained in the window yet
            return {**d, "rate": self.recent.rate() or 0.0}

    return FrameBar


def frame_bar(total: int, done: int, desc: str, enabled: bool = True) -> Any:
    """A tqdm bar over ``total`` frames, ``done`` of them done, on stderr, its rate and ETA from
    the recent window (see the module docstring). Move ``bar.initial`` up over frames that come
    at no training cost, before the refresh that shows them."""
    return _bar_class()(
        total=total,
        initial=done,
        unit="frame",
        unit_scale=True,
        desc=desc,
        disable=not enabled,
        file=sys.stderr,
        dynamic_ncols=True,
        smoothing=0,  # (tqdm's own moving average: unused, the rate is the window's)
        miniters=1,  # tqdm would learn its print interval from the fast seed steps
    )


class TrainBar:
    """The bar of one training run: frames from ``done`` (a resumed run's) to ``total``; the
    first ``seed_frames`` (random actions, no updates) count as done, not into the rate."""

    def __init__(self, desc: str, total: int, done: int, seed_frames: int):
        self.free_below = min(max(done, seed_frames), total)
        self.bar = frame_bar(total, done, desc)

    def advance(self, frames: int) -> None:
        """``frames`` more frames; the bar redraws at most every 0.1 s (tqdm's ``mininterval``)."""
        self.bar.initial = min(self.bar.n + frames, self.free_below)
        self.bar.update(frames)

    def set_postfix(self, values: dict[str, str]) -> None:
        """Show ``values`` after the bar from its next redraw on."""
        self.bar.set_postfix(values, refresh=False)

    def close(self) -> None:
        self.bar.close()
