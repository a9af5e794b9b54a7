"""The stand-in's procedural textures: value noise, mip chains, and the sceneries around the road.

Part of the embedded driving stand-in (:mod:`sarl.envs.driving.highway`; docs/driving.md). The
scenery is the natural-looking "video" around the road: a ground texture with a skyline, which
the renderer (:mod:`sarl.envs.driving.panorama`) animates with wind gusts rippling over the ground
and cloud shadows drifting across everything. Training: ``meadow``, ``farmland`` (``steppe`` as a
third); unseen: ``autumn_forest``, ``desert``, ``snowfield`` (disjoint). Each scenery is a fixed
function of its name (a fixed asset, like a video).
"""

from __future__ import annotations

import functools
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


def upsample_wrap(grid: np.ndarray, n: int) -> np.ndarray:
    """Smooth periodic upsampling of a ``(c,)`` or ``(c, c)`` grid to ``n`` samples per axis."""
    c = grid.shape[0]
    u = (np.arange(n) + 0.5) * c / n - 0.5
    i0 = np.floor(u).astype(np.int64)
    f = u - i0
    f = f * f * (3 - 2 * f)
    i0 %= c
    i1 = (i0 + 1) % c
    g = grid[i0] * (1 - f).reshape(-1, *([1] * (grid.ndim - 1))) + grid[i1] * f.reshape(
        -1, *([1] * (grid.ndim - 1))
    )
    if grid.ndim == 2:
        g = g[:, i0] * (1 - f)[None, :] + g[:, i1] * f[None, :]
    return g


def noise(rng: np.random.Generator, n: int, cells: int, octaves: int = 4, dims: int = 2) -> np.ndarray:
    """Tileable value noise in [0, 1], ``(n, n)`` (dims=2) or ``(n,)`` (dims=1), float32."""
    out = np.zeros((n,) * dims)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        c = cells * 2**o
        if c > n:
            break
        out += amp * upsample_wrap(rng.random((c,) * dims), n)
        total += amp
        amp *= 0.5
    out /= total
    lo, hi = out.min(), out.max()
    return ((out - lo) / max(hi - lo, 1e-9)).astype(np.float32)


def gradient(x: np.ndarray, colors: list[tuple[int, int, int]]) -> np.ndarray:
    """Map ``x`` in [0, 1] through evenly spaced colour stops -> ``x.shape + (3,)`` float32."""
    stops = np.linspace(0, 1, len(colors))
    cols = np.asarray(colors, dtype=np.float32)
    return np.stack([np.interp(x, stops, cols[:, k]) for k in range(3)], axis=-1).astype(np.float32)


def mips(tex: np.ndarray, levels: int) -> list[np.ndarray]:
    """Box-filtered mip chain of a ``(n, n, 3)`` texture (n divisible by 2**(levels-1))."""
    out = [tex]
    for _ in range(levels - 1):
        t = out[-1]
        h, w = t.shape[0] // 2, t.shape[1] // 2
        out.append(t[: 2 * h, : 2 * w].reshape(h, 2, w, 2, *t.shape[2:]).mean(axis=(1, 3)))
    return out


TEX_SIZE = 256
"""Scenery ground texture side, px (level 0)."""
TEX_PX_PER_M = 4.0
"""Scenery texture resolution at level 0 (one tile = 64 m)."""
MIP_LEVELS = 5


@dataclass
class Scenery:
    """One scenery: ground texture mips (float32 RGB 0-255), skyline (degrees over 1440 azimuth
    bins of world azimuth) and its colour, and how strongly wind gusts ripple the ground."""

    name: str
    ground: list[np.ndarray]
    skyline: np.ndarray
    skyline_color: np.ndarray
    gust: float

    def __post_init__(self) -> None:
        self.ground_side = [t.shape[0] for t in self.ground]
        self.ground_flat = [np.ascontiguousarray(t.reshape(-1, 3), dtype=np.float32) for t in self.ground]


def _ground_meadow(rng: np.random.Generator, n: int) -> np.ndarray:
    base = gradient(noise(rng, n, 4, 5), [(40, 82, 32), (72, 118, 44), (108, 148, 58)])
    base *= (0.82 + 0.36 * noise(rng, n, 64, 2))[..., None]
    flowers = noise(rng, n, 128, 1) > 0.92
    base[flowers] = (0.5 * base[flowers] + 0.5 * np.array([230, 214, 110])).astype(np.float32)
    return base


def _ground_farmland(rng: np.random.Generator, n: int) -> np.ndarray:
    cells = 4  # 16 m fields
    ids = rng.integers(0, 4, (cells, cells))
    idx = np.arange(n) * cells // n
    field = ids[idx[:, None], idx[None, :]]
    palette = np.array([(196, 172, 92), (92, 138, 50), (128, 96, 60), (166, 174, 72)], dtype=np.float32)
    col = palette[field]
    yy, xx = np.mgrid[0:n, 0:n]
    rows = np.where(field % 2 == 0, np.sin(xx * 2 * np.pi / 6), np.sin(yy * 2 * np.pi / 6))
    col *= (0.9 + 0.08 * rows + 0.2 * (noise(rng, n, 32, 3) - 0.5))[..., None]
    return col


