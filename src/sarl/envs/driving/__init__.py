"""The paper's driving experiment: five stitched roof cameras, the paper's reward and metrics.

Two backends behind one :class:`~sarl.envs.base.PixelEnv` interface, chosen by the config's
``env.backend`` (:class:`~sarl.config.DrivingEnvConfig`; unset: ``SARL_DRIVING_BACKEND``):

* ``highway`` (default): :class:`~sarl.envs.driving.highway.HighwayDrivingEnv`, an embedded
  STAND-IN on highway-env that needs no server. Its numbers are not CARLA's
  (``info["backend"] == "highway-standin"``).
* ``carla``: :class:`~sarl.envs.driving.carla_env.CarlaDrivingEnv`, the real task on a CARLA 0.9.16
  server at ``env.carla_host:env.carla_port`` (default 127.0.0.1:2000).

See docs/driving.md.
"""

from __future__ import annotations

import os
from typing import TypedDict

# Set before any module of this package imports pygame (highway_sim through highway_env, panorama):
# SDL must pick its video driver before pygame initialises; "dummy" would give black frames,
# "offscreen" works headless. The support prompt is printed at import.
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from ...config import DrivingEnvConfig  # noqa: E402
from ..base import PixelEnv, Split, check_split  # noqa: E402
from .common import EPISODE_METRIC_KEYS, EpisodeLimits  # noqa: E402

__all__ = ["EPISODE_METRIC_KEYS", "EpisodeLimits", "make_driving_env"]


class _CommonArgs(TypedDict):
    """The keyword arguments both driving backends take from the config."""

    image_size: int
    frame_stack: int
    action_repeat: int
    limits: EpisodeLimits
    distractions: bool
    dynamic: bool


def make_driving_env(cfg: DrivingEnvConfig, split: Split, seed: int) -> PixelEnv:
    """The driving environment for ``cfg``.

    Args:
        cfg: ``image_size`` is each camera's side S (observation ``(3 * frame_stack, S, 5S)``),
            ``frame_stack`` the stacked frames, ``action_repeat`` (``None`` -> 4, the paper's),
            ``distractions`` and ``dynamic`` (they change during an episode),
            ``num_train_sceneries`` (stand-in), the backend, horizon and CARLA server (those left
            ``None`` from their environment variables, :meth:`DrivingEnvConfig.resolved`, as a run
            resolves them into its config.json).
        split: ``train`` or ``unseen`` distraction sets (disjoint).
        seed: seeds traffic, weather sequences and scenery order.
    """
    if not isinstance(cfg, DrivingEnvConfig):  # (its fields were checked when it was built)
        raise ValueError(f"make_driving_env needs a DrivingEnvConfig, got {type(cfg).__name__}")
    check_split(split)
    cfg = cfg.resolved()
    assert cfg.horizon is not None  # resolved() fills it in
    common = _CommonArgs(
        image_size=cfg.image_size,
        frame_stack=cfg.frame_stack,
        action_repeat=cfg.resolved_action_repeat,
        limits=EpisodeLimits(horizon=cfg.horizon),
        distractions=cfg.distractions,
        dynamic=cfg.dynamic,
    )
    if cfg.backend == "carla":
        from .carla_env import CarlaDrivingEnv

        # resolved() fills the server's address and timeout in for CARLA
        assert cfg.carla_host is not None and cfg.carla_port is not None and cfg.carla_timeout_s is not None
        return CarlaDrivingEnv(
            split, seed, host=cfg.carla_host, port=cfg.carla_port, timeout_s=cfg.carla_timeout_s, **common
        )
    from .highway import HighwayDrivingEnv

    return HighwayDrivingEnv(split, seed, num_train_sceneries=cfg.num_train_sceneries, **common)
