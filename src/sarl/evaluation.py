"""Evaluating an agent: deterministic episodes (:func:`evaluate`), their video, the evaluation
environments of a run (:func:`eval_envs`), and ``sarl eval``'s evaluation of a run directory under
a condition (:func:`evaluate_run`), with the seed offsets of each."""

from __future__ import annotations

import datetime as _dt
import re
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from sarl import rundir
from sarl.config import TrainConfig

if TYPE_CHECKING:
    import numpy.typing as npt

    from sarl.agent import SACAgent
    from sarl.envs.base import Split

#: Environment seeds of the evaluations, as offsets from the run's seed: the training loop's
#: evaluation on the training backgrounds (or the one clean set), on the unseen ones, and
#: ``sarl eval``'s default (each its own stream, none the training environment's).
EVAL_TRAIN_SEED_OFFSET = 10_000
EVAL_UNSEEN_SEED_OFFSET = 20_000
EVAL_COMMAND_SEED_OFFSET = 30_000

#: Env fields an evaluation may not change: the agent's networks and inputs depend on them.
AGENT_FIELDS: tuple[str, ...] = ("task", "image_size", "frame_stack", "action_repeat")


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
        if frames is not None and video_path is not None:
            write_video(video_path, frames)
    return results


def write_video(path: Path, frames: list[np.ndarray], scale: int = 4, fps: int = 30) -> None:
    """Write ``(3, H, W)`` uint8 frames as an mp4, upscaled ``scale`` x (nearest)."""
    import imageio.v2 as imageio

    hwc: list[npt.ArrayLike] = [
        np.repeat(np.repeat(f.transpose(1, 2, 0), scale, 0), scale, 1) for f in frames
    ]
    with rundir.atomic_path(path) as tmp:
        imageio.mimwrite(tmp, hwc, fps=fps, macro_block_size=1)


def eval_envs(cfg: TrainConfig) -> dict[str, Any]:
    """The evaluation environments by background set: ``train`` and ``unseen`` (their own
    seeds), or one ``clean`` env when the environment has no distractions (DMC
    ``backgrounds="none"``, driving ``distractions=False``: both sets would show the same images,
    and evaluating twice would cost twice the time for the same numbers)."""
    from sarl.envs import make_env

    if not cfg.env.distracting:
        return {"clean": make_env(cfg.env, "train", seed=cfg.seed + EVAL_TRAIN_SEED_OFFSET)}
    return {
        "train": make_env(cfg.env, "train", seed=cfg.seed + EVAL_TRAIN_SEED_OFFSET),
        "unseen": make_env(cfg.env, "unseen", seed=cfg.seed + EVAL_UNSEEN_SEED_OFFSET),
    }


# ---------------------------------------------------------------------------------- sarl eval
def condition_of(split: str, sets: list[str]) -> str:
    """A file-name-safe name of an evaluation condition: the split, then each override
    (``unseen``, ``unseen+compositing=paste+camera_distraction=0.5``)."""
    parts = [split] + [s.removeprefix("env.") for s in sets]
    return re.sub(r"[^A-Za-z0-9_.=+-]", "_", "+".join(parts))


def checked_env_sets(sets: list[str], command: str = "sarl eval") -> list[str]:
    """``sets`` sorted, after checking that each is an ``env.FIELD=VALUE`` that leaves the agent's
    inputs (:data:`AGENT_FIELDS`) as the run's."""
    for item in sets:
        key = item.split("=", 1)[0]
        if not key.startswith("env.") or "=" not in item:
            raise ValueError(
                f"--set {item!r}: {command} changes only the environment (env.FIELD=VALUE, e.g. "
                "env.compositing=paste); the agent is the run's"
            )
        if key.removeprefix("env.") in AGENT_FIELDS:
            raise ValueError(
                f"--set {item!r} would change the agent's inputs ({', '.join(AGENT_FIELDS)} are "
                "the run's): change the distraction instead, or train a new run"
            )
    return sorted(sets)


def is_records(run_dir: Path) -> bool:
    """Whether ``run_dir`` is a records folder (``sarl records``): the final weights and no
    checkpoint, as committed under ``results/``."""
    ckpts = rundir.RunDir(run_dir).checkpoints
    return (run_dir / rundir.WEIGHTS).is_file() and not (ckpts.is_dir() and any(ckpts.iterdir()))


def evaluate_run(
    run_dir: Path,
    split: Split,
    sets: list[str],
    checkpoint: Literal["auto", "checkpoint", "weights"] | int = "auto",
    episodes: int = 10,
    seed: int | None = None,
    video: bool = False,
    out: Path | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    """``sarl eval``: ``episodes`` deterministic episodes of the agent of ``run_dir``
    (``checkpoint``: as :func:`sarl.build.load_agent`'s ``prefer``) on ``split`` of the run's
    environment changed by ``sets`` (``env.FIELD=VALUE``, :func:`checked_env_sets`), seeded
    ``seed`` (default the run's seed + :data:`EVAL_COMMAND_SEED_OFFSET`). Writes the result as
    JSON, named by its condition and a time stamp, never over another, under ``out`` (default
    the run's evals folder, refused for a records folder), with the first episode's video when
    ``video``; returns it. Every argument is checked before the learner is imported."""
    from sarl.config import apply_overrides
    from sarl.rundir import RunDir, write_json

    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    sets = checked_env_sets(sets)
    run_dir = Path(run_dir)
    if out is None and is_records(run_dir):
        raise ValueError(
            f"{run_dir} is a records folder (final weights, no checkpoints): it stays as sarl "
            "records wrote it; pass --out DIR for the evaluation's files"
        )
    apply_overrides(RunDir(run_dir).read_config(), sets)  # (checked before the agent loads)
    from sarl.build import load_agent
    from sarl.envs import make_env

    agent, cfg = load_agent(run_dir, device=device, prefer=checkpoint)
    cfg = apply_overrides(cfg, sets)  # validated as any config, before anything is written
    seed = cfg.seed + EVAL_COMMAND_SEED_OFFSET if seed is None else seed
    env = make_env(cfg.env, split, seed=seed)
    condition = condition_of(split, sets)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    out_dir = RunDir(run_dir).evals if out is None else out
    out_dir.mkdir(parents=out is not None, exist_ok=True)
    video_path = out_dir / f"{condition}_{stamp}.mp4" if video else None
    try:
        rows = evaluate(agent, env, episodes, video_path)
    finally:
        env.close()
    returns = [r["return"] for r in rows]
    result = {
        "run_dir": str(run_dir),
        "split": split,
        "condition": condition,
        "env_overrides": sets,
        "checkpoint": checkpoint,
        "episodes": rows,
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "updates": agent.num_updates,
        "seed": seed,
        "video": str(video_path) if video_path else None,
    }
    write_json(out_dir / f"{condition}_{stamp}.json", result)
    return result
