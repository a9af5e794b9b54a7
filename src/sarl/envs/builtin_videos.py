"""The built-in background videos: generated from still images that installed packages ship,
and procedurally, so the benchmark needs no download.

Each video is a fixed function of its name (its own seed): the set is a data set, not a per-run
draw. Still videos move a virtual camera over a still (pans, zooms, rotations, hand-held shake,
scrolls, multi-shot cuts, optionally a moving foreground sprite); procedural videos are plasma,
colour blobs, noise clouds and ripples. The training and evaluation recipes share no still and
no generator. Frames are generated on a 16:9 canvas (the shape of DAVIS' 854x480 frames), so
``DMCEnvConfig.video_framing`` treats built-in and DAVIS videos alike.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sarl.envs.video import cache_get, cache_put

#: Frames per built-in video.
BUILTIN_NUM_FRAMES = 80

#: Width / height of the built-in videos' canvas (DAVIS 2017's 854x480).
ASPECT = 854 / 480

# Still images that ship inside installed packages (no network): name -> (package, file).
# skimage.data functions that would download through pooch are deliberately absent.
STILLS: dict[str, tuple[str, str]] = {
    "astronaut": ("skimage", "astronaut.png"),
    "chelsea": ("skimage", "chelsea.png"),
    "coffee": ("skimage", "coffee.png"),
    "rocket": ("skimage", "rocket.jpg"),
    "hubble": ("skimage", "hubble_deep_field.jpg"),
    "ihc": ("skimage", "ihc.png"),
    "retina": ("skimage", "retina.jpg"),
    "colorwheel": ("skimage", "color.png"),
    "motorcycle_left": ("skimage", "motorcycle_left.png"),
    "motorcycle_right": ("skimage", "motorcycle_right.png"),
    "logo": ("skimage", "logo.png"),
    "brick": ("skimage", "brick.png"),
    "camera": ("skimage", "camera.png"),
    "cell": ("skimage", "cell.png"),
    "coins": ("skimage", "coins.png"),
    "grass": ("skimage", "grass.png"),
    "gravel": ("skimage", "gravel.png"),
    "moon": ("skimage", "moon.png"),
    "page": ("skimage", "page.png"),
    "text": ("skimage", "text.png"),
    "clock": ("skimage", "clock_motion.png"),
    "grace_hopper": ("matplotlib", "grace_hopper.jpg"),
    "present": ("matplotlib", "Minduka_Present_Blue_Pack.png"),
}


def still_path(name: str) -> Path:
    """On-disk path of a built-in still (inside scikit-image's or matplotlib's package data)."""
    if name not in STILLS:
        raise ValueError(f"unknown built-in still {name!r}; valid: {sorted(STILLS)}")
    package, file = STILLS[name]
    if package == "skimage":
        import skimage.data

        base = Path(skimage.data.data_dir)
    else:
        import matplotlib

        base = Path(matplotlib.get_data_path()) / "sample_data"
    path = base / file
    if not path.is_file():
        raise FileNotFoundError(f"built-in background still {name!r} is missing from its package: {path}")
    return path


def _load_still(name: str, short_side: int) -> tuple[np.ndarray, np.ndarray | None]:
    """A still as float32 RGB in [0, 1] with its short side resized to ``short_side``.

    Returns ``(rgb, alpha)``; ``alpha`` is ``(H, W)`` for images with transparency, else None.
    Grey images come back with 3 equal channels (callers tint them).
    """
    from PIL import Image

    key = ("still", name, short_side)
    cached = cache_get(key)
    if cached is None:
        with Image.open(still_path(name)) as file:
            img = file.convert("RGBA")
            w, h = img.size
            scale = short_side / min(w, h)
            img = img.resize((max(1, round(w * scale)), max(1, round(h * scale))), Image.Resampling.LANCZOS)
            cached = np.asarray(img, dtype=np.uint8)
        cache_put(key, cached)
    arr = cached.astype(np.float32) / 255.0
    alpha = arr[..., 3] if (cached[..., 3] < 255).any() else None
    return arr[..., :3], alpha


@dataclass(frozen=True)
class BuiltinSpec:
    """Recipe of one built-in video.

    Attributes:
        name: video name.
        split: ``train`` or ``unseen``.
        kind: ``still`` (animated still images) or a procedural generator name.
        sources: stills / generators it uses (disjoint between the splits).
        motion: camera motion for ``still`` videos (pan, zoom, rotate, shake, cuts, scroll).
        sprite: an RGBA still moved across the video as a foreground object, or None.
    """

    name: str
    split: str
    kind: str
    sources: tuple[str, ...]
    motion: str = "pan"
    sprite: str | None = None


def _still(
    name: str, split: str, stills: tuple[str, ...], motion: str, sprite: str | None = None
) -> BuiltinSpec:
    srcs = stills + ((sprite,) if sprite else ())
    return BuiltinSpec(name, split, "still", tuple(f"still:{s}" for s in srcs), motion, sprite)


def _proc(name: str, split: str, kind: str) -> BuiltinSpec:
    return BuiltinSpec(name, split, kind, (f"procedural:{kind}",))


#: Built-in training videos, in order (the first ``num_train_videos`` are used).
BUILTIN_TRAIN: tuple[BuiltinSpec, ...] = (
    _still("cat-pan", "train", ("chelsea",), "pan"),
    _still("motorbike-shake", "train", ("motorcycle_left", "motorcycle_right"), "cuts"),
    _still("bricks-drift", "train", ("brick",), "shake"),
    _proc("ripples-a", "train", "ripples"),
    _still("page-scroll", "train", ("page",), "scroll"),
    _proc("ripples-b", "train", "ripples"),
)

#: Built-in evaluation ("unseen") videos: 30, sharing no still or generator with training.
BUILTIN_EVAL: tuple[BuiltinSpec, ...] = (
    _still("astronaut-pan", "unseen", ("astronaut",), "pan"),
    _still("astronaut-cuts", "unseen", ("astronaut",), "cuts"),
    _still("coffee-zoom", "unseen", ("coffee",), "zoom"),
    _still("rocket-pan", "unseen", ("rocket",), "pan", sprite="present"),
    _still("rocket-rotate", "unseen", ("rocket",), "rotate"),
    _still("hubble-drift", "unseen", ("hubble",), "shake"),
    _still("hubble-rotate", "unseen", ("hubble",), "rotate", sprite="logo"),
    _still("ihc-pan", "unseen", ("ihc",), "pan"),
    _still("retina-zoom", "unseen", ("retina",), "zoom"),
    _still("colorwheel-rotate", "unseen", ("colorwheel",), "rotate"),
    _still("grace-hopper-zoom", "unseen", ("grace_hopper",), "zoom"),
    _still("camera-pan", "unseen", ("camera",), "pan", sprite="present"),
    _still("coins-shake", "unseen", ("coins",), "shake"),
    _still("moon-zoom", "unseen", ("moon",), "zoom"),
    _still("grass-scroll", "unseen", ("grass",), "scroll"),
    _still("gravel-shake", "unseen", ("gravel",), "shake", sprite="logo"),
    _still("cell-pan", "unseen", ("cell",), "pan"),
    _still("clock-cuts", "unseen", ("clock",), "cuts"),
    _still("text-scroll", "unseen", ("text",), "scroll"),
    _still("montage-cuts", "unseen", ("coffee", "rocket", "ihc", "grace_hopper"), "cuts"),
    _still("coffee-pan", "unseen", ("coffee",), "pan", sprite="logo"),
    _proc("plasma-a", "unseen", "plasma"),
    _proc("plasma-b", "unseen", "plasma"),
    _proc("plasma-c", "unseen", "plasma"),
    _proc("blobs-a", "unseen", "blobs"),
    _proc("blobs-b", "unseen", "blobs"),
    _proc("blobs-c", "unseen", "blobs"),
    _proc("clouds-a", "unseen", "clouds"),
    _proc("clouds-b", "unseen", "clouds"),
    _proc("clouds-c", "unseen", "clouds"),
)


def _seed_of(name: str) -> int:
    # A stable per-video seed (Python's hash() is salted per process).
    return zlib.crc32(name.encode())


def canvas_width(height: int) -> int:
    """Width of the built-in videos' canvas for ``height``: the 16:9 of DAVIS (854x480)."""
    return round(height * ASPECT)


