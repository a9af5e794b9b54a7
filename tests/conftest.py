"""Helpers shared by the test modules (pytest puts this folder on ``sys.path``)."""

from __future__ import annotations

import csv
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # the CI default; sarl.envs.rendering would probe the same


def read_csv(path: Path) -> list[dict[str, str]]:
    """Rows of a CSV file as dicts of strings."""
    with Path(path).open() as f:
        return list(csv.DictReader(f))


def latest_payload(run: Path) -> dict:
    """The newest usable checkpoint payload of a run directory."""
    from sarl.checkpoint import CheckpointStore
    from sarl.rundir import RunDir

    return CheckpointStore(RunDir(run).checkpoints).latest_state()


def load_replay(run: Path, obs_shape=(9, 84, 84), action_dim: int = 1, capacity: int = 100_000):
    """The replay buffer of a run's newest checkpoint."""
    from sarl.checkpoint import CheckpointStore
    from sarl.replay import ReplayBuffer
    from sarl.rundir import RunDir

    buf = ReplayBuffer(capacity, obs_shape, action_dim, 3)
    CheckpointStore(RunDir(run).checkpoints).load(replay=buf)
    return buf


def records(run: Path, drop: tuple[str, ...] = ("fps", "wall_time")) -> dict[str, list[dict[str, str]]]:
    """train.csv and eval.csv of a run without the wall-clock columns (what two runs of the same
    settings must agree on)."""
    out = {}
    for name in ("train.csv", "eval.csv"):
        rows = read_csv(Path(run) / name) if (Path(run) / name).exists() else []
        out[name] = [{k: v for k, v in r.items() if k not in drop} for r in rows]
    return out


def rollout(env, actions) -> tuple[list, list[float], list[dict]]:
    """Reset ``env`` and apply ``actions`` in order, stopping at an episode end.

    Returns ``(observations, rewards, infos)``: ``observations[0]`` is the reset's observation and
    ``infos[0]`` its info (``env.last_info`` where the env has one, else ``{}``); entry ``i + 1`` of
    ``observations`` and ``infos`` and entry ``i`` of ``rewards`` are those of step ``i``.
    """
    obs = [env.reset()]
    infos = [dict(getattr(env, "last_info", {}) or {})]
    rewards = []
    for a in actions:
        r = env.step(a)
        obs.append(r.obs)
        rewards.append(r.reward)
        infos.append(r.info)
        if r.done:
            break
    return obs, rewards, infos
