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

import copy  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sarl.augment import random_shift  # noqa: E402
from sarl.config import AgentConfig, DMCEnvConfig, EnvConfig, TrainConfig  # noqa: E402
from sarl.nets import Actor, Critic, Encoder  # noqa: E402
from sarl.objectives.base import Objective, UpdateContext, make_objective  # noqa: E402
from sarl.replay import Batch, ReplayBuffer  # noqa: E402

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
#: cheaper on llvmpipe. tests/test_envs.py checks both qualities, and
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


# --------------------------------------------------------------------------------------------
# Objectives: tiny real networks, window batches and a real UpdateContext
# --------------------------------------------------------------------------------------------

OBS = (9, 16, 16)
A = 2
FEAT = 8
T = 5
B = 4


@dataclass
class World:
    """Real sarl networks on tiny shapes."""

    encoder: Encoder
    target_encoder: Encoder
    actor: Actor
    critic: Critic
    critic_target: Critic

    def modules(self) -> dict[str, torch.nn.Module]:
        return {
            "encoder": self.encoder,
            "target_encoder": self.target_encoder,
            "actor": self.actor,
            "critic": self.critic,
            "critic_target": self.critic_target,
        }


def make_world(seed: int = 0) -> World:
    torch.manual_seed(seed)
    enc = Encoder(OBS, FEAT, num_filters=4)
    actor = Actor(FEAT, A, hidden_dim=16)
    critic = Critic(FEAT, A, hidden_dim=16)
    # A trainable copy: a test can then prove the key/target path gets no gradient.
    tenc = copy.deepcopy(enc)
    return World(enc, tenc, actor, critic, copy.deepcopy(critic))


def make_batch(b: int = B, t: int = T, seed: int = 0, overlapping: bool = False) -> Batch:
    """Windows of ``t`` steps; with ``overlapping`` window i starts at slot i (slots shared)."""
    g = torch.Generator().manual_seed(seed)
    n_slots = b + t if overlapping else b * t
    frames = torch.randint(0, 256, (n_slots + 1, *OBS), dtype=torch.uint8, generator=g)
    if overlapping:
        idx = torch.arange(b)[:, None] + torch.arange(t)[None, :]
    else:
        idx = torch.arange(b * t).view(b, t)
    seq_obs = frames[idx]
    return Batch(
        obs=seq_obs[:, 0].clone(),
        action=torch.rand(b, A, generator=g) * 2 - 1,
        reward=torch.rand(b, generator=g),
        not_done=torch.ones(b),
        next_obs=frames[idx[:, 0] + 1].clone(),
        index=idx[:, 0].clone(),
        seq_obs=seq_obs,
        seq_next_obs=frames[idx + 1],
        seq_action=torch.rand(b, t, A, generator=g) * 2 - 1,
        seq_reward=torch.rand(b, t, generator=g),
        seq_not_done=torch.ones(b, t),
        seq_index=idx,
        seq_mask=torch.ones(b, t, dtype=torch.bool),
    )


def shift(obs: torch.Tensor) -> torch.Tensor:
    """A real random shift (DrQ) on uint8 frames."""
    return random_shift(obs, 2)


def make_ctx(world: World, batch: Batch, augment=shift, step: int = 0) -> UpdateContext:
    obs_aug = augment(batch.obs)
    return UpdateContext(
        encoder=world.encoder,
        target_encoder=world.target_encoder,
        actor=world.actor,
        critic=world.critic,
        augment=augment,
        features=world.encoder(obs_aug),
        obs_aug=obs_aug,
        step=step,
        discount=0.99,
    )


def build(method: str, options: dict, world: World) -> Objective:
    obj = make_objective(method, options, OBS, A, FEAT)
    assert obj is not None
    obj.bind(world.modules())
    return obj


def grads_none_or_zero(module: torch.nn.Module) -> bool:
    return all(p.grad is None or not p.grad.any() for p in module.parameters())


def grads_all_nonzero(params) -> bool:
    params = list(params)
    return bool(params) and all(p.grad is not None and p.grad.abs().sum() > 0 for p in params)


def losses_around_actor_change(method: str, options: dict, seed: int, scale: float | None):
    """``(loss, metrics)`` of ``method`` on one batch before and after moving every actor weight
    (by ``scale * randn`` or, with ``scale=None``, by +1), same RNG seed for both losses."""
    w = make_world()
    obj = build(method, options, w)
    batch = make_batch()
    ctx = make_ctx(w, batch)
    torch.manual_seed(seed)
    before = obj.loss(batch, ctx)
    with torch.no_grad():
        for p in w.actor.parameters():
            p.add_(1.0 if scale is None else scale * torch.randn_like(p))
    torch.manual_seed(seed)
    return before, obj.loss(batch, ctx)