def generate_builtin(spec: BuiltinSpec, size: int, num_frames: int = BUILTIN_NUM_FRAMES) -> np.ndarray:
    """Render a built-in video on its 16:9 canvas: ``(num_frames, size, canvas_width(size), 3)``
    uint8, a pure function of the spec (fit it to a square with :func:`sarl.envs.video.fit_frames`)."""
    rng = np.random.default_rng(_seed_of(spec.name))
    h, w = size, canvas_width(size)
    if spec.kind == "still":
        frames = _animate_stills(spec, rng, h, w, num_frames)
    elif spec.kind in _PROCEDURAL:
        frames = _PROCEDURAL[spec.kind](rng, h, w, num_frames)
    else:
        raise ValueError(f"unknown built-in video kind {spec.kind!r}")
    return np.clip(frames * 255.0 + 0.5, 0, 255).astype(np.uint8)


# --- still animation -------------------------------------------------------------------------


def _reflect(v: np.ndarray, hi: float) -> np.ndarray:
    """Mirror coordinates into [0, hi] (sampling outside the image shows its reflection)."""
    if hi <= 0:
        return np.zeros_like(v)
    period = 2.0 * hi
    v = np.abs(np.mod(v, period))
    return np.where(v > hi, period - v, v)


def _sample_bilinear(img: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``img`` (H, W, C) at float pixel coordinates (h, w) -> (h, w, C)."""
    h, w = img.shape[:2]
    xs = _reflect(xs, w - 1)
    ys = _reflect(ys, h - 1)
    x0 = np.minimum(xs.astype(np.int32), max(w - 2, 0))
    y0 = np.minimum(ys.astype(np.int32), max(h - 2, 0))
    fx = (xs - x0)[..., None]
    fy = (ys - y0)[..., None]
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def _smooth_noise(rng: np.random.Generator, n: int, knots: int = 6) -> np.ndarray:
    """A smooth random curve over ``n`` frames in about [-1, 1] (cubic-ish interpolation of knots)."""
    k = rng.uniform(-1, 1, knots + 1)
    x = np.linspace(0, knots, n)
    i = np.minimum(x.astype(int), knots - 1)
    f = x - i
    f = f * f * (3 - 2 * f)  # smoothstep between knots: no velocity jumps
    return k[i] * (1 - f) + k[i + 1] * f


def _camera_path(
    motion: str, rng: np.random.Generator, n: int, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame virtual camera over a still: centre (cx, cy) px, visible side px, angle rad, shot id."""
    h, w = shape
    short = min(h, w)
    t = np.linspace(0.0, 1.0, n)
    ease = t * t * (3 - 2 * t)
    shot = np.zeros(n, dtype=np.int32)
    if motion == "pan":
        side = np.full(n, rng.uniform(0.45, 0.7) * short)
        m = side[0] / 2
        p0 = np.array([rng.uniform(m, w - m), rng.uniform(m, h - m)])
        p1 = np.array([rng.uniform(m, w - m), rng.uniform(m, h - m)])
        cx, cy = p0[0] + (p1[0] - p0[0]) * ease, p0[1] + (p1[1] - p0[1]) * ease
        angle = 0.05 * _smooth_noise(rng, n)
    elif motion == "zoom":
        z0, z1 = rng.uniform(0.85, 1.0), rng.uniform(0.3, 0.45)
        if rng.random() < 0.5:
            z0, z1 = z1, z0
        side = (z0 + (z1 - z0) * ease) * short
        cx = w / 2 + 0.1 * w * _smooth_noise(rng, n, 3)
        cy = h / 2 + 0.1 * h * _smooth_noise(rng, n, 3)
        angle = 0.05 * _smooth_noise(rng, n)
    elif motion == "rotate":
        side = np.full(n, rng.uniform(0.45, 0.6) * short)
        turn = rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0) * math.pi
        angle = rng.uniform(0, 2 * math.pi) + turn * t
        cx = w / 2 + 0.08 * w * _smooth_noise(rng, n, 3)
        cy = h / 2 + 0.08 * h * _smooth_noise(rng, n, 3)
    elif motion == "shake":
        # Hand-held camera: a slow drift plus fast small jitter of position and roll.
        side = rng.uniform(0.5, 0.7) * short * (1 + 0.05 * _smooth_noise(rng, n, 20))
        cx = w / 2 + 0.2 * w * _smooth_noise(rng, n, 3) + 0.03 * short * _smooth_noise(rng, n, 40)
        cy = h / 2 + 0.2 * h * _smooth_noise(rng, n, 3) + 0.03 * short * _smooth_noise(rng, n, 40)
        angle = 0.08 * _smooth_noise(rng, n, 30)
    elif motion == "scroll":
        # Fast linear travel (mirror-repeated at the borders), like a tracking shot.
        side = np.full(n, rng.uniform(0.4, 0.6) * short)
        direction = rng.uniform(0, 2 * math.pi)
        dist = rng.uniform(1.0, 1.5) * max(h, w)
        cx = w / 2 + math.cos(direction) * dist * (t - 0.5)
        cy = h / 2 + math.sin(direction) * dist * (t - 0.5)
        angle = np.full(n, rng.uniform(-0.2, 0.2))
    elif motion == "cuts":
        # 3-5 shots, each its own framing with a small drift; hard cuts between them.
        shots = int(rng.integers(3, 6))
        bounds = np.sort(rng.choice(np.arange(10, n - 10), shots - 1, replace=False))
        shot = np.searchsorted(bounds, np.arange(n), side="right").astype(np.int32)
        side = np.empty(n)
        cx, cy, angle = np.empty(n), np.empty(n), np.empty(n)
        for s in range(shots):
            sel = shot == s
            k = int(sel.sum())
            z = rng.uniform(0.35, 0.8) * short
            c = np.array(
                [rng.uniform(z / 2, max(z / 2, w - z / 2)), rng.uniform(z / 2, max(z / 2, h - z / 2))]
            )
            v = rng.normal(0, 0.15 * z, 2)
            tt = np.linspace(0, 1, k)
            side[sel] = z * (1 + rng.uniform(-0.15, 0.15) * tt)
            cx[sel], cy[sel] = c[0] + v[0] * tt, c[1] + v[1] * tt
            angle[sel] = rng.uniform(-0.15, 0.15)
    else:
        raise ValueError(f"unknown motion {motion!r}")
    return cx, cy, side, angle, shot


