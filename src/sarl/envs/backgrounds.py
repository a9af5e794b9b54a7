"""Background videos for the distracted environments: built-in, DAVIS 2017, or any folder.

Every source yields a list of :class:`Video` objects for one split (``train`` or ``unseen``).
A video's frames are ``(N, S, S, 3)`` uint8 arrays already resized to the environment's image
size ``S``; they are decoded or generated once, on first use, and kept in a per-process cache
(stepping an environment never decodes anything).

Sources (``EnvConfig.backgrounds``):

* ``builtin`` (default): no download. Videos animated (pans, zooms, rotations, hand-held shake,
  cuts, moving sprites) from the still images that scikit-image and matplotlib ship on disk, plus
  procedural videos (plasma, colour blobs, noise clouds, ripples). Training and evaluation videos
  never share a source still or a procedural generator. Each video is a fixed function of its
  name (its own seed), so the set is a data set, not a per-run random draw.
* ``davis``: DAVIS 2017 ``<root>/JPEGImages/480p/<video>/*.jpg``; train ``bear``, ``bmx-bumps``,
  evaluation the 30 validation videos (:data:`DAVIS_EVAL_VIDEOS`).
* ``folder``: ``*.mp4`` (and other ffmpeg formats) and sub-folders of image frames, sorted by
  name; the first ``num_train_videos`` train, the rest evaluate.
"""

from __future__ import annotations

import math
import os
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np

Split = Literal["train", "unseen"]
SPLITS: tuple[str, ...] = ("train", "unseen")

#: The two DAVIS 2017 training videos of the paper (SPEC §4).
DAVIS_TRAIN_VIDEOS: tuple[str, ...] = ("bear", "bmx-bumps")

#: The 30 DAVIS 2017 validation videos used as unseen evaluation backgrounds (SPEC §4).
DAVIS_EVAL_VIDEOS: tuple[str, ...] = (
    "bike-packing", "blackswan", "bmx-trees", "breakdance", "camel", "car-roundabout",
    "car-shadow", "cows", "dance-twirl", "dog", "dogs-jump", "drift-chicane", "drift-straight",
    "goat", "gold-fish", "horsejump-high", "india", "judo", "kite-surf", "lab-coat", "libby",
    "loading", "mbike-trick", "motocross-jump", "paragliding-launch", "parkour", "pigs",
    "scooter-black", "shooting", "soapbox",
)  # fmt: skip

#: Environment variable holding the DAVIS root when ``EnvConfig.video_dir`` is unset.
DAVIS_ENV_VAR = "SARL_DAVIS_DIR"

#: Frames per built-in video.
BUILTIN_NUM_FRAMES = 80

#: At most this many frames are read from each ``folder`` video (memory: ~21 kB per 84x84 frame).
FOLDER_MAX_FRAMES = 300

VIDEO_EXTENSIONS: tuple[str, ...] = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
IMAGE_EXTENSIONS: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".bmp", ".webp")

# Decoded/generated frames, keyed by (source, identity, image size). Shared by all envs in the
# process so that train and eval envs, or many seeds in one process, decode a video once.
_CACHE: dict[tuple[Any, ...], np.ndarray] = {}


def clear_cache() -> None:
    """Drop all cached background frames (frees memory)."""
    _CACHE.clear()


def pingpong(t: int, n: int) -> int:
    """Frame index shown at timeline position ``t`` of an ``n``-frame video played back and forth.

    Ping-pong looping avoids the jump cut a wrap-around would add at every loop.
    """
    if n <= 1:
        return 0
    period = 2 * (n - 1)
    t = t % period
    return t if t < n else period - t