def tiny_buffer(seed: int = 0) -> ReplayBuffer:
    """Three episodes of 9, 4 and 12 transitions (the 4-transition one holds no 5-step window)."""
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(200, OBS, A, frame_stack=3, seed=seed)
    for length in (9, 4, 12):
        buf.add_first(rng.integers(0, 256, OBS, dtype=np.uint8))
        for k in range(length):
            buf.add(
                rng.uniform(-1, 1, A),
                float(rng.uniform()),
                rng.integers(0, 256, OBS, dtype=np.uint8),
                terminated=(k == length - 1),
            )
    return buf


# --------------------------------------------------------------------------------------------
# Sweeps: a real, tiny training function with sarl.train.train's contract
# --------------------------------------------------------------------------------------------

EVAL_EVERY = 1000


def inject_failures(runs: Path, task: str, method: str, first: int) -> None:
    """Make the first ``first`` calls of each (task, method) run raise after their first
    evaluation and checkpoint (counted per seed in ``.fails-seed<N>`` beside the runs)."""
    d = runs / task / method
    d.mkdir(parents=True, exist_ok=True)
    (d / ".fail-first").write_text(str(first))


def fake_train(cfg, run_dir, resume: bool = False) -> dict:
    """A real, tiny training function with ``sarl.train.train``'s signature and contract, on the
    real run directory (:class:`sarl.rundir.RunDir`) and checkpoint store.

    Evaluates every 1000 frames (return = 10 * seed + frame / 1000 on both background sets) and
    checkpoints the frame reached. :func:`inject_failures` makes calls raise after the first
    evaluation and checkpoint; a ``.die-early`` file beside the runs makes a call fail before the
    run directory is a run (a stray file in it). Every call is logged to
    ``<run_dir>/../calls.log``.
    """
    from sarl.checkpoint import CheckpointStore
    from sarl.logger import CSVLog
    from sarl.rundir import RunDir

    run_dir = Path(run_dir)
    rd = RunDir(run_dir)
    if (run_dir.parent / ".die-early").exists():  # fails before writing config.json
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "core").write_text("x")
        raise OSError("died early")
    rd.prepare(cfg, resume)
    store = CheckpointStore(rd.checkpoints)
    start = store.latest_state()["counters"]["frame"] if resume and store.has_checkpoint() else 0
    with open(run_dir.parent / "calls.log", "a") as f:
        f.write(f"seed={cfg.seed} resume={resume} start={start} pid={os.getpid()}\n")
    rd.write_config(cfg)
    ar = cfg.env.resolved_action_repeat
    total = (cfg.frames // ar) * ar
    rd.write_status("running", start, start // ar, total)
    log = CSVLog(rd.eval_csv)
    log.truncate_after(start // ar)  # drop rows after the checkpoint, like sarl.train
    plan = run_dir.parent / ".fail-first"
    fails = run_dir.parent / f".fails-seed{cfg.seed}"
    for frame in range(start + EVAL_EVERY, total + 1, EVAL_EVERY):
        for bg in ("train", "unseen"):
            log.write(
                {
                    "frame": frame,
                    "step": frame // ar,
                    "background": bg,
                    "episode": 0,
                    "return": 10 * cfg.seed + frame / 1000,
                    "length": 1000 // ar,
                }
            )
        store.save({"counters": {"frame": frame}}, frame // ar)
        failed = int(fails.read_text()) if fails.exists() else 0
        if plan.exists() and failed < int(plan.read_text()):
            fails.write_text(str(failed + 1))
            rd.write_status("failed", frame, frame // ar, total, "RuntimeError: boom")
            raise RuntimeError("boom")
    rd.write_status("finished", total, total // ar, total)
    return {"frames": total}


def calls(runs: Path, task: str, method: str) -> list[str]:
    log = runs / task / method / "calls.log"
    return (
        [
            " ".join(x for x in line.split() if not x.startswith("pid="))
            for line in log.read_text().splitlines()
        ]
        if log.exists()
        else []
    )


def pytest_collection_modifyitems(config, items) -> None:
    """Run the ``heavy`` tests first, then the other ``slow`` ones, then the rest (a stable sort:
    each group keeps its files' order). With one worker per core the run then ends on many short
    tests, not on one long test while the other core idles."""

    def rank(item) -> int:
        return 0 if item.get_closest_marker("heavy") else 1 if item.get_closest_marker("slow") else 2

    items.sort(key=rank)