def _tint(gray: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour a grey image with a random duotone (dark colour -> light colour)."""
    dark = rng.uniform(0.0, 0.35, 3)
    light = rng.uniform(0.65, 1.0, 3)
    return dark + gray[..., :1] * (light - dark)


def _animate_stills(spec: BuiltinSpec, rng: np.random.Generator, h: int, w: int, n: int) -> np.ndarray:
    stills_ = [s.split(":", 1)[1] for s in spec.sources if s != f"still:{spec.sprite}"]
    # Sources at ~3x the output size: the tightest framings still sample at about 1:1.
    images = []
    for name in stills_:
        rgb, _ = _load_still(name, 3 * h)
        if np.ptp(rgb - rgb.mean(axis=-1, keepdims=True)) < 1e-3:
            rgb = _tint(rgb, rng)
        images.append(rgb)
    cx, cy, side, angle, shot = _camera_path(spec.motion, rng, n, images[0].shape[:2])
    # The path is in the first image's pixels; montages show image (shot % count) per shot.
    ref_h, ref_w = images[0].shape[:2]
    # u: right, v: down, in units of the visible height (the canvas shows w/h of it across).
    u = ((np.arange(w, dtype=np.float32) + 0.5) / w - 0.5) * (w / h)
    v = (np.arange(h, dtype=np.float32) + 0.5) / h - 0.5
    u, v = np.meshgrid(u, v)
    sprite = _sprite_track(spec.sprite, rng, h, w, n) if spec.sprite else None
    frames = np.empty((n, h, w, 3), dtype=np.float32)
    for i in range(n):
        img = images[int(shot[i]) % len(images)]
        sy, sx = img.shape[0] / ref_h, img.shape[1] / ref_w
        ccx, ccy, s = cx[i] * sx, cy[i] * sy, side[i] * min(sx, sy)
        ca, sa = math.cos(angle[i]), math.sin(angle[i])
        xs = ccx + s * (u * ca - v * sa)
        ys = ccy + s * (u * sa + v * ca)
        frame = _sample_bilinear(img, xs, ys)
        if sprite is not None:
            frame = sprite(i, frame)
        frames[i] = frame
    return frames


def _sprite_track(
    name: str, rng: np.random.Generator, h: int, w: int, n: int
) -> Callable[[int, np.ndarray], np.ndarray]:
    """A moving, slowly turning foreground object (an RGBA still) composited over each frame."""
    px = max(8, int(h * rng.uniform(0.3, 0.45)))
    rgb, alpha = _load_still(name, 2 * px)
    if alpha is None:
        # Opaque image on white (skimage's logo): key the white out so only the object moves.
        alpha = np.clip((1.0 - rgb.min(axis=-1)) * 5.0, 0.0, 1.0)
    rgba = np.concatenate([rgb, alpha[..., None]], axis=-1)
    t = np.linspace(0, 1, n)
    # A Lissajous path across the frame, partly leaving it, like an object walking through.
    fx, fy = rng.uniform(0.5, 1.5), rng.uniform(0.5, 1.5)
    ph = rng.uniform(0, 2 * math.pi, 2)
    cx = w * (0.5 + 0.45 * np.sin(2 * math.pi * fx * t + ph[0]))
    cy = h * (0.5 + 0.35 * np.sin(2 * math.pi * fy * t + ph[1]))
    spin = rng.uniform(-1.0, 1.0) * t
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32) + 0.5, np.arange(h, dtype=np.float32) + 0.5)
    hs = rgba.shape[0] / px  # source pixels per output pixel

    def apply(i: int, frame: np.ndarray) -> np.ndarray:
        ca, sa = math.cos(spin[i]), math.sin(spin[i])
        dx, dy = gx - cx[i], gy - cy[i]
        xs = (dx * ca + dy * sa) * hs + rgba.shape[1] / 2
        ys = (-dx * sa + dy * ca) * hs + rgba.shape[0] / 2
        inside = (xs >= 0) & (xs <= rgba.shape[1] - 1) & (ys >= 0) & (ys <= rgba.shape[0] - 1)
        if not inside.any():
            return frame
        s = _sample_bilinear(rgba, np.clip(xs, 0, rgba.shape[1] - 1), np.clip(ys, 0, rgba.shape[0] - 1))
        a = s[..., 3:] * inside[..., None]
        return frame * (1 - a) + s[..., :3] * a

    return apply


# --- procedural videos ----------------------------------------------------------------------


def _palette(rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
    """A random smooth cosine colour palette: value (any shape) -> RGB in [0, 1]."""
    a = rng.uniform(0.35, 0.65, 3)
    b = rng.uniform(0.25, 0.5, 3)
    c = rng.uniform(0.5, 1.5, 3)
    d = rng.uniform(0.0, 1.0, 3)
    return lambda v: a + b * np.cos(2 * math.pi * (c * v[..., None] + d))


def _coords(h: int, w: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Pixel-centre coordinates in units of the height (x in [0, w/h), y in [0, 1)) and w/h."""
    x = (np.arange(w, dtype=np.float32) + 0.5) / h
    y = (np.arange(h, dtype=np.float32) + 0.5) / h
    xx, yy = np.meshgrid(x, y)
    return xx, yy, w / h


def _plasma(rng: np.random.Generator, h: int, w: int, n: int) -> np.ndarray:
    """Interfering plane waves plus a wandering radial wave, through a cosine palette."""
    x, y, aspect = _coords(h, w)
    pal = _palette(rng)
    k = 4
    freq = rng.uniform(1.0, 4.0, k) * 2 * math.pi
    theta = rng.uniform(0, 2 * math.pi, k)
    speed = rng.uniform(-2.0, 2.0, k) * 2 * math.pi
    phase = rng.uniform(0, 2 * math.pi, k)
    radial_f = rng.uniform(2.0, 6.0) * 2 * math.pi
    frames = np.empty((n, h, w, 3), dtype=np.float32)
    for i, t in enumerate(np.linspace(0, 1, n)):
        v = sum(
            np.sin(freq[j] * (x * math.cos(theta[j]) + y * math.sin(theta[j])) + speed[j] * t + phase[j])
            for j in range(k)
        )
        ccx = aspect * (0.5 + 0.4 * math.sin(2 * math.pi * t + phase[0]))
        ccy = 0.5 + 0.4 * math.cos(2 * math.pi * t)
        v = v + np.sin(radial_f * np.hypot(x - ccx, y - ccy) - 4 * math.pi * t)
        frames[i] = pal(v / (k + 1) + 0.3 * t)
    return frames


def _blobs(rng: np.random.Generator, h: int, w: int, n: int) -> np.ndarray:
    """Soft coloured discs drifting on Lissajous paths over a slowly shifting gradient."""
    x, y, aspect = _coords(h, w)
    m = int(rng.integers(5, 9))
    cols = rng.uniform(0, 1, (m, 3))
    rad = rng.uniform(0.08, 0.22, m)
    fx, fy = rng.uniform(0.3, 1.5, m), rng.uniform(0.3, 1.5, m)
    ph = rng.uniform(0, 2 * math.pi, (m, 2))
    top, bottom = rng.uniform(0, 1, 3), rng.uniform(0, 1, 3)
    frames = np.empty((n, h, w, 3), dtype=np.float32)
    for i, t in enumerate(np.linspace(0, 1, n)):
        mix = (y + 0.2 * math.sin(2 * math.pi * t))[..., None]
        img = top * (1 - mix) + bottom * mix
        for j in range(m):
            cx = aspect * (0.5 + 0.45 * math.sin(2 * math.pi * fx[j] * t + ph[j, 0]))
            cy = 0.5 + 0.45 * math.sin(2 * math.pi * fy[j] * t + ph[j, 1])
            a = np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (rad[j] ** 2))[..., None]
            img = img * (1 - a) + cols[j] * a
        frames[i] = img
    return frames


