"""Helpers shared by the test modules (pytest puts this folder on ``sys.path``)."""

from __future__ import annotations

import csv
import functools
import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

os.environ.setdefault("MUJOCO_GL", "egl")  # the CI default; sarl.envs.rendering would probe the same

from sarl.config import AgentConfig, EnvConfig, TrainConfig  # noqa: E402

#: A learner small enough to train in seconds on a CPU.
TINY_AGENT = AgentConfig(hidden_dim=32, num_filters=8, batch_size=16)
TASK = "cartpole-swingup"  # action repeat 8: an episode is 125 agent steps


def tiny_cfg(**kw) -> TrainConfig:
    """A real 130-step DrQ run on cartpole-swingup (100 random steps, 30 updates, one
    evaluation at the end), overridable field by field."""
    base = dict(
        env=EnvConfig(task=TASK),
        agent=TINY_AGENT,
        method="drq",
        seed=3,
        frames=8 * 130,
        seed_steps=100,
        eval_every_frames=8 * 130,
        eval_episodes=1,
        checkpoint_every_frames=1000,
        progress=False,
        num_threads=1,
    )
    base.update(kw)
    return TrainConfig(**base)


BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@functools.cache
def benchmark_module(name: str) -> ModuleType:
    """``benchmarks/<name>.py`` imported by path (the folder is not a package), under the name the
    benchmark scripts import it by (``import naive``)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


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
