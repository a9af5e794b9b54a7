"""The training loop: collect, update, evaluate on training and unseen backgrounds, checkpoint.

The run directory is :mod:`sarl.rundir` (``docs/run_directory.md``). One agent step =
``action_repeat`` frames; ``frame = step * action_repeat`` is logged with every record.

Reliability (docs/run_directory.md, "Faults"):

* Checkpoints (:class:`sarl.checkpoint.CheckpointStore`) are written at episode ends, every
  ``checkpoint_every_frames`` or ``checkpoint_every_minutes`` of wall time, whichever comes first;
  the replay buffer incrementally. A resume continues from exactly the saved learner, buffer,
  counters and environment streams: on the fp32 path with a fixed thread count, a DMC run killed
  and resumed writes the same records as one never killed (the driving environments keep no RNG
  stream in the checkpoint). CSV rows written after the checkpoint are dropped on resume
  (nothing is duplicated); a damaged newest checkpoint falls back to the previous one, which is
  then moved aside.
* SIGTERM / SIGINT (preemption, Ctrl-C) write a checkpoint where the run stands, set
  status.json to ``interrupted`` and raise :class:`~sarl.signals.RunInterrupted` (``sarl train`` exits with
  :data:`sarl.signals.EXIT_INTERRUPTED`); the resumed run starts a fresh episode (the interrupted one's
  transitions stay in the buffer, its return is not logged).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import random
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sarl import rundir
from sarl.agent import (
    NonFiniteLossError,
    check_finite_losses,
    native_bf16,
    resolve_device,
    resolve_precision,
)
from sarl.allocator import tune_allocator
from sarl.build import build_agent
from sarl.checkpoint import CheckpointError, CheckpointStore, TrainState, rng_state, set_rng_state
from sarl.config import TrainConfig
from sarl.envs.base import PixelEnv
from sarl.envs.capabilities import Resumable
from sarl.envs.wrappers import EnvThread
from sarl.evaluation import EvaluationInterrupted, eval_envs, evaluate
from sarl.logger import CSVLog, MetricMeans, TensorBoardLog
from sarl.machine import cpu_model, run_meta
from sarl.progress import TrainBar
from sarl.replay import Batch, ReplayBuffer
from sarl.signals import RunInterrupted, StopSignals

#: Seconds between two writes of a training run's progress.json (the frame it has reached, which
#: the sweep's bar reads: :class:`sarl.sweep.SweepProgress`).
PROGRESS_EVERY_S = 2.0


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    torch.manual_seed(seed)


# ---------------------------------------------------------------------------------- the loop
class _Trainer:
    """One run, set up by :meth:`__init__` in the order its steps are written, then :meth:`run`."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, resume: bool):
        self.rd, self.run_dir = rundir.RunDir(run_dir), run_dir
        self.cfg = cfg = self._config_as_it_runs(cfg, resume)
        self.rd.check(cfg, resume)  # (writes nothing)
        self._set_up_process(cfg)
        self._make_envs(cfg)
        self.rd.prepare(cfg, resume)
        try:
            self._start(cfg, resume)
        except BaseException as e:
            self._could_not_start(e)
            raise

    def _config_as_it_runs(self, cfg: TrainConfig, resume: bool) -> TrainConfig:
        """``cfg`` as it runs (:meth:`TrainConfig.resolved`, a resume as one of the run's stored
        config: what config.json holds), its precision made concrete for this run's device
        (:meth:`_run_precision`)."""
        cfg = cfg.resolved(self.rd.read_config() if resume and self.rd.is_run() else None)
        self.device = resolve_device(cfg.device)
        return self._run_precision(cfg)

    def _run_precision(self, cfg: TrainConfig) -> TrainConfig:
        """``cfg`` with an ``agent.precision="auto"`` left (a new run's; a resumed run keeps the
        one it started with, :meth:`TrainConfig.resolved`) made concrete: this device's faster
        precision (:func:`~sarl.agent.resolve_precision`). Warns when a run will compute bf16 on
        hardware that only emulates it."""
        if cfg.agent.precision == "auto":
            precision = resolve_precision(cfg.agent.precision, self.device)
            cfg = dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, precision=precision))
        if cfg.agent.precision == "bf16" and not native_bf16(self.device):
            where = cpu_model() if self.device.type == "cpu" else str(self.device)
            print(
                f"sarl: warning: agent.precision=bf16 on {where}, which has no bf16 hardware (AMX or "
                "AVX512-BF16 on a CPU): autocast emulates it and each update runs slower than fp32 "
                "(~2x on an AVX-512 CPU, far more on an AVX2-only one, whose bf16 matmuls run at "
                "~1/30 of fp32's speed). For new runs agent.precision=auto (--fast) picks fp32 here.",
                file=sys.stderr,
            )
        return cfg

    def _set_up_process(self, cfg: TrainConfig) -> None:
        """The allocator, torch's thread count and the global seeds, before anything is built."""
        tune_allocator()
        if cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        _seed_everything(cfg.seed)

    def _make_envs(self, cfg: TrainConfig) -> None:
        """The training environment (on a thread of its own when overlapped) and the evaluation
        ones. Made before the run directory: a bad video folder or task fails here and leaves no
        half-made run behind."""
        from sarl.envs import make_env

        self.overlap = cfg.overlap_env == "on" or (cfg.overlap_env == "auto" and self.device.type == "cuda")
        self.env: EnvThread | PixelEnv
        if self.overlap:
            self.env = EnvThread(lambda: make_env(cfg.env, "train", seed=cfg.seed))
        else:
            self.env = make_env(cfg.env, "train", seed=cfg.seed)
        self.eval_envs: dict[str, Any] = {}
        try:
            self.eval_envs = eval_envs(cfg)
        except BaseException:
            self._close_envs()
            raise

    def _start(self, cfg: TrainConfig, resume: bool) -> None:
        """Everything after the run directory exists: the learner, the counters, the records,
        the resume, the run's files and the loggers."""
        self._build_learner(cfg)
        self._start_counters(cfg)
        self._open_records()
        if resume:
            self._resume()
        self._write_run_files(cfg, resume)
        self._open_loggers(cfg)

    def _could_not_start(self, e: BaseException) -> None:
        """Close the environments and set status.json to ``failed``, at the frame it stood at."""
        self._close_envs()
        before = self.rd.read_status()
        at = (before.frame, before.step, before.total_frames) if before else (0, 0, self.cfg.frames)
        self.rd.write_status("failed", *at, f"could not start: {type(e).__name__}: {e}")

    def _build_learner(self, cfg: TrainConfig) -> None:
        """The agent, its replay buffer and the seed steps' action generator."""
        self.action_repeat = self.env.action_repeat
        c, h, w = self.env.obs_shape
        obs_shape, action_dim = (c, h, w), int(self.env.action_dim)
        self.agent = build_agent(cfg, obs_shape, action_dim, self.device)
        updates = cfg.agent.updates_per_step
        if updates is None:  # (TrainConfig.resolved fills in the method's value for the config's None)
            raise RuntimeError(f"the {cfg.method} run's config has no updates_per_step: resolve it first")
        self.updates_per_step: int = updates
        self.replay = ReplayBuffer(
            cfg.replay_capacity, obs_shape, action_dim, cfg.env.frame_stack, seed=cfg.seed
        )
        self.action_rng = np.random.default_rng(cfg.seed + 1)

    def _start_counters(self, cfg: TrainConfig) -> None:
        """The loop's counters and clocks at frame 0 (a resume then sets them from its checkpoint)."""
        self.total_steps = cfg.frames // self.action_repeat
        self.step = 0
        self.episode = 0
        self.next_eval = cfg.eval_every_frames
        self.next_ckpt = cfg.checkpoint_every_frames
        self.last_ckpt_time = time.monotonic()
        self.wall_base, self.t_start = 0.0, time.time()
        self.last_eval: dict[str, float] = {}
        self.restored_from: str | None = None
        self.eval_pending = False  # an evaluation begun and not finished (kept in checkpoints)
        self._should_stop: Callable[[], bool] | None = None
        self._metrics: MetricMeans | None = None  # the update metrics since the last log row

    def _open_records(self) -> None:
        """train.csv, eval.csv and the checkpoint store."""
        self.train_log = CSVLog(self.rd.train_csv)
        self.eval_log = CSVLog(self.rd.eval_csv)
        self.store = CheckpointStore(self.rd.checkpoints)

    def _resume(self) -> None:
        """Repair the CSV files, then continue from the newest usable checkpoint, or, killed
        before the first one, start over from frame 0 (dropping any rows logged so far)."""
        self.train_log.repair()  # a line torn by a kill in the middle of a write
        self.eval_log.repair()
        if self.store.has_checkpoint():
            self._restore()
            again = "; its evaluation there is done again" if self.eval_pending else ""
            print(
                f"sarl: resuming {self.rd.path} from frame {self.step * self.action_repeat} "
                f"(checkpoint {self.restored_from}){again}",
                file=sys.stderr,
            )
        else:
            self.train_log.truncate_after(0)
            self.eval_log.truncate_after(0)
            print(f"sarl: {self.rd.path} has no checkpoint yet: starting over from frame 0", file=sys.stderr)

    def _write_run_files(self, cfg: TrainConfig, resume: bool) -> None:
        """config.json as it runs, and this process's entry of meta.json."""
        self.rd.write_config(cfg)
        meta = run_meta(self.device, native_bf16(self.device))
        if self.restored_from is not None:
            meta["checkpoint"] = self.restored_from
        self.rd.append_meta(meta, resumed=resume)

    def _open_loggers(self, cfg: TrainConfig) -> None:
        """TensorBoard and W&B, when the config asks for them."""
        self.tb = TensorBoardLog(self.rd / rundir.TENSORBOARD) if cfg.tensorboard else None
        self.wandb = None
        if cfg.wandb:
            from sarl.config import to_dict
            from sarl.logger import WandbLog

            name = "/".join(self.run_dir.absolute().parts[-3:])
            self.wandb = WandbLog(self.run_dir, to_dict(cfg), cfg.wandb_project, name)

    # -- persistence
    def _envs(self) -> dict[str, Any]:
        env = self.env.env if isinstance(self.env, EnvThread) else self.env
        return {"train": env, **{f"eval/{k}": v for k, v in self.eval_envs.items()}}

    def _state(self) -> TrainState:
        streams = {k: e.rng_state() for k, e in self._envs().items() if isinstance(e, Resumable)}
        return TrainState(
            agent=self.agent.full_state_dict(),
            step=self.step,
            episode=self.episode,
            next_eval=self.next_eval,
            next_ckpt=self.next_ckpt,
            wall_time=self._wall(),
            eval_pending=self.eval_pending,
            rng=rng_state(),
            action_rng=dict(self.action_rng.bit_generator.state),
            env_streams=streams,
            obs_shape=list(self.agent.obs_shape),
            action_dim=self.agent.action_dim,
            last_eval=dict(self.last_eval),
        )

    def _wall(self) -> float:
        """Seconds of training so far, over every process of the run (kept in checkpoints)."""
        return self.wall_base + time.time() - self.t_start

    def _check_losses(self, means: dict[str, float] | None = None) -> None:
        """:func:`~sarl.agent.check_finite_losses` over the updates since the last log row (their
        ``means`` when the caller has read them already): run before anything that writes their
        effect (a log row, an evaluation, a checkpoint), so a NaN stops the run with no record or
        checkpoint of them."""
        if means is None and self._metrics is not None:
            means = self._metrics.peek()
        if means:
            check_finite_losses(means, f" in the updates before agent step {self.step}")

    def checkpoint(self) -> None:
        self._check_losses()
        self.last_ckpt_time = time.monotonic()
        self.store.save(self._state().to_payload(), self.step, self.replay)
        self._status("running")  # status.json follows the run: the frame of its newest checkpoint

    def _check_payload(self, state: dict[str, Any]) -> None:
        theirs = (list(state["obs_shape"]), int(state["action_dim"]))
        mine = (list(self.agent.obs_shape), self.agent.action_dim)
        if theirs != mine:
            raise ValueError(f"checkpoint is for (obs shape, action dim) {theirs}; this run has {mine}")

    def _restore(self) -> None:
        def warn(msg: str) -> None:
            print(f"sarl: {msg}", file=sys.stderr)

        try:
            loaded = self.store.load(
                map_location=self.device,
                replay=self.replay,
                check=self._check_payload,
                warn=warn,
                set_aside=True,
            )
        except CheckpointError as e:
            raise CheckpointError(
                f"{e}. The run cannot continue from its checkpoints; restore "
                f"{self.rd.checkpoints} from a backup or start a new run directory"
            ) from e
        state = TrainState.from_payload(loaded.payload)
        self.agent.load_full_state_dict(state.agent)
        self.step, self.episode = state.step, state.episode
        self.next_eval, self.next_ckpt = state.next_eval, state.next_ckpt
        self.wall_base = state.wall_time
        self.eval_pending = state.eval_pending
        set_rng_state(state.rng)
        self.action_rng.bit_generator.state = state.action_rng
        streams = state.env_streams
        for k, env in self._envs().items():
            if k in streams and isinstance(env, Resumable):
                env.set_rng_state(streams[k])
        self.last_eval = state.last_eval
        self.train_log.truncate_after(self.step)
        # An evaluation pending at the checkpoint is done again: rows it wrote after it go.
        self.eval_log.truncate_after(self.step - 1 if self.eval_pending else self.step)
        self.restored_from = loaded.path.name + (
            f" (skipped, moved aside as .damaged: {'; '.join(loaded.skipped)})" if loaded.skipped else ""
        )

    def _status(self, state: str, message: str = "") -> None:
        self.rd.write_status(
            state,
            frame=self.step * self.action_repeat,
            step=self.step,
            total_frames=self.total_steps * self.action_repeat,
            message=message,
        )

    def _checkpoint_due_by_time(self) -> bool:
        minutes = self.cfg.checkpoint_every_minutes
        return minutes is not None and time.monotonic() - self.last_ckpt_time >= 60.0 * minutes

    # -- evaluation
    def run_eval(self, bar: TrainBar | None) -> None:
        """One evaluation on every set, written to eval.csv whole or not at all: when the run is
        stopped part way (:class:`EvaluationInterrupted`), the evaluation envs' streams go back to
        where it began and :attr:`eval_pending` stays set, so a resume does it again, whole."""
        self._check_losses()
        frame = self.step * self.action_repeat
        streams = {bg: env.rng_state() for bg, env in self.eval_envs.items() if isinstance(env, Resumable)}
        self.eval_pending = True
        done = []
        try:
            for bg, env in self.eval_envs.items():
                video = self.rd.video(bg, frame) if self.cfg.save_video else None
                rows = evaluate(self.agent, env, self.cfg.eval_episodes, video, self._should_stop)
                done.append((bg, rows, video))
        except EvaluationInterrupted:
            for bg, state in streams.items():
                self.eval_envs[bg].set_rng_state(state)
            raise
        self.eval_pending = False
        for bg, rows, video in done:
            for i, r in enumerate(rows):  # "background": the set; "video": what the episode showed
                row = {"frame": frame, "step": self.step, "background": bg, "episode": i, **r}
                self.eval_log.write(row)
            mean = float(np.mean([r["return"] for r in rows]))
            self.last_eval[bg] = mean
            if self.tb is not None:
                self.tb.write({f"eval/{bg}/return": mean}, frame)
            if self.wandb is not None:
                self.wandb.write_eval(bg, rows, frame, video)
        if bar is not None:
            bar.set_postfix({f"eval_{k}": f"{v:.1f}" for k, v in self.last_eval.items()})

    def sample_batch(self) -> Batch:
        """A batch for the agent: T-step windows when its objective needs them."""
        return self.agent.sample(self.replay).to(self.device)

    # -- main loop
    def _act_and_step(self, obs: np.ndarray, metrics: MetricMeans) -> tuple[np.ndarray, Any]:
        """One agent step: a random action during the seed steps, else the policy's with the
        updates (the env steps meanwhile when overlapped); the transition goes to the buffer."""
        if self.step < self.cfg.seed_steps:
            action = self.action_rng.uniform(-1, 1, self.agent.action_dim).astype(np.float32)
            res = self.env.step(action)
        else:
            action = self.agent.act(obs)
            if not np.isfinite(action).all():  # (read on the host anyway) weights gone NaN?
                self._check_losses()
            pending = self.env.step_async(action) if isinstance(self.env, EnvThread) else None
            for _ in range(self.updates_per_step):
                metrics.add(self.agent.update(self.sample_batch()))
            res = pending.result() if pending is not None else self.env.step(action)
        self.replay.add(action, res.reward, res.obs, res.terminated)
        self.step += 1
        return action, res

    def _log_episode(self, ep: _Episode, metrics: MetricMeans) -> None:
        frame = self.step * self.action_repeat
        means = metrics.pop()
        self._check_losses(means)
        row = {
            "frame": frame,
            "step": self.step,
            "episode": self.episode,
            "episode_return": ep.ret,
            "episode_length": ep.length,
            "fps": ep.length * self.action_repeat / max(time.time() - ep.start, 1e-9),
            "wall_time": self._wall(),
            **means,
        }
        self.train_log.write(row)
        if self.tb is not None:
            self.tb.write(row, frame)
        if self.wandb is not None:
            self.wandb.write(row, frame)
        self.episode += 1

    def _evaluate(self, bar: TrainBar | None) -> None:
        """:meth:`run_eval`, then the next evaluation's frame moves past this one."""
        self.run_eval(bar)
        frame = self.step * self.action_repeat
        while self.next_eval <= frame:
            self.next_eval += self.cfg.eval_every_frames

    def _after_step(self, between_episodes: bool, bar: TrainBar | None) -> None:
        """Evaluate and checkpoint when due (checkpoints only between episodes). Between episodes
        an evaluation is preceded by a checkpoint that has it pending, so a run killed during
        the evaluation (which takes minutes) loses only the evaluation, which its resume does
        again; the last evaluation comes first, so the final checkpoint holds its scores."""
        cfg, frame, last = self.cfg, self.step * self.action_repeat, self.step == self.total_steps
        if cfg.eval_episodes and (frame >= self.next_eval or last):
            if between_episodes and not last:
                self.eval_pending = True
                self._checkpoint_and_advance()
            self._evaluate(bar)
        if between_episodes and (frame >= self.next_ckpt or last or self._checkpoint_due_by_time()):
            self._checkpoint_and_advance()

    def _checkpoint_and_advance(self) -> None:
        """:meth:`checkpoint`, then the next checkpoint's frame moves past this one."""
        self.checkpoint()
        frame = self.step * self.action_repeat
        while self.next_ckpt <= frame:
            self.next_ckpt += self.cfg.checkpoint_every_frames

    def _loop(self, bar: TrainBar | None, signals: StopSignals) -> None:
        metrics = self._metrics = MetricMeans()
        obs, ep = None, _Episode()

        def stop_if_signalled() -> None:
            if signals.received is not None:
                self.checkpoint()
                raise RunInterrupted(self.run_dir, signals.received, self.step * self.action_repeat)

        self._should_stop = lambda: signals.received is not None
        self._next_progress = time.monotonic()
        if self.eval_pending:  # stopped in the middle of an evaluation: do it again, whole
            with contextlib.suppress(EvaluationInterrupted):
                self._evaluate(bar)
            stop_if_signalled()
        while self.step < self.total_steps:
            stop_if_signalled()
            if obs is None:
                obs, ep = self.env.reset(), _Episode()
                self.replay.add_first(obs)
            _, res = self._act_and_step(obs, metrics)
            obs = res.obs
            ep.ret, ep.length = ep.ret + res.reward, ep.length + 1
            if bar is not None:
                bar.advance(self.action_repeat)
            if time.monotonic() >= self._next_progress:
                self._next_progress = time.monotonic() + PROGRESS_EVERY_S
                self.rd.write_progress(self.step * self.action_repeat)
            if res.done:
                self._log_episode(ep, metrics)
                obs = None
            try:
                self._after_step(obs is None, bar)
            except EvaluationInterrupted:
                stop_if_signalled()
        stop_if_signalled()
        if obs is not None:
            # Budget ended mid-episode: checkpoint anyway so eval/analysis can load the agent;
            # a later resume with more frames restarts the episode.
            self.checkpoint()

    def run(self) -> dict[str, Any]:
        cfg, ar = self.cfg, self.action_repeat
        bar = None
        if cfg.progress:
            desc = f"{cfg.method} {cfg.env.task} s{cfg.seed}"
            bar = TrainBar(desc, self.total_steps * ar, self.step * ar, cfg.seed_steps * ar)
        self._status("running")
        self.t_start, step_start = time.time(), self.step
        # The handlers stay on until the run's status is written: a second signal while the
        # first one's checkpoint is being written changes nothing.
        with StopSignals() as signals:
            try:
                self._loop(bar, signals)
            except RunInterrupted as e:
                self._status("interrupted", str(e))
                raise
            except NonFiniteLossError as e:
                self._status("failed", f"{e} (last good checkpoint kept)")
                raise
            except KeyboardInterrupt as e:  # a signal outside sarl's handlers: not a failure
                self._status("interrupted", f"KeyboardInterrupt {e}".strip())
                raise
            except BaseException as e:
                self._status("failed", f"{type(e).__name__}: {e}")
                raise
            finally:
                self._close(bar)
        elapsed = time.time() - self.t_start
        self._status("finished")
        old = self.rd.path / rundir.SUMMARY
        if self.step == step_start and old.exists():
            return rundir.read_json(old)  # nothing ran (a finished run resumed): keep its summary
        summary = {
            "run_dir": str(self.run_dir),
            "frames": self.step * ar,
            "steps": self.step,
            "episodes": self.episode,
            "updates": self.agent.num_updates,
            # All frames this process stepped (random seed frames included) per second of it;
            # the progress bar's frame/s leaves the seed frames out (docs/run_directory.md).
            "process_frames_per_s": (self.step - step_start) * ar / max(elapsed, 1e-9),
            "wall_time": self._wall(),
            "eval": dict(self.last_eval),
        }
        self.rd.write_summary(summary)
        return summary

    def _close(self, bar: TrainBar | None) -> None:
        if bar is not None:
            bar.close()
        if self.tb is not None:
            self.tb.close()
        if self.wandb is not None:
            self.wandb.close()
        self._close_envs()

    def _close_envs(self) -> None:
        for env in (self.env, *self.eval_envs.values()):
            env.close()


@dataclasses.dataclass
class _Episode:
    """The running episode's return, length and start time."""

    ret: float = 0.0
    length: int = 0
    start: float = dataclasses.field(default_factory=time.time)


def train(cfg: TrainConfig, run_dir: str | os.PathLike, resume: bool = False) -> dict[str, Any]:
    """Train ``cfg`` into ``run_dir`` (new, or continued when ``resume``). Returns a summary dict.

    Raises:
        FileExistsError: ``run_dir`` exists, is not empty and ``resume`` is False.
        ValueError: bad config, or resuming with a different experiment.
        CheckpointError: resuming, and no checkpoint of the run is usable.
        NonFiniteLossError: a loss went NaN/inf (status.json says failed; last checkpoint kept).
        RunInterrupted: SIGTERM/SIGINT; a checkpoint was written (status.json: interrupted).
    """
    return _Trainer(cfg, Path(run_dir), resume).run()