def _clouds(rng: np.random.Generator, h: int, w: int, n: int) -> np.ndarray:
    """Drifting band-limited noise (random low-frequency Fourier modes, 1/f amplitudes)."""
    x, y, aspect = _coords(h, w)
    pal = _palette(rng)
    modes = 24
    kx, ky = rng.integers(-6, 7, modes), rng.integers(-6, 7, modes)
    kk = np.maximum(np.hypot(kx, ky), 1.0)
    amp = 1.0 / kk
    phase = rng.uniform(0, 2 * math.pi, modes)
    omega = rng.uniform(-1.5, 1.5, modes) * 2 * math.pi
    drift = rng.uniform(-1, 1, 2)
    frames = np.empty((n, h, w, 3), dtype=np.float32)
    for i, t in enumerate(np.linspace(0, 1, n)):
        xx, yy = x + drift[0] * t, y + drift[1] * t
        v = sum(
            amp[j] * np.cos(2 * math.pi * (kx[j] * xx + ky[j] * yy) + phase[j] + omega[j] * t)
            for j in range(modes)
        )
        frames[i] = pal(v / amp.sum() * 2.0 + 0.2 * t)
    return frames


def _ripples(rng: np.random.Generator, h: int, w: int, n: int) -> np.ndarray:
    """Training-only generator: ripples from 3 moving point sources, interfering."""
    x, y, aspect = _coords(h, w)
    pal = _palette(rng)
    src = rng.uniform(0, 1, (3, 2)) * np.array([aspect, 1.0])
    vel = rng.uniform(-0.5, 0.5, (3, 2))
    f = rng.uniform(4.0, 10.0, 3) * 2 * math.pi
    frames = np.empty((n, h, w, 3), dtype=np.float32)
    for i, t in enumerate(np.linspace(0, 1, n)):
        v = sum(
            np.sin(
                f[j] * np.hypot(x - src[j, 0] - vel[j, 0] * t, y - src[j, 1] - vel[j, 1] * t)
                - 6 * math.pi * t
            )
            for j in range(3)
        )
        frames[i] = pal(np.asarray(v / 6.0 + 0.5))
    return frames


_PROCEDURAL: dict[str, Callable[[np.random.Generator, int, int, int], np.ndarray]] = {
    "plasma": _plasma,
    "blobs": _blobs,
    "clouds": _clouds,
    "ripples": _ripples,
}
