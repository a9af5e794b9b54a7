"""One background video: its frames (decoded once, cached), how it is framed, how it plays.

A :class:`Video` holds ``(N, S, S, 3)`` uint8 frames already fitted to the square size ``S`` at
which the environment shows them (the image size when pasted, the skybox face in the skybox).
The frames are produced on first use by the video's loader and kept in a bounded per-process
cache shared by every environment of the process (:data:`CACHE_MAX_BYTES`; stepping never
decodes a video the cache holds).

Playback is the Distracting Control Suite's: at each reset a start frame and a direction, then
one frame per physics step in that direction, bouncing at both ends (:func:`advance`). Framing
turns a non-square source frame into the square background (:func:`fit_square`), resized as
the Suite resizes frames into its texture (:func:`resize_bilinear`: OpenCV's bilinear, bit for
bit) or, for the pasted backgrounds, with PIL's antialiased bilinear.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

Framing = Literal["stretch", "crop"]
FRAMINGS: tuple[str, ...] = ("stretch", "crop")

#: How a frame is resized to the square: ``bilinear``, the Distracting Control Suite's
#: ``cv2.resize(..., interpolation=cv2.INTER_LINEAR)`` (no antialiasing, :func:`resize_bilinear`),
#: for skybox textures; ``antialiased``, PIL's bilinear, whose support widens when it
#: downscales, for the pasted backgrounds.
Resize = Literal["bilinear", "antialiased"]
RESIZES: tuple[str, ...] = ("bilinear", "antialiased")

# OpenCV's fixed-point bilinear: weights in units of 1/2048 (INTER_RESIZE_COEF_BITS = 11).
_COEF_BITS = 11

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


def _linear_taps(src: int, dst: int, clamp: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """OpenCV's bilinear taps along one axis: for each output index the two source indices and
    their weights (in 1/2048, rounded from float32 as OpenCV rounds them). ``clamp`` (columns):
    a tap left of the first or right of the last source index becomes that index with weight
    1; rows keep their fractional weights and only the indices are clamped."""
    scale = 1.0 / (dst / src)
    f = ((np.arange(dst) + 0.5) * scale - 0.5).astype(np.float32)
    first = np.floor(f).astype(np.int64)
    f = f - first.astype(np.float32)
    if clamp:
        low, high = first < 0, first >= src - 1
        f[low | high] = 0.0
        first[low], first[high] = 0, src - 1
    one = np.float32(1 << _COEF_BITS)
    w0 = np.rint((np.float32(1.0) - f) * one).astype(np.int32)
    w1 = np.rint(f * one).astype(np.int32)
    return np.clip(first, 0, src - 1), np.clip(first + 1, 0, src - 1), w0, w1


def resize_bilinear(frame: np.ndarray, height: int, width: int) -> np.ndarray:
    """``frame`` resized to ``(height, width)`` as OpenCV's ``cv2.resize(frame, (width, height),
    interpolation=cv2.INTER_LINEAR)`` resizes it, bit for bit: the Distracting Control Suite's
    resize of each frame into its skybox texture. Bilinear with half-pixel centres and no
    antialiasing (each output pixel reads 2x2 source pixels, whatever the scale), in OpenCV's
    fixed-point arithmetic for 8-bit images; a 2:1 reduction on both axes averages 2x2 blocks,
    as OpenCV does there (``tests/envs/test_backgrounds.py`` checks both against OpenCV's outputs).

    Args:
        frame: ``(H, W, C)`` uint8.
        height, width: the output size, >= 1.

    Returns:
        ``(height, width, C)`` uint8.
    """
    if frame.ndim != 3 or frame.dtype != np.uint8:
        raise ValueError(f"resize_bilinear needs an (H, W, C) uint8 frame, got {frame.shape} {frame.dtype}")
    if height < 1 or width < 1:
        raise ValueError(f"resize_bilinear needs an output size >= 1, got {height}x{width}")
    h, w = frame.shape[:2]
    if (h, w) == (2 * height, 2 * width):  # OpenCV takes its area average here
        v = frame.astype(np.int32)
        total = v[0::2, 0::2] + v[0::2, 1::2] + v[1::2, 0::2] + v[1::2, 1::2]
        return ((total + 2) >> 2).astype(np.uint8)
    x0, x1, a0, a1 = _linear_taps(w, width, clamp=True)
    y0, y1, b0, b1 = _linear_taps(h, height, clamp=False)
    v = frame.astype(np.int32)
    rows = v[:, x0] * a0[None, :, None] + v[:, x1] * a1[None, :, None]  # (h, width, C), x 2048
    # The vertical pass as OpenCV's vectorised 8-bit path computes it: 16-bit products keeping
    # their high halves, then a rounding shift (22 bits in all).
    top = ((rows[y0] >> 4) * b0[:, None, None]) >> 16
    bottom = ((rows[y1] >> 4) * b1[:, None, None]) >> 16
    return np.clip((top + bottom + 2) >> 2, 0, 255).astype(np.uint8)


def fit_square(img: Any, size: int, framing: str, resize: str = "bilinear") -> np.ndarray:
    """A PIL image as a ``(size, size, 3)`` uint8 frame: the whole image resized (``stretch``)
    or its centre square (``crop``), by ``resize`` (:data:`RESIZES`): ``bilinear``, the Suite's
    (:func:`resize_bilinear`), or ``antialiased``, PIL's bilinear, antialiased when downscaling."""
    from PIL import Image

    if framing not in FRAMINGS:
        raise ValueError(f"unknown video framing {framing!r}; valid: {list(FRAMINGS)}")
    if resize not in RESIZES:
        raise ValueError(f"unknown frame resize {resize!r}; valid: {list(RESIZES)}")
    if framing == "crop":
        w, h = img.size
        s = min(w, h)
        left, top = (w - s) // 2, (h - s) // 2
        img = img.crop((left, top, left + s, top + s))
    img = img.convert("RGB")
    if resize == "bilinear":
        frame = np.asarray(img, dtype=np.uint8)
        return frame if frame.shape[:2] == (size, size) else resize_bilinear(frame, size, size)
    # PIL's resampling filters widen their support when downscaling, so this is antialiased.
    return np.asarray(img.resize((size, size), Image.Resampling.BILINEAR), dtype=np.uint8)


def fit_frames(frames: np.ndarray, size: int, framing: str, resize: str = "bilinear") -> np.ndarray:
    """:func:`fit_square` for each ``(H, W, 3)`` uint8 frame of ``frames``: ``(N, size, size, 3)``."""
    from PIL import Image

    if frames.shape[1:3] == (size, size):
        return frames
    return np.stack([fit_square(Image.fromarray(f), size, framing, resize) for f in frames])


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
