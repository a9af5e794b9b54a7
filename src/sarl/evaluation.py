"""Evaluating an agent: deterministic episodes (:func:`evaluate`), their video, and the
evaluation environments of a run (:func:`eval_envs`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sarl import rundir
from sarl.config import TrainConfig

if TYPE_CHECKING:
    from sarl.agent import SACAgent


class EvaluationInterrupted(Exception):
    """:func:`evaluate` stopped part way because its ``should_stop`` said so."""


def evaluate(
    agent: SACAgent,
    env: Any,
    episodes: int,
    video_path: Path | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> list[dict[str, Any]]:
    """Run ``episodes`` deterministic episodes; returns one dict per episode.

    Each dict has ``return``, ``length``, ``video`` (the background video or driving scenery the
    episode showed, when the env's info names it) and, when the environment reports them at
    episode end in ``info["episode_metrics"]`` (driving), those metrics. The first episode is written to
    ``video_path`` (mp4) when given. ``should_stop`` is asked before every step: when it says
    so, :class:`EvaluationInterrupted` is raised and nothing is returned.
    """
    results = []
    for ep in range(episodes):
        obs = env.reset()
        frames = [obs[-3:]] if (video_path is not None and ep == 0) else None
        ret, length, info, shown = 0.0, 0, {}, None
        while True:
            if should_stop is not None and should_stop():
                raise EvaluationInterrupted(f"evaluation stopped in episode {ep + 1} of {episodes}")
            res = env.step(agent.act(obs, deterministic=True))
            obs, ret, length, info = res.obs, ret + res.reward, length + 1, res.info
            if shown is None:  # the background video (DMC) or scenery (driving) of the episode
                shown = info.get("background", info.get("scenery"))
            if frames is not None:
                frames.append(obs[-3:])
            if res.done:
                break
        row: dict[str, Any] = {"return": ret, "length": length}
        if shown is not None:
            row["video"] = str(shown)
        for k, v in (info.get("episode_metrics") or {}).items():
            row[k] = float(v)
        results.append(row)
        if frames is not None:
            write_video(video_path, frames)
    return results


def write_video(path: Path, frames: list[np.ndarray], scale: int = 4, fps: int = 30) -> None:
    """Write ``(3, H, W)`` uint8 frames as an mp4, upscaled ``scale`` x (nearest)."""
    import imageio.v2 as imageio

    hwc = [np.repeat(np.repeat(f.transpose(1, 2, 0), scale, 0), scale, 1) for f in frames]
    with rundir.atomic_path(path) as tmp:
        imageio.mimwrite(tmp, hwc, fps=fps, macro_block_size=1)


def eval_envs(cfg: TrainConfig) -> dict[str, Any]:
    """The evaluation environments by background set: ``train`` and ``unseen`` (their own
    seeds), or one ``clean`` env when the environment has no distractions (DMC
    ``backgrounds="none"``, driving ``distractions=False``: both sets would show the same images,
    and evaluating twice would cost twice the time for the same numbers)."""
    from sarl.envs import make_env

    if not cfg.env.distracting:
        return {"clean": make_env(cfg.env, "train", seed=cfg.seed + 10_000)}
    return {
        "train": make_env(cfg.env, "train", seed=cfg.seed + 10_000),
        "unseen": make_env(cfg.env, "unseen", seed=cfg.seed + 20_000),
    }
