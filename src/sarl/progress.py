"""Progress bars in frames for hours-long training (``sarl train``'s and ``sarl sweep``'s).

Their rate is tqdm's average since the bar started over the frames past ``bar.initial``
(``smoothing=0``: ``(n - initial) / elapsed``), not its moving average: a run's agent steps come
a second apart with evaluations minutes long between them, and a moving average over those jumps
at every evaluation. Frames that cost no training (those already trained when a run resumes, the
random seed steps, some 100x faster than training steps) go into ``initial``: counted as done,
not into the rate, so the ETA does not start hours short.
"""

from __future__ import annotations

import sys
from typing import Any


def frame_bar(total: int, done: int, desc: str, enabled: bool = True) -> Any:
    """A tqdm bar (``tqdm.auto``: a widget in a notebook) over ``total`` frames, ``done`` of them
    done, on stderr. Move ``bar.initial`` up over frames that come at no training cost, before
    the refresh that shows them (see the module docstring)."""
    from tqdm.auto import tqdm

    return tqdm(
        total=total,
        initial=done,
        unit="frame",
        unit_scale=True,
        desc=desc,
        disable=not enabled,
        file=sys.stderr,
        dynamic_ncols=True,
        smoothing=0,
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
