"""The training loop: collect, update, evaluate on training and unseen backgrounds, checkpoint.

The run directory is described in ``docs/run_directory.md``. One agent step = ``action_repeat``
frames; ``frame = step * action_repeat`` is logged with every record. Checkpoints are written at
episode ends, so a resumed run starts a fresh episode from exactly the saved learner, buffer and
counters; CSV rows written after the checkpoint are dropped on resume (nothing is duplicated).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import os
import platform
import random
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sarl.agent import NonFiniteLossError, SACAgent, resolve_device
from sarl.allocator import tune_allocator
from sarl.checkpoint import (
    CHECKPOINT_NAME,
    REPLAY_NAME,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from sarl.config import TrainConfig, to_dict, train_config_from_dict
from sarl.logger import CSVLog, MetricMeans, TensorBoardLog
from sarl.objectives.base import make_objective
from sarl.replay import Batch, ReplayBuffer

#: Fields that may differ between a run's stored config and the config it is resumed with.
RESUMABLE_CHANGES = ("frames", "progress", "device", "num_threads", "tensorboard", "checkpoint_every_frames",
                     "checkpoint_every_minutes")



# ---------------------------------------------------------------------------------- run dir
def write_json_atomic(path: Path, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` via a temp file + rename."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")
    os.replace(tmp, path)


def read_config(run_dir: str | os.PathLike) -> TrainConfig:
    """The resolved :class:`TrainConfig` stored in ``run_dir/config.json``."""
    run_dir = Path(run_dir)
    path = run_dir / "config.json"
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory {run_dir} does not exist")
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a sarl run directory: {path} is missing")
    try:
        return train_config_from_dict(json.loads(path.read_text()))
    except (json.JSONDecodeError, TypeError, ValueError) as e:
        raise ValueError(f"{path} is corrupt or not a sarl config: {e}") from e


def _git_revision() -> dict[str, Any]:
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip() != ""
    except (OSError, subprocess.SubprocessError):
        rev, dirty = "", False
    return {"revision": rev or "unknown", "dirty": dirty}


def _package_versions() -> dict[str, str]:
    from importlib import metadata

    out = {}
    for name in ("sarl", "torch", "numpy", "mujoco", "dm-control", "gymnasium", "highway-env", "carla"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def _meta(device: torch.device) -> dict[str, Any]:
    return {
        "git": _git_revision(),
        "packages": _package_versions(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "host": platform.node(),
        "device": str(device),
        "cuda_device": torch.cuda.get_device_name(device) if device.type == "cuda" else None,
        "torch_threads": torch.get_num_threads(),
        "command": sys.argv,
        "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }


def _config_diff(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict) and k != "method_options":
            out += _config_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} -> {vb!r}")
    return out


def prepare_run_dir(run_dir: Path, cfg: TrainConfig, resume: bool) -> None:
    """Create a new run directory or check that ``cfg`` may resume the one there.

    Raises FileExistsError when ``run_dir`` holds anything and ``resume`` is False; ValueError when
    resuming with a config that differs in more than :data:`RESUMABLE_CHANGES`.
    """
    if resume:
        stored = read_config(run_dir)
        diff = [d for d in _config_diff(to_dict(stored), to_dict(cfg))
                if d.split(":")[0] not in RESUMABLE_CHANGES]
        if diff:
            raise ValueError(f"cannot resume {run_dir} with a different config: {'; '.join(diff)} "
                             f"(only {', '.join(RESUMABLE_CHANGES)} may change)")
        return
    if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        raise FileExistsError(
            f"run directory {run_dir} already exists and is not empty; pass --resume to continue it "
            f"or choose another --run-dir (sarl never overwrites a run)"
        )
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)


# ---------------------------------------------------------------------------------- evaluation
def evaluate(agent: SACAgent, env: Any, episodes: int, video_path: Path | None = None,
             progress: Any = None) -> list[dict[str, Any]]:
    """Run ``episodes`` deterministic episodes; returns one dict per episode.

    Each dict has ``return``, ``length``, ``video`` (the background video or driving scenery the
    episode showed, when the env's info names it) and, when the environment reports them at
    episode end in ``info["episode_metrics"]`` (driving), those metrics. The first episode is written to
    ``video_path`` (mp4) when given.
    """
    results = []
    for ep in range(episodes):
        obs = env.reset()
        frames = [obs[-3:]] if (video_path is not None and ep == 0) else None
        ret, length, info, shown = 0.0, 0, {}, None
        while True:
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
        if progress is not None:
            progress()
    return results


def write_video(path: Path, frames: list[np.ndarray], scale: int = 4, fps: int = 30) -> None:
    """Write ``(3, H, W)`` uint8 frames as an mp4, upscaled ``scale`` x (nearest)."""
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    hwc = [np.repeat(np.repeat(f.transpose(1, 2, 0), scale, 0), scale, 1) for f in frames]
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    imageio.mimwrite(tmp, hwc, fps=fps, macro_block_size=1)
    os.replace(tmp, path)


class EnvThread:
    """Runs every call of one environment on a dedicated thread (its GL context lives there), so
    the training loop can step it while an update runs: ``step_async(a)`` returns a future.

    Safe because the update samples the buffer before the new transition is added, exactly as in
    the sequential order (act -> update -> step -> add).
    """

    def __init__(self, factory: Any):
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sarl-env")
        self.env = self._pool.submit(factory).result()
        self.obs_shape, self.action_dim = self.env.obs_shape, self.env.action_dim
        self.action_repeat = self.env.action_repeat

    def reset(self) -> np.ndarray:
        return self._pool.submit(self.env.reset).result()

    def step_async(self, action: np.ndarray) -> Any:
        return self._pool.submit(self.env.step, action)

    def step(self, action: np.ndarray) -> Any:
        return self.step_async(action).result()

    def close(self) -> None:
        try:
            self._pool.submit(self.env.close).result()
        finally:
            self._pool.shutdown(wait=True)


def eval_envs(cfg: TrainConfig) -> dict[str, Any]:
    """The evaluation environments by background set: ``train`` and ``unseen`` (their own
    seeds), or one ``clean`` env when ``backgrounds="none"`` (both sets would show the same
    images: evaluating twice would cost twice the time for the same numbers)."""
    from sarl.envs import make_env

    if cfg.env.backgrounds == "none":
        return {"clean": make_env(cfg.env, "train", seed=cfg.seed + 10_000)}
    return {"train": make_env(cfg.env, "train", seed=cfg.seed + 10_000),
            "unseen": make_env(cfg.env, "unseen", seed=cfg.seed + 20_000)}


# ---------------------------------------------------------------------------------- building
def build_agent(cfg: TrainConfig, obs_shape: tuple[int, int, int], action_dim: int,
                device: torch.device) -> SACAgent:
    """The agent for ``cfg`` with the method's objective and its agent overrides applied.

    A method's overrides (e.g. SAR ``reference``: two updates per step) apply unless the user set
    that field away from the default explicitly.
    """
    objective = make_objective(cfg.method, dict(cfg.method_options), obs_shape, action_dim,
                               cfg.agent.feature_dim)
    agent_cfg = cfg.agent
    if objective is not None:
        defaults = type(agent_cfg)()
        over = {k: v for k, v in objective.agent_overrides().items()
                if getattr(agent_cfg, k) == getattr(defaults, k)}
        if over:
            agent_cfg = dataclasses.replace(agent_cfg, **over)
    return SACAgent(obs_shape, action_dim, agent_cfg, objective, device)


def load_agent(run_dir: str | os.PathLike, device: str = "cpu") -> tuple[SACAgent, TrainConfig]:
    """The agent of ``run_dir``'s latest checkpoint and the run's config (for eval / analysis)."""
    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    dev = resolve_device(device)
    state = load_checkpoint(run_dir / "checkpoints" / CHECKPOINT_NAME, map_location=dev)
    agent = build_agent(cfg, tuple(state["obs_shape"]), int(state["action_dim"]), dev)
    agent.load_full_state_dict(state["agent"])
    agent.eval()
    return agent, cfg


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    torch.manual_seed(seed)


# ---------------------------------------------------------------------------------- the loop
class _Trainer:
    def __init__(self, cfg: TrainConfig, run_dir: Path, resume: bool):
        from sarl.envs import make_env

        self.cfg, self.run_dir = cfg, run_dir
        prepare_run_dir(run_dir, cfg, resume)
        tune_allocator()
        if cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        self.device = resolve_device(cfg.device)
        _seed_everything(cfg.seed)
        self.overlap = cfg.overlap_env == "on" or (cfg.overlap_env == "auto" and self.device.type == "cuda")
        if self.overlap:
            self.env = EnvThread(lambda: make_env(cfg.env, "train", seed=cfg.seed))
        else:
            self.env = make_env(cfg.env, "train", seed=cfg.seed)
        self.eval_envs = eval_envs(cfg)
        self.action_repeat = self.env.action_repeat
        obs_shape, action_dim = tuple(self.env.obs_shape), int(self.env.action_dim)
        self.agent = build_agent(cfg, obs_shape, action_dim, self.device)
        self.replay = ReplayBuffer(cfg.replay_capacity, obs_shape, action_dim, cfg.env.frame_stack,
                                   seed=cfg.seed)
        self.action_rng = np.random.default_rng(cfg.seed + 1)
        self.total_steps = cfg.frames // self.action_repeat
        self.step = 0
        self.episode = 0
        self.next_eval = cfg.eval_every_frames
        self.next_ckpt = cfg.checkpoint_every_frames
        self.last_ckpt_time = time.monotonic()
        self.last_eval: dict[str, float] = {}
        self.train_log = CSVLog(run_dir / "train.csv")
        self.eval_log = CSVLog(run_dir / "eval.csv")
        ckpt = run_dir / "checkpoints" / CHECKPOINT_NAME
        if resume and ckpt.exists():
            self._restore(ckpt)
        elif resume:
            # Killed before its first checkpoint: start over, dropping any rows logged so far.
            self.train_log.truncate_after(0)
            self.eval_log.truncate_after(0)
        write_json_atomic(run_dir / "config.json", to_dict(cfg))
        meta_path = run_dir / "meta.json"
        meta = _meta(self.device)
        if resume and meta_path.exists():
            old = json.loads(meta_path.read_text())
            meta = {**old, "resumed": [*old.get("resumed", []), meta]}
        write_json_atomic(meta_path, meta)
        self.tb = TensorBoardLog(run_dir / "tb") if cfg.tensorboard else None

    # -- persistence
    def _payload(self) -> dict[str, Any]:
        return {
            "agent": self.agent.full_state_dict(),
            "counters": {"step": self.step, "episode": self.episode, "next_eval": self.next_eval,
                         "next_ckpt": self.next_ckpt},
            "rng": rng_state(),
            "action_rng": json.dumps(self.action_rng.bit_generator.state),
            "obs_shape": list(self.agent.obs_shape),
            "action_dim": self.agent.action_dim,
            "last_eval": dict(self.last_eval),
        }

    def _checkpoint_due_by_time(self) -> bool:
        minutes = self.cfg.checkpoint_every_minutes
        return minutes is not None and time.monotonic() - self.last_ckpt_time >= 60.0 * minutes

    def checkpoint(self) -> None:
        self.last_ckpt_time = time.monotonic()
        ckdir = self.run_dir / "checkpoints"
        # Buffer first, then the checkpoint that refers to it: a crash between the two leaves a
        # buffer newer than the checkpoint, detected on resume by its transition count.
        self.replay.save(ckdir / REPLAY_NAME)
        payload = self._payload()
        payload["replay_transitions"] = self.replay.num_transitions_added
        save_checkpoint(ckdir / CHECKPOINT_NAME, payload)

    def _restore(self, ckpt: Path) -> None:
        state = load_checkpoint(ckpt, map_location=self.device)
        self.agent.load_full_state_dict(state["agent"])
        self.replay.load(ckpt.parent / REPLAY_NAME)
        if self.replay.num_transitions_added != state["replay_transitions"]:
            raise ValueError(
                f"{ckpt.parent / REPLAY_NAME} holds {self.replay.num_transitions_added} transitions but "
                f"the checkpoint expects {state['replay_transitions']}: the run was killed while "
                f"checkpointing; restore a backup of the checkpoint directory"
            )
        c = state["counters"]
        self.step, self.episode = int(c["step"]), int(c["episode"])
        self.next_eval, self.next_ckpt = int(c["next_eval"]), int(c["next_ckpt"])
        set_rng_state(state["rng"])
        bg = self.action_rng.bit_generator
        bg.state = json.loads(state["action_rng"])
        self.last_eval = dict(state.get("last_eval", {}))
        self.train_log.truncate_after(self.step)
        self.eval_log.truncate_after(self.step)

    def _status(self, state: str, message: str = "") -> None:
        write_json_atomic(self.run_dir / "status.json", {
            "state": state, "frame": self.step * self.action_repeat, "step": self.step,
            "total_frames": self.total_steps * self.action_repeat, "message": message,
            "time": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        })

    # -- evaluation
    def run_eval(self, bar: Any) -> None:
        frame = self.step * self.action_repeat
        for bg, env in self.eval_envs.items():
            video = (self.run_dir / "videos" / f"eval_{bg}_{frame}.mp4") if self.cfg.save_video else None
            rows = evaluate(self.agent, env, self.cfg.eval_episodes, video)
            for i, r in enumerate(rows):  # "background": the set; "video": what the episode showed
                row = {"frame": frame, "step": self.step, "background": bg, "episode": i, **r}
                self.eval_log.write(row)
            mean = float(np.mean([r["return"] for r in rows]))
            self.last_eval[bg] = mean
            if self.tb is not None:
                self.tb.write({f"eval/{bg}/return": mean}, frame)
        if bar is not None:
            bar.set_postfix({f"eval_{k}": f"{v:.1f}" for k, v in self.last_eval.items()}, refresh=False)

    def sample_batch(self) -> Batch:
        """A batch for the agent: T-step windows when its objective needs them."""
        return self.agent.sample(self.replay).to(self.device)

    # -- main loop
    def run(self) -> dict[str, Any]:
        cfg, ar = self.cfg, self.action_repeat
        bar = None
        if cfg.progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=self.total_steps * ar, initial=self.step * ar, unit="frame",
                       dynamic_ncols=True, desc=f"{cfg.method} {cfg.env.task} s{cfg.seed}")
        self._status("running")
        metrics = MetricMeans()
        t_start, step_start = time.time(), self.step
        obs, ep_return, ep_len, ep_start = None, 0.0, 0, time.time()
        try:
            while self.step < self.total_steps:
                if obs is None:
                    obs = self.env.reset()
                    self.replay.add_first(obs)
                    ep_return, ep_len, ep_start = 0.0, 0, time.time()
                if self.step < cfg.seed_steps:
                    action = self.action_rng.uniform(-1, 1, self.agent.action_dim).astype(np.float32)
                    res = self.env.step(action)
                else:
                    action = self.agent.act(obs)
                    pending = self.env.step_async(action) if self.overlap else None
                    for _ in range(self.agent.cfg.updates_per_step):
                        metrics.add(self.agent.update(self.sample_batch()))
                    res = pending.result() if pending is not None else self.env.step(action)
                self.replay.add(action, res.reward, res.obs, res.terminated)
                obs = res.obs
                ep_return += res.reward
                ep_len += 1
                self.step += 1
                frame = self.step * ar
                if bar is not None:
                    bar.update(ar)
                if res.done:
                    row = {"frame": frame, "step": self.step, "episode": self.episode,
                           "episode_return": ep_return, "episode_length": ep_len,
                           "fps": ep_len * ar / max(time.time() - ep_start, 1e-9),
                           "wall_time": time.time() - t_start, **metrics.pop()}
                    self.train_log.write(row)
                    if self.tb is not None:
                        self.tb.write(row, frame)
                    self.episode += 1
                    obs = None
                if cfg.eval_episodes and (frame >= self.next_eval or self.step == self.total_steps):
                    self.run_eval(bar)
                    while self.next_eval <= frame:
                        self.next_eval += cfg.eval_every_frames
                if obs is None and (frame >= self.next_ckpt or self.step == self.total_steps
                                    or self._checkpoint_due_by_time()):
                    self.checkpoint()
                    while self.next_ckpt <= frame:
                        self.next_ckpt += cfg.checkpoint_every_frames
            if obs is not None:
                # Budget ended mid-episode: checkpoint anyway so eval/analysis can load the agent;
                # a later resume with more frames restarts the episode.
                self.checkpoint()
        except NonFiniteLossError as e:
            self._status("failed", f"{e} (last good checkpoint kept)")
            raise
        except BaseException as e:
            self._status("failed", f"{type(e).__name__}: {e}")
            raise
        finally:
            if bar is not None:
                bar.close()
            if self.tb is not None:
                self.tb.close()
            for env in (self.env, *self.eval_envs.values()):
                env.close()
        elapsed = time.time() - t_start
        self._status("finished")
        summary = {
            "run_dir": str(self.run_dir), "frames": self.step * ar, "steps": self.step,
            "episodes": self.episode, "updates": self.agent.num_updates,
            "fps": (self.step - step_start) * ar / max(elapsed, 1e-9), "eval": dict(self.last_eval),
        }
        write_json_atomic(self.run_dir / "summary.json", summary)
        return summary


def train(cfg: TrainConfig, run_dir: str | os.PathLike, resume: bool = False) -> dict[str, Any]:
    """Train ``cfg`` into ``run_dir`` (new, or continued when ``resume``). Returns a summary dict.

    Raises:
        FileExistsError: ``run_dir`` exists, is not empty and ``resume`` is False.
        ValueError: bad config, or resuming with a different config.
        NonFiniteLossError: a loss went NaN/inf (status.json says failed; last checkpoint kept).
    """
    return _Trainer(cfg, Path(run_dir), resume).run()