def _ground_steppe(rng: np.random.Generator, n: int) -> np.ndarray:
    col = gradient(noise(rng, n, 8, 5), [(92, 94, 52), (136, 126, 76), (160, 142, 90)])
    bush = noise(rng, n, 32, 2) > 0.78
    col[bush] = np.array([58, 70, 40], dtype=np.float32)
    return col * (0.9 + 0.2 * noise(rng, n, 128, 1))[..., None]


def _ground_autumn(rng: np.random.Generator, n: int) -> np.ndarray:
    n1 = noise(rng, n, 16, 3)
    col = gradient(n1, [(92, 56, 30), (150, 44, 28), (200, 96, 34), (224, 166, 60), (120, 70, 32)])
    gaps = noise(rng, n, 32, 2) < 0.2
    col[gaps] *= 0.45
    return col * (0.85 + 0.3 * noise(rng, n, 128, 1))[..., None]


def _ground_desert(rng: np.random.Generator, n: int) -> np.ndarray:
    n1 = noise(rng, n, 4, 4)
    xx = np.arange(n, dtype=np.float32)[None, :]  # dune ripples across x, bent by the noise
    ripples = 0.5 + 0.5 * np.sin(2 * np.pi * (xx / 9.0 + 5.0 * n1))
    col = gradient(n1, [(188, 148, 98), (214, 184, 136), (226, 200, 150)])
    return col * (0.9 + 0.12 * ripples)[..., None]


def _ground_snow(rng: np.random.Generator, n: int) -> np.ndarray:
    col = gradient(noise(rng, n, 8, 5), [(196, 206, 226), (226, 232, 244), (246, 248, 252)])
    rocks = noise(rng, n, 32, 3) > 0.82
    col[rocks] = np.array([86, 86, 92], dtype=np.float32)
    return col


def _ground_plain(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.full((n, n, 3), (78, 118, 58), dtype=np.float32)


def _sky_rolling(
    rng: np.random.Generator,
    n: int,
    base: float,
    amp: float,
    cells: int,
    octaves: int = 3,
    power: float = 1.0,
) -> np.ndarray:
    return base + amp * noise(rng, n, cells, octaves, dims=1) ** power


_SCENERY_SPECS: dict[str, tuple[Callable[..., np.ndarray], Callable[..., np.ndarray], tuple, float]] = {
    # name: (ground texture, skyline elevation (deg) over azimuth, skyline colour, gust strength)
    "meadow": (_ground_meadow, lambda r, n: _sky_rolling(r, n, 0.3, 2.2, 6), (96, 128, 104), 1.0),
    "farmland": (_ground_farmland, lambda r, n: _sky_rolling(r, n, 0.6, 1.0, 96, 2), (46, 72, 44), 0.8),
    "steppe": (_ground_steppe, lambda r, n: _sky_rolling(r, n, 0.2, 1.6, 4), (128, 136, 150), 1.0),
    "autumn_forest": (_ground_autumn, lambda r, n: _sky_rolling(r, n, 1.2, 1.8, 64, 2), (110, 60, 36), 0.7),
    "desert": (
        _ground_desert,
        lambda r, n: 0.2 + np.clip(6.0 * noise(r, n, 8, 3, dims=1) - 2.0, 0.0, 2.6),
        (176, 104, 72),
        0.5,
    ),
    "snowfield": (
        _ground_snow,
        lambda r, n: _sky_rolling(r, n, 0.5, 6.0, 12, 4, power=2.0),
        (214, 220, 232),
        0.4,
    ),
    "plain": (_ground_plain, lambda r, n: np.zeros(n), (96, 128, 104), 0.0),
}
#: Scenery sets per split (disjoint). Training uses the first ``num_train_sceneries`` (default 2).
TRAIN_SCENERIES: tuple[str, ...] = ("meadow", "farmland", "steppe")
UNSEEN_SCENERIES: tuple[str, ...] = ("autumn_forest", "desert", "snowfield")
SKYLINE_BINS = 1440


@functools.cache
def make_scenery(name: str) -> Scenery:
    """Build a scenery; each name always gives the same textures (a fixed asset, like a video).

    Cached and shared between environments: treat it as read-only.
    """
    if name not in _SCENERY_SPECS:
        raise ValueError(f"unknown scenery {name!r}; known: {sorted(_SCENERY_SPECS)}")
    ground_fn, sky_fn, sky_col, gust = _SCENERY_SPECS[name]
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    ground = np.clip(ground_fn(rng, TEX_SIZE), 0, 255).astype(np.float32)
    return Scenery(
        name=name,
        ground=mips(ground, MIP_LEVELS),
        skyline=np.radians(np.asarray(sky_fn(rng, SKYLINE_BINS), dtype=np.float32)),
        skyline_color=np.asarray(sky_col, dtype=np.float32),
        gust=gust,
    )
