"""Helpers shared by test modules across tests/ (pytest puts this folder on ``sys.path``), and the
suite's test order. What one concern alone needs lives in :mod:`helpers` (``helpers.objectives``,
``helpers.sweep``); subfolders have no ``__init__.py``, so their test files need names unique in
tests/."""

from __future__ import annotations

import csv
import functools
import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

os.environ.setdefault("MUJOCO_GL", "egl")  # the CI default; sarl.envs.rendering would probe the same


import torch  # noqa: E402

from sarl.config import AgentConfig, DMCEnvConfig, EnvConfig, TrainConfig  # noqa: E402
from sarl.envs.capabilities import ResetInfo  # noqa: E402

# Under pytest-xdist (scripts/test.sh runs ``-n auto``: one worker per core) the workers share the
# cores: each computes with its share of them, since two processes at torch's default thread
# count thrash on a 2-core machine (each ran 5-7x slower). Subprocesses the tests start get
# their thread count from their own arguments (``num_threads=1``) or from ``sarl sweep``.
if os.environ.get("PYTEST_XDIST_WORKER_COUNT"):
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])))

#: A learner small enough to train in seconds on a CPU.
TINY_AGENT = AgentConfig(hidden_dim=32, num_filters=8, batch_size=16)
TASK = "cartpole-swingup"  # action repeat 8: an episode is 125 agent steps
#: Frame size of the test runs: at 48 pixels the learner's update costs about a third of what it
#: does at the default 84 (its conv maps shrink from 35x35 to 17x17).
TINY_IMAGE = 48
#: Rendering of the test runs: ``draft`` (no shadows or reflections) makes an agent step about 4x
#: cheaper on llvmpipe. tests/envs/test_dmc.py checks both qualities, and
#: ``test_training_run_writes_a_complete_run_directory`` trains at full quality.
TINY_RENDER = "draft"
#: The EnvConfig fields every test run sets (:func:`tiny_env`, :func:`tiny_sets`).
TINY_ENV_FIELDS = {"image_size": TINY_IMAGE, "render_quality": TINY_RENDER}


def tiny_env(**kw) -> EnvConfig:
    """The test runs' environment: :data:`TASK` with :data:`TINY_ENV_FIELDS`, ``kw`` on top."""
    return DMCEnvConfig(**{"task": TASK, **TINY_ENV_FIELDS, **kw})


def _tiny_env_overrides() -> dict[str, object]:
    """:data:`TINY_ENV_FIELDS` keyed as config overrides (``env.image_size``, ...)."""
    return {f"env.{k}": v for k, v in TINY_ENV_FIELDS.items()}


def tiny_sets(**fields: object) -> list[str]:
    """``--set`` arguments for the CLI: :data:`TINY_ENV_FIELDS` and :data:`TINY_AGENT`'s sizes, then
    ``fields`` (dots as ``__``: ``agent__lr=1e30`` -> ``--set agent.lr=1e30``)."""
    values = {
        **_tiny_env_overrides(),
        "agent.hidden_dim": TINY_AGENT.hidden_dim,
        "agent.num_filters": TINY_AGENT.num_filters,
        "agent.batch_size": TINY_AGENT.batch_size,
        **{k.replace("__", "."): v for k, v in fields.items()},
    }
    out: list[str] = []
    for k, v in values.items():
        out += ["--set", f"{k}={str(v).lower() if isinstance(v, bool) else v}"]
    return out


def tiny_cfg(**kw) -> TrainConfig:
    """A real 130-step DrQ run on cartpole-swingup (100 random steps, 30 updates, one
    evaluation at the end), overridable field by field."""
    base = dict(
        env=tiny_env(),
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
    # the scripts import their siblings as top-level modules (as when run from benchmarks/)
    sys.path.insert(0, str(BENCHMARKS))
    try:
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(BENCHMARKS))
    return mod


EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def example_module(name: str) -> ModuleType:
    """``examples/<name>.py`` imported by path, afresh at each call (the folder is not a
    package), as the module ``<name>_example``."""
    spec = importlib.util.spec_from_file_location(f"{name}_example", EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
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


def load_replay(
    run: Path, obs_shape=(9, TINY_IMAGE, TINY_IMAGE), action_dim: int = 1, capacity: int = 100_000
):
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
    infos = [dict(env.last_info) if isinstance(env, ResetInfo) else {}]
    rewards = []
    for a in actions:
        r = env.step(a)
        obs.append(r.obs)
        rewards.append(r.reward)
        infos.append(r.info)
        if r.done:
            break
    return obs, rewards, infos


def pytest_collection_modifyitems(config, items) -> None:
    """Run the ``heavy`` tests first, then the other ``slow`` ones, then the rest (a stable sort:
    each group keeps its files' order). With one worker per core the run then ends on many short
    tests, not on one long test while the other core idles."""

    def rank(item) -> int:
        return 0 if item.get_closest_marker("heavy") else 1 if item.get_closest_marker("slow") else 2

    items.sort(key=rank)
