"""Environments: DeepMind Control from pixels over distracting backgrounds, and driving.

``make_env(cfg, split, seed)`` is the one entry point. Nothing heavy is imported here: the
MuJoCo GL backend must be chosen (:mod:`sarl.envs.rendering`) before dm_control is imported,
which happens inside :func:`make_env`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from sarl.config import EnvConfig
    from sarl.envs.base import PixelEnv

__all__ = ["make_env", "valid_tasks"]


def valid_tasks() -> list[str]:
    """All task names :func:`make_env` accepts: the 8 presets, every other dm_control suite task
    (``domain-task``), and ``driving``."""
    from sarl.envs.dmc import valid_dmc_tasks

    return valid_dmc_tasks() + ["driving"]


def make_env(cfg: EnvConfig, split: Literal["train", "unseen"], seed: int) -> PixelEnv:
    """Build the environment of ``cfg``.

    Args:
        cfg: environment config; ``cfg.task`` is ``domain-task`` (any dm_control suite task) or
            ``driving``.
        split: ``train`` (training backgrounds) or ``unseen`` (held-out evaluation backgrounds).
        seed: seeds physics, backgrounds and distractions.

    Returns:
        A :class:`~sarl.envs.base.PixelEnv` with observations ``(3 * frame_stack, S, S)`` uint8.

    Raises:
        ValueError: unknown task (the message lists the valid ones) or split.
    """
    from sarl.config import DMCEnvConfig, DrivingEnvConfig
    from sarl.envs.base import check_split

    check_split(split)
    if cfg.task == "driving":
        from sarl.envs.driving import make_driving_env

        if not isinstance(cfg, DrivingEnvConfig):
            raise ValueError(f"make_driving_env needs a DrivingEnvConfig, got {type(cfg).__name__}")
        return make_driving_env(cfg, split, seed)
    from sarl.envs.dmc import DMCEnv, check_task

    check_task(cfg.task)  # (either family: an unknown name lists driving too)
    if not isinstance(cfg, DMCEnvConfig):
        raise ValueError(f"DMCEnv needs a DMCEnvConfig, got {type(cfg).__name__}")
    from sarl.quiet import known_noise_filtered

    with known_noise_filtered():  # dm_control's model compile warnings (sarl.quiet.KNOWN_NOISE)
        return DMCEnv(cfg, split, seed)