class Video:
    """One background video of a split.

    Attributes:
        name: identifier (``bear``, ``builtin/astronaut-pan``, a file stem, ...).
        sources: what it is made from (still images / generators / files); used to check that
            train and evaluation sets are disjoint.
    """

    def __init__(self, name: str, sources: tuple[str, ...], key: tuple[Any, ...],
                 loader: Callable[[], np.ndarray]) -> None:
        self.name = name
        self.sources = sources
        self._key = key
        self._loader = loader

    @property
    def frames(self) -> np.ndarray:
        """``(N, S, S, 3)`` uint8 frames (loaded on first access, then cached)."""
        frames = _CACHE.get(self._key)
        if frames is None:
            frames = np.ascontiguousarray(self._loader(), dtype=np.uint8)
            if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
                raise ValueError(f"background video {self.name!r} produced frames of shape {frames.shape}")
            frames.setflags(write=False)
            _CACHE[self._key] = frames
        return frames

    @property
    def num_frames(self) -> int:
        """Number of frames (loads the video)."""
        return len(self.frames)

    def frame_at(self, t: int) -> np.ndarray:
        """``(S, S, 3)`` uint8 frame at timeline position ``t`` (ping-pong looped)."""
        frames = self.frames
        return frames[pingpong(t, len(frames))]

    def __repr__(self) -> str:
        return f"Video({self.name!r})"


def load_videos(source: str, split: Split, image_size: int, *, video_dir: str | None = None,
                num_train_videos: int = 2) -> list[Video]:
    """The background videos of ``split`` from ``source`` (frames load lazily).

    Args:
        source: ``builtin``, ``davis`` or ``folder`` (``none`` has no videos: returns ``[]``).
        split: ``train`` or ``unseen``.
        image_size: side ``S`` of the square frames.
        video_dir: DAVIS root or video folder.
        num_train_videos: size of the training set.

    Raises:
        ValueError: bad source/split/size/count. FileNotFoundError: missing DAVIS data or folder.
    """
    if split not in SPLITS:
        raise ValueError(f"split {split!r} is not valid; valid: {list(SPLITS)}")
    if image_size < 8:
        raise ValueError(f"image_size must be >= 8, got {image_size}")
    if num_train_videos < 1:
        raise ValueError(f"num_train_videos must be >= 1, got {num_train_videos}")
    if source == "none":
        return []
    if source == "builtin":
        return builtin_videos(split, image_size, num_train_videos)
    if source == "davis":
        return davis_videos(video_dir, split, image_size, num_train_videos)
    if source == "folder":
        return folder_videos(video_dir, split, image_size, num_train_videos)
    raise ValueError(f"unknown backgrounds source {source!r}; valid: ['builtin', 'davis', 'folder', 'none']")


# ============================================================================================
# Image decoding helpers
# ============================================================================================


def _square_resize(img: Any, size: int) -> np.ndarray:
    """Centre-crop a PIL image to a square and resize it to ``size`` (antialiased)."""
    from PIL import Image

    w, h = img.size
    s = min(w, h)
    left, top = (w - s) // 2, (h - s) // 2
    img = img.crop((left, top, left + s, top + s))
    # PIL's resampling filters widen their support when downscaling, so this is antialiased.
    return np.asarray(img.resize((size, size), Image.Resampling.BILINEAR), dtype=np.uint8)


