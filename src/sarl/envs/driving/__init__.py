"""The paper's driving experiment: five stitched roof cameras, the paper's reward and metrics.

Two backends behind one :class:`~sarl.envs.base.PixelEnv` interface, chosen by the environment
variable ``SARL_DRIVING_BACKEND``:

* ``highway`` (default): :class:`~sarl.envs.driving.highway.HighwayDrivingEnv`, an embedded
  STAND-IN on highway-env that needs no server. Its numbers are not CARLA's
  (``info["backend"] == "highway-standin"``).
* ``carla``: :class:`~sarl.envs.driving.carla_env.CarlaDrivingEnv`, the real task on a CARLA 0.9.16
  server at ``CARLA_HOST:CARLA_PORT`` (default 127.0.0.1:2000).

See docs/driving.md.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Literal

# Set before any module of this package imports pygame (highway_sim through highway_env, panorama):
# SDL must pick its video driver before pygame initialises; "dummy" would give black frames,
# "offscreen" works headless. The support prompt is printed at import.
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from ...config import EnvConfig, check_fields  # noqa: E402
from ..base import PixelEnv  # noqa: E402
from .common import (  # noqa: E402
    DRIVING_ACTION_REPEAT,
    DRIVING_BATCH_SIZE,
    DRIVING_FRAMES,
    DRIVING_HORIZON,
    DRIVING_SEED_STEPS,
    EPISODE_METRIC_KEYS,
    EpisodeLimits,
    check_split,
    resolve_driving,
)

__all__ = [
    "DRIVING_ACTION_REPEAT",
    "DRIVING_BATCH_SIZE",
    "DRIVING_FRAMES",
    "DRIVING_HORIZON",
    "DRIVING_SEED_STEPS",
    "EPISODE_METRIC_KEYS",
    "EpisodeLimits",
    "make_driving_env",
    "resolve_driving",
]


def _distractions(cfg: EnvConfig) -> bool:
    if cfg.backgrounds == "none":
        return False
    if cfg.backgrounds != "builtin":
        raise ValueError(
            f"env.backgrounds={cfg.backgrounds!r} does not apply to driving: its distractions are its own "
            "scenery and weather. Use 'builtin' (train/unseen distraction sets) or 'none' (no distractions)."
        )
    return True


def make_driving_env(cfg: EnvConfig, split: Literal["train", "unseen"], seed: int) -> PixelEnv:
    """The driving environment for ``cfg`` (``cfg.task == "driving"``).

    Args:
        cfg: ``image_size`` is each camera's side S (observation ``(3 * frame_stack, S, 5S)``),
            ``frame_stack`` the stacked frames, ``action_repeat`` (``None`` -> 4, the paper's),
            ``backgrounds`` ``builtin`` (distractions on) or ``none``, ``dynamic`` (distractions change
            during an episode), ``num_train_videos`` (stand-in: training sceneries, 1-3).
        split: ``train`` or ``unseen`` distraction sets (disjoint).
        seed: seeds traffic, weather sequences and scenery order.

    The backend, the horizon and CARLA's address and timeout are ``cfg``'s driving fields; those
    left ``None`` come from the environment variables :func:`resolve_driving` reads
    (``SARL_DRIVING_BACKEND``, ``SARL_DRIVING_HORIZON``, ``CARLA_HOST``, ``CARLA_PORT``,
    ``SARL_CARLA_TIMEOUT``), as a run resolves them into its config.json.
    """
    if cfg.task != "driving":
        raise ValueError(f"make_driving_env needs env.task='driving', got {cfg.task!r}")
    check_split(split)
    if cfg.camera_distraction or cfg.color_distraction:
        raise ValueError(
            "env.camera_distraction / env.color_distraction are Distracting Control Suite options; "
            "driving does not support them (set them to 0)"
        )
    if cfg.render_quality != "full":
        raise ValueError(
            f"env.render_quality={cfg.render_quality!r} is a MuJoCo rendering option; the driving "
            "simulator draws its own images (leave it at 'full')"
        )
    check_fields(EnvConfig, dataclasses.asdict(cfg), "env")  # each field's declared rules
    repeat = cfg.action_repeat if cfg.action_repeat is not None else DRIVING_ACTION_REPEAT
    distractions = _distractions(cfg)
    cfg = resolve_driving(cfg)
    limits = EpisodeLimits(horizon=cfg.driving_horizon)
    common = {
        "image_size": cfg.image_size,
        "frame_stack": cfg.frame_stack,
        "action_repeat": repeat,
        "limits": limits,
        "distractions": distractions,
        "dynamic": cfg.dynamic,
    }
    if cfg.driving_backend == "carla":
        from .carla_env import CarlaDrivingEnv

        return CarlaDrivingEnv(
            split, seed, host=cfg.carla_host, port=cfg.carla_port, timeout_s=cfg.carla_timeout_s, **common
        )
    from .highway import HighwayDrivingEnv

    return HighwayDrivingEnv(split, seed, num_train_sceneries=cfg.num_train_videos, **common)
