"""One background video: its frames (decoded once, cached), how it is framed, how it plays.

A :class:`Video` holds ``(N, S, S, 3)`` uint8 frames already fitted to the square size ``S`` at
which the environment shows them (the image size when pasted, the skybox face in the skybox).
The frames are produced on first use by the video's loader and kept in a bounded per-process
cache shared by every environment of the process (:data:`CACHE_MAX_BYTES`; stepping never
decodes a video the cache holds).

Playback is the Distracting Control Suite's: at each reset a start frame and a direction, then
one frame per physics step in that direction, bouncing at both ends (:func:`advance`). Framing
turns a non-square source frame into the square background (:func:`fit_square`).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

Framing = Literal["stretch", "crop"]
FRAMINGS: tuple[str, ...] = ("stretch", "crop")

#: Bytes of decoded frames the process keeps (least recently used dropped first, the newest
#: entry always kept). At the skybox's 200-texel face a built-in video takes 9.6 MB and all 32
#: fit; at the Suite's 800 a 100-frame DAVIS video takes 192 MB, and the bound keeps 5 of them.
CACHE_MAX_BYTES = 1 << 30

# Decoded/generated frames, keyed by (source, identity, image size, framing, ...). Shared by all
# envs in the process so that train and eval envs, or many seeds in one process, decode a video
# once (until the bound above drops it).
_CACHE: OrderedDict[tuple[Any, ...], np.ndarray] = OrderedDict()


def clear_cache() -> None:
    """Drop all cached background frames (frees memory)."""
    _CACHE.clear()


def cache_bytes() -> int:
    """Bytes held by the cache now."""
    return sum(v.nbytes for v in _CACHE.values())


def cache_get(key: tuple[Any, ...]) -> np.ndarray | None:
    """The cached array under ``key`` (now the most recently used), or None."""
    value = _CACHE.get(key)
    if value is not None:
        _CACHE.move_to_end(key)
    return value


def cache_put(key: tuple[Any, ...], value: np.ndarray) -> None:
    """Cache ``value`` under ``key``; drops the least recently used entries while the cache
    holds more than :data:`CACHE_MAX_BYTES` (never ``value`` itself)."""
    _CACHE[key] = value
    _CACHE.move_to_end(key)
    total = cache_bytes()
    while total > CACHE_MAX_BYTES and len(_CACHE) > 1:
        _, dropped = _CACHE.popitem(last=False)
        total -= dropped.nbytes


def advance(index: int, direction: int, steps: int, n: int) -> tuple[int, int]:
    """Frame index and direction after ``steps`` playback steps of an ``n``-frame video.

    The Distracting Control Suite's rule, per step: ``index += direction``; at or below 0 it
    becomes 0 and the direction +1; at or past ``n`` it becomes ``n - 1`` and the direction -1.
    So from the start the video plays 0, 1, ..., n-1, n-1, n-2, ..., 1, 0, 1, ... (the last frame
    shows twice at the turn, the first once; period ``2n - 1``).

    Args:
        index: current frame, ``0 <= index < n``.
        direction: +1 or -1.
        steps: steps to take (>= 0).
        n: number of frames (>= 1).
    """
    if n < 1:
        raise ValueError(f"a video needs at least one frame, got n={n}")
    if direction not in (-1, 1):
        raise ValueError(f"direction must be +1 or -1, got {direction}")
    if not 0 <= index < n:
        raise ValueError(f"frame index {index} out of range for a {n}-frame video")
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    if steps > 2 * n:  # skip whole periods: after one step the state is on the cycle
        index, direction = advance(index, direction, 1, n)
        steps = (steps - 1) % (2 * n - 1 if n > 1 else 2)
    for _ in range(steps):
        index += direction
        if index <= 0:
            index, direction = 0, 1
        if index >= n:
            index, direction = n - 1, -1
    return index, direction


def fit_square(img: Any, size: int, framing: str) -> np.ndarray:
    """A PIL image as a ``(size, size, 3)`` uint8 frame: the whole image resized (``stretch``)
    or its centre square (``crop``); bilinear, antialiased when downscaling."""
    from PIL import Image

    if framing not in FRAMINGS:
        raise ValueError(f"unknown video framing {framing!r}; valid: {list(FRAMINGS)}")
    if framing == "crop":
        w, h = img.size
        s = min(w, h)
        left, top = (w - s) // 2, (h - s) // 2
        img = img.crop((left, top, left + s, top + s))
    # PIL's resampling filters widen their support when downscaling, so this is antialiased.
    return np.asarray(img.convert("RGB").resize((size, size), Image.Resampling.BILINEAR), dtype=np.uint8)


def fit_frames(frames: np.ndarray, size: int, framing: str) -> np.ndarray:
    """:func:`fit_square` for each ``(H, W, 3)`` uint8 frame of ``frames``: ``(N, size, size, 3)``."""
    from PIL import Image

    if frames.shape[1:3] == (size, size):
        return frames
    return np.stack([fit_square(Image.fromarray(f), size, framing) for f in frames])


class Video:
    """One background video of a split.

    Attributes:
        name: identifier (``bear``, ``builtin/astronaut-pan``, a file stem, ...).
        sources: what it is made from (still images / generators / files); used to check that
            train and evaluation sets are disjoint.
    """

    def __init__(
        self, name: str, sources: tuple[str, ...], key: tuple[Any, ...], loader: Callable[[], np.ndarray]
    ) -> None:
        self.name = name
        self.sources = sources
        self._key = key
        self._loader = loader

    @property
    def frames(self) -> np.ndarray:
        """``(N, S, S, 3)`` uint8 frames (loaded on first access, then cached)."""
        frames = cache_get(self._key)
        if frames is None:
            frames = np.ascontiguousarray(self._loader(), dtype=np.uint8)
            if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
                raise ValueError(f"background video {self.name!r} produced frames of shape {frames.shape}")
            frames.setflags(write=False)
            cache_put(self._key, frames)
        return frames

    @property
    def num_frames(self) -> int:
        """Number of frames (loads the video)."""
        return len(self.frames)

    def __repr__(self) -> str:
        return f"Video({self.name!r})"