def _read_image_frame(path: Path, size: int) -> np.ndarray:
    """Decode one image file to a ``(size, size, 3)`` uint8 frame; errors name the file."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            if img.format == "JPEG":
                # Let libjpeg decode at a reduced scale (DCT scaling): several times faster.
                img.draft("RGB", (2 * size, 2 * size))
            img = img.convert("RGB")
            return _square_resize(img, size)
    except (OSError, SyntaxError, ValueError) as exc:
        raise ValueError(f"cannot read background frame {path}: {exc}") from exc


def _read_frame_folder(folder: Path, size: int, max_frames: int | None = None) -> np.ndarray:
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)
    if not files:
        raise FileNotFoundError(f"background video folder {folder} holds no image frames {IMAGE_EXTENSIONS}")
    if max_frames is not None:
        files = files[:max_frames]
    return np.stack([_read_image_frame(p, size) for p in files])


def _read_video_file(path: Path, size: int, max_frames: int) -> np.ndarray:
    """Decode up to ``max_frames`` frames of a video file with imageio-ffmpeg."""
    import imageio_ffmpeg
    from PIL import Image

    frames = []
    try:
        gen = imageio_ffmpeg.read_frames(str(path))
        meta = next(gen)
        w, h = meta["size"]
        try:
            for raw in gen:
                arr = np.frombuffer(raw, dtype=np.uint8).reshape(h, w, 3)
                frames.append(_square_resize(Image.fromarray(arr), size))
                if len(frames) >= max_frames:
                    break
        finally:
            gen.close()
    except (OSError, RuntimeError, StopIteration, ValueError) as exc:
        raise ValueError(f"cannot read background video {path}: {exc}") from exc
    if not frames:
        raise ValueError(f"background video {path} has no frames")
    return np.stack(frames)


# ============================================================================================
# DAVIS 2017
# ============================================================================================


def davis_root(video_dir: str | None) -> Path:
    """The DAVIS root from ``video_dir`` or ``$SARL_DAVIS_DIR``; checks the folder layout."""
    root = video_dir or os.environ.get(DAVIS_ENV_VAR)
    if not root:
        raise FileNotFoundError(
            "backgrounds='davis' needs the DAVIS 2017 folder: set EnvConfig.video_dir (env.video_dir=...) "
            f"or the environment variable {DAVIS_ENV_VAR} to the folder that holds "
            "JPEGImages/480p/<video>/*.jpg "
            "(see docs/envs.md), or use backgrounds='builtin'"
        )
    path = Path(root).expanduser()
    if not path.is_dir():
        raise FileNotFoundError(
            f"DAVIS root {path} does not exist (expected <root>/JPEGImages/480p/<video>/*.jpg)")
    jpeg = path / "JPEGImages" / "480p"
    if not jpeg.is_dir():
        raise FileNotFoundError(
            f"DAVIS root {path} has no JPEGImages/480p folder (looked for {jpeg}); point video_dir at the "
            "unpacked DAVIS-2017-trainval-480p folder (the one containing JPEGImages)"
        )
    return path


def davis_video_names(video_dir: str | None, split: Split, num_train_videos: int = 2) -> list[str]:
    """Names of the DAVIS videos of ``split`` (checks they exist)."""
    root = davis_root(video_dir)
    jpeg = root / "JPEGImages" / "480p"

    def present(name: str) -> bool:
        d = jpeg / name
        return d.is_dir() and any(p.suffix.lower() in (".jpg", ".jpeg") for p in d.iterdir())

    if split == "unseen":
        names = list(DAVIS_EVAL_VIDEOS)
    else:
        names = list(DAVIS_TRAIN_VIDEOS[:num_train_videos])
        if num_train_videos > len(DAVIS_TRAIN_VIDEOS):
            # More training videos: DAVIS train-split videos, in the official list's order when the
            # folder has ImageSets/2017/train.txt, else sorted; never an evaluation video.
            listing = root / "ImageSets" / "2017" / "train.txt"
            if listing.is_file():
                pool = [ln.strip() for ln in listing.read_text().splitlines() if ln.strip()]
            else:
                pool = sorted(p.name for p in jpeg.iterdir() if p.is_dir())
            extra = [n for n in pool if n not in DAVIS_EVAL_VIDEOS and n not in names and present(n)]
            need = num_train_videos - len(names)
            if len(extra) < need:
                raise FileNotFoundError(
                    f"num_train_videos={num_train_videos} needs {need} DAVIS train-split videos beyond "
                    f"{list(DAVIS_TRAIN_VIDEOS)} in {jpeg}, found {len(extra)}: {extra}"
                )
            names += extra[:need]
    missing = [n for n in names if not present(n)]
    if missing:
        raise FileNotFoundError(
            f"DAVIS folder {jpeg} lacks {len(missing)} video(s) of the {split} split "
            f"(folders of .jpg frames): {missing}"
        )
    return names


def davis_videos(video_dir: str | None, split: Split, image_size: int,
                 num_train_videos: int = 2) -> list[Video]:
    """The DAVIS 2017 videos of ``split`` (see :func:`davis_video_names`)."""
    names = davis_video_names(video_dir, split, num_train_videos)
    jpeg = davis_root(video_dir) / "JPEGImages" / "480p"
    videos = []
    for name in names:
        folder = jpeg / name
        key = ("davis", str(folder.resolve()), image_size)
        videos.append(Video(name, (f"davis:{name}",), key,
                            lambda folder=folder: _read_frame_folder(folder, image_size)))
    return videos


# ============================================================================================
# Any folder of videos
# ============================================================================================


def folder_entries(video_dir: str | None) -> list[Path]:
    """Sorted videos of a folder: video files and sub-folders that hold image frames."""
    if not video_dir:
        raise FileNotFoundError("backgrounds='folder' needs EnvConfig.video_dir (a folder of videos)")
    root = Path(video_dir).expanduser()
    if not root.is_dir():
        raise FileNotFoundError(f"background video folder {root} does not exist")
    entries = []
    for p in sorted(root.iterdir()):
        if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS:
            entries.append(p)
        elif p.is_dir() and any(q.suffix.lower() in IMAGE_EXTENSIONS for q in p.iterdir()):
            entries.append(p)
    return entries


def folder_videos(video_dir: str | None, split: Split, image_size: int,
                  num_train_videos: int = 2) -> list[Video]:
    """Videos of a folder: sorted, the first ``num_train_videos`` train, the rest evaluate."""
    entries = folder_entries(video_dir)
    if len(entries) < num_train_videos + 1:
        raise ValueError(
            f"background folder {video_dir} has {len(entries)} video(s) ({[p.name for p in entries]}); "
            f"num_train_videos={num_train_videos} needs at least {num_train_videos + 1} "
            f"(files {VIDEO_EXTENSIONS} or sub-folders of frames)"
        )
    chosen = entries[:num_train_videos] if split == "train" else entries[num_train_videos:]
    videos = []
    for p in chosen:
        key = ("folder", str(p.resolve()), image_size, FOLDER_MAX_FRAMES)
        reader = _read_frame_folder if p.is_dir() else _read_video_file
        loader: Callable[[], np.ndarray] = partial(reader, p, image_size, FOLDER_MAX_FRAMES)
        videos.append(Video(p.stem if p.is_file() else p.name, (f"file:{p.resolve()}",), key, loader))
    return videos


# ============================================================================================
# Built-in videos
# ============================================================================================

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
    cached = _CACHE.get(key)
    if cached is None:
        with Image.open(still_path(name)) as img:
            img = img.convert("RGBA")
            w, h = img.size
            scale = short_side / min(w, h)
            img = img.resize((max(1, round(w * scale)), max(1, round(h * scale))), Image.Resampling.LANCZOS)
            cached = np.asarray(img, dtype=np.uint8)
        _CACHE[key] = cached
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


def _still(name: str, split: str, stills: tuple[str, ...], motion: str,
           sprite: str | None = None) -> BuiltinSpec:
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


def builtin_specs(split: Split) -> tuple[BuiltinSpec, ...]:
    """All built-in recipes of a split (train: the ordered pool; unseen: the 30)."""
    return BUILTIN_TRAIN if split == "train" else BUILTIN_EVAL


def builtin_videos(split: Split, image_size: int, num_train_videos: int = 2) -> list[Video]:
    """Built-in videos of ``split``: the first ``num_train_videos`` training ones, or all 30 eval ones."""
    if split == "train":
        if num_train_videos > len(BUILTIN_TRAIN):
            raise ValueError(
                f"num_train_videos={num_train_videos} but there are {len(BUILTIN_TRAIN)} built-in training "
                f"videos ({[s.name for s in BUILTIN_TRAIN]}); use backgrounds='davis' or 'folder' for more"
            )
        specs: Sequence[BuiltinSpec] = BUILTIN_TRAIN[:num_train_videos]
    else:
        specs = BUILTIN_EVAL
    return [
        Video(f"builtin/{s.name}", s.sources, ("builtin", s.name, image_size, BUILTIN_NUM_FRAMES),
              lambda s=s: generate_builtin(s, image_size, BUILTIN_NUM_FRAMES))
        for s in specs
    ]


def _seed_of(name: str) -> int:
    # A stable per-video seed (Python's hash() is salted per process).
    return zlib.crc32(name.encode())


def generate_builtin(spec: BuiltinSpec, size: int, num_frames: int = BUILTIN_NUM_FRAMES) -> np.ndarray:
    """Render a built-in video: ``(num_frames, size, size, 3)`` uint8, a pure function of the spec."""
    rng = np.random.default_rng(_seed_of(spec.name))
    if spec.kind == "still":
        frames = _animate_stills(spec, rng, size, num_frames)
    elif spec.kind in _PROCEDURAL:
        frames = _PROCEDURAL[spec.kind](rng, size, num_frames)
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


def _camera_path(motion: str, rng: np.random.Generator, n: int, shape: tuple[int, int]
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
            c = np.array([rng.uniform(z / 2, max(z / 2, w - z / 2)),
                          rng.uniform(z / 2, max(z / 2, h - z / 2))])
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


def _animate_stills(spec: BuiltinSpec, rng: np.random.Generator, size: int, n: int) -> np.ndarray:
    stills_ = [s.split(":", 1)[1] for s in spec.sources if s != f"still:{spec.sprite}"]
    # Sources at ~3x the output size: the tightest framings still sample at about 1:1.
    images = []
    for name in stills_:
        rgb, _ = _load_still(name, 3 * size)
        if np.ptp(rgb - rgb.mean(axis=-1, keepdims=True)) < 1e-3:
            rgb = _tint(rgb, rng)
        images.append(rgb)
    cx, cy, side, angle, shot = _camera_path(spec.motion, rng, n, images[0].shape[:2])
    # The path is in the first image's pixels; montages show image (shot % count) per shot.
    ref_h, ref_w = images[0].shape[:2]
    grid = (np.arange(size, dtype=np.float32) + 0.5) / size - 0.5
    u, v = np.meshgrid(grid, grid)  # u: right, v: down, in units of the visible side
    sprite = _sprite_track(spec.sprite, rng, size, n) if spec.sprite else None
    frames = np.empty((n, size, size, 3), dtype=np.float32)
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


def _sprite_track(name: str, rng: np.random.Generator, size: int, n: int
                  ) -> Callable[[int, np.ndarray], np.ndarray]:
    """A moving, slowly turning foreground object (an RGBA still) composited over each frame."""
    px = max(8, int(size * rng.uniform(0.3, 0.45)))
    rgb, alpha = _load_still(name, 2 * px)
    if alpha is None:
        # Opaque image on white (skimage's logo): key the white out so only the object moves.
        alpha = np.clip((1.0 - rgb.min(axis=-1)) * 5.0, 0.0, 1.0)
    rgba = np.concatenate([rgb, alpha[..., None]], axis=-1)
    t = np.linspace(0, 1, n)
    # A Lissajous path across the frame, partly leaving it, like an object walking through.
    fx, fy = rng.uniform(0.5, 1.5), rng.uniform(0.5, 1.5)
    ph = rng.uniform(0, 2 * math.pi, 2)
    cx = size * (0.5 + 0.45 * np.sin(2 * math.pi * fx * t + ph[0]))
    cy = size * (0.5 + 0.35 * np.sin(2 * math.pi * fy * t + ph[1]))
    spin = rng.uniform(-1.0, 1.0) * t
    grid = np.arange(size, dtype=np.float32) + 0.5
    gx, gy = np.meshgrid(grid, grid)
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


def _coords(size: int) -> tuple[np.ndarray, np.ndarray]:
    g = (np.arange(size, dtype=np.float32) + 0.5) / size
    return np.meshgrid(g, g)


def _plasma(rng: np.random.Generator, size: int, n: int) -> np.ndarray:
    """Interfering plane waves plus a wandering radial wave, through a cosine palette."""
    x, y = _coords(size)
    pal = _palette(rng)
    k = 4
    freq = rng.uniform(1.0, 4.0, k) * 2 * math.pi
    theta = rng.uniform(0, 2 * math.pi, k)
    speed = rng.uniform(-2.0, 2.0, k) * 2 * math.pi
    phase = rng.uniform(0, 2 * math.pi, k)
    radial_f = rng.uniform(2.0, 6.0) * 2 * math.pi
    frames = np.empty((n, size, size, 3), dtype=np.float32)
    for i, t in enumerate(np.linspace(0, 1, n)):
        v = sum(np.sin(freq[j] * (x * math.cos(theta[j]) + y * math.sin(theta[j])) + speed[j] * t + phase[j])
                for j in range(k))
        ccx, ccy = 0.5 + 0.4 * math.sin(2 * math.pi * t + phase[0]), 0.5 + 0.4 * math.cos(2 * math.pi * t)
        v = v + np.sin(radial_f * np.hypot(x - ccx, y - ccy) - 4 * math.pi * t)
        frames[i] = pal(v / (k + 1) + 0.3 * t)
    return frames


def _blobs(rng: np.random.Generator, size: int, n: int) -> np.ndarray:
    """Soft coloured discs drifting on Lissajous paths over a slowly shifting gradient."""
    x, y = _coords(size)
    m = int(rng.integers(5, 9))
    cols = rng.uniform(0, 1, (m, 3))
    rad = rng.uniform(0.08, 0.22, m)
    fx, fy = rng.uniform(0.3, 1.5, m), rng.uniform(0.3, 1.5, m)
    ph = rng.uniform(0, 2 * math.pi, (m, 2))
    top, bottom = rng.uniform(0, 1, 3), rng.uniform(0, 1, 3)
    frames = np.empty((n, size, size, 3), dtype=np.float32)
    for i, t in enumerate(np.linspace(0, 1, n)):
        mix = (y + 0.2 * math.sin(2 * math.pi * t))[..., None]
        img = top * (1 - mix) + bottom * mix
        for j in range(m):
            cx = 0.5 + 0.45 * math.sin(2 * math.pi * fx[j] * t + ph[j, 0])
            cy = 0.5 + 0.45 * math.sin(2 * math.pi * fy[j] * t + ph[j, 1])
            a = np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (rad[j] ** 2))[..., None]
            img = img * (1 - a) + cols[j] * a
        frames[i] = img
    return frames


def _clouds(rng: np.random.Generator, size: int, n: int) -> np.ndarray:
    """Drifting band-limited noise (random low-frequency Fourier modes, 1/f amplitudes)."""
    x, y = _coords(size)
    pal = _palette(rng)
    modes = 24
    kx, ky = rng.integers(-6, 7, modes), rng.integers(-6, 7, modes)
    kk = np.maximum(np.hypot(kx, ky), 1.0)
    amp = 1.0 / kk
    phase = rng.uniform(0, 2 * math.pi, modes)
    omega = rng.uniform(-1.5, 1.5, modes) * 2 * math.pi
    drift = rng.uniform(-1, 1, 2)
    frames = np.empty((n, size, size, 3), dtype=np.float32)
    for i, t in enumerate(np.linspace(0, 1, n)):
        xx, yy = x + drift[0] * t, y + drift[1] * t
        v = sum(amp[j] * np.cos(2 * math.pi * (kx[j] * xx + ky[j] * yy) + phase[j] + omega[j] * t)
                for j in range(modes))
        frames[i] = pal(v / amp.sum() * 2.0 + 0.2 * t)
    return frames


def _ripples(rng: np.random.Generator, size: int, n: int) -> np.ndarray:
    """Training-only generator: ripples from 3 moving point sources, interfering."""
    x, y = _coords(size)
    pal = _palette(rng)
    src = rng.uniform(0, 1, (3, 2))
    vel = rng.uniform(-0.5, 0.5, (3, 2))
    f = rng.uniform(4.0, 10.0, 3) * 2 * math.pi
    frames = np.empty((n, size, size, 3), dtype=np.float32)
    for i, t in enumerate(np.linspace(0, 1, n)):
        v = sum(np.sin(f[j] * np.hypot(x - src[j, 0] - vel[j, 0] * t, y - src[j, 1] - vel[j, 1] * t)
                       - 6 * math.pi * t) for j in range(3))
        frames[i] = pal(v / 6.0 + 0.5)
    return frames


_PROCEDURAL: dict[str, Callable[[np.random.Generator, int, int], np.ndarray]] = {
    "plasma": _plasma,
    "blobs": _blobs,
    "clouds": _clouds,
    "ripples": _ripples,
}
