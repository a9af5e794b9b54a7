"""``sarl sweep``: methods x tasks x seeds, one run directory each, on a local pool or Ray Tune.

Each (method, task, seed) trains into ``<runs_dir>/<task>/<method>/seed<seed>``. Re-running the
same sweep is safe and cheap:

- a run whose status.json says ``finished`` (at least the asked frames) is skipped;
- a run that exists but is not finished (``running`` after a kill, ``failed``) is resumed with
  ``resume=True`` (from its checkpoint; without one, ``sarl.train`` starts it over in place);
  a finished run asked for MORE frames is resumed too (``extend``);
- a run whose stored config differs from the asked one (beyond the fields a resume may change) is
  left alone and reported as ``conflict``; a non-empty directory without config.json as ``blocked``;
- a run another process is training right now (its lock file ``.seed<seed>.lock`` beside the run
  directory is held) is reported as ``busy``;
- with ``recorded=DIR`` (``--recorded``), a run that has no directory here but a finished record
  under ``DIR`` (``sarl records --out DIR``, same relative place, same config) is ``recorded``: not
  trained again. An experiment committed run by run as records can so go on on a new machine,
  training only the runs it lacks.

Engines: ``local`` (default) runs a ``ProcessPoolExecutor`` with the spawn start method, sized to
``os.cpu_count()``; ``ray`` runs the same runs as Ray Tune trials (Ray is an optional extra,
imported only then). The training function is injectable (``run_sweep(train_fn=...)``); it must
be a picklable top-level function with the signature of :func:`sarl.train.train`.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import re
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from sarl.checkpoint import CheckpointStore
from sarl.config import TrainConfig, apply_overrides, default_config
from sarl.errors import SetupError
from sarl.logger import last_logged_frame
from sarl.objectives.base import resolve_config, validate_config
from sarl.progress import frame_bar
from sarl.rundir import RunDir, resume_conflicts

TrainFn = Callable[..., Any]
"""``train_fn(cfg: TrainConfig, run_dir: pathlib.Path, resume: bool = False) -> dict``."""

#: Outcome states that count as success.
OK_STATES = ("finished", "skipped")


@dataclass(frozen=True)
class RunSpec:
    """One run of the sweep: its config and where it lives."""

    method: str
    task: str
    seed: int
    run_dir: str
    """Absolute path of the run directory."""
    cfg: TrainConfig
    record_dir: str | None = None
    """Absolute path where a finished record of this run would stand for it (``--recorded``)."""
    point: str = ""
    """Its point of the sweep's ``--grid``, e.g. ``agent.lr=0.001+agent.batch_size=128`` (empty
    without a grid): a folder of its own, and in its report label (:func:`plan_runs`)."""

    @property
    def lock_path(self) -> Path:
        """Lock file beside the run directory (the run directory itself must not pre-exist)."""
        d = Path(self.run_dir)
        return d.parent / f".{d.name}.lock"

    @property
    def label(self) -> str:
        """``task/method/seedN``, ``task/method/POINT/seedN`` for a point of a grid."""
        return "/".join([self.task, self.method, *([self.point] if self.point else []), f"seed{self.seed}"])


@dataclass
class RunOutcome:
    """What happened to one run.

    Attributes:
        action: what the sweep decided before running: ``new``, ``resume``, ``extend``, ``skip``,
            ``recorded``, ``conflict``, ``blocked``.
        state: ``finished`` (trained to the end now), ``skipped`` (already finished, here or as
            a record), ``failed``,
            ``running`` (train returned without finishing), ``conflict``, ``blocked``, ``busy``.
        frame: frame in status.json afterwards (-1 when unknown).
        attempts: calls of the training function.
        seconds: wall time spent on this run.
        message: error or explanation (empty when fine).
    """

    spec: RunSpec
    action: str
    state: str
    frame: int = -1
    attempts: int = 0
    seconds: float = 0.0
    message: str = ""
    errors: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """The run is finished (now or before)."""
        return self.state in OK_STATES


# --------------------------------------------------------------------------------------------
# Planning
# --------------------------------------------------------------------------------------------


def run_dir_for(runs_dir: str | os.PathLike, task: str, method: str, seed: int, point: str = "") -> Path:
    """``<runs_dir>/<task>/<method>/seed<seed>``, or ``.../<method>/<point>/seed<seed>`` for a
    point of a grid (absolute)."""
    return (Path(runs_dir) / task / method / point / f"seed{seed}").absolute()


@dataclass(frozen=True)
class GridAxis:
    """One ``--grid [METHOD:]KEY=V1,V2,...``: a config key and its values (as written)."""

    method: str | None
    key: str
    values: tuple[str, ...]


def parse_grid(items: Sequence[str], sets: Sequence[str] = ()) -> list[GridAxis]:
    """``["agent.lr=1e-3,5e-4", "sar:method_options.num_theta=64,128"]`` -> the grid's axes.

    Values are split at commas (so a value cannot hold one). Raises ``ValueError`` for an item
    without ``=``, an empty or repeated value, a key on two axes, or a key also given by ``--set``
    for the same runs (say it once)."""
    axes: list[GridAxis] = []
    for item in items:
        method, kv = split_set(item)
        if "=" not in kv:
            raise ValueError(f"--grid {item!r} is not of the form KEY=V1,V2 (e.g. agent.lr=1e-3,5e-4)")
        key, raw = kv.split("=", 1)
        values = tuple(v.strip() for v in raw.split(","))
        if not key or any(not v for v in values):
            raise ValueError(
                f"--grid {item!r}: a key and non-empty values are needed (e.g. agent.lr=1e-3,5e-4)"
            )
        if len(set(values)) != len(values):
            raise ValueError(f"--grid {item!r}: a value is repeated")
        for a in axes:
            if a.key == key and (a.method is None or method is None or a.method == method):
                raise ValueError(f"--grid gives {key} twice: one axis per key (its values after one '=')")
        for m, kv_set in map(split_set, sets):
            if kv_set.split("=", 1)[0] == key and (m is None or method is None or m == method):
                raise ValueError(f"{key} is in --grid and in --set: give it once")
        axes.append(GridAxis(method, key, values))
    return axes


def grid_points(axes: Sequence[GridAxis], method: str) -> list[list[str]]:
    """The ``key=value`` lists of ``method``'s points: the product of the axes that apply to it
    (in the order given), ``[[]]`` (one point, no grid) when none does."""
    import itertools

    mine = [a for a in axes if a.method is None or a.method == method]
    return [list(p) for p in itertools.product(*([f"{a.key}={v}" for v in a.values] for a in mine))]


def plan_runs(
    methods: Sequence[str],
    tasks: Sequence[str],
    seeds: Sequence[int],
    runs_dir: str | os.PathLike,
    frames: int | None = None,
    sets: Sequence[str] = (),
    threads_per_run: int | None = None,
    recorded: str | os.PathLike | None = None,
    grid: Sequence[str] = (),
) -> list[RunSpec]:
    """The sweep's runs, seed-major: seed 1 of every (task, method, grid point) first, then seed
    2, and so on (tasks, then methods, then points, in the order given). A sweep that runs fewer
    runs at a time than it has, stopped part way, thus leaves whole seeds of every method to
    compare, not all seeds of some methods and none of the others.

    ``grid``: ``[METHOD:]KEY=V1,V2,...`` items (:func:`parse_grid`); a method's runs are the
    product of the axes that apply to it. A point's runs get ``KEY=V`` like a set, a folder of
    their own (:func:`run_dir_for`) and the label ``"<label or method> KEY=V ..."``, which
    ``sarl report`` shows them by.

    Each config is ``default_config(task, method, seed)`` (the paper's settings for the task,
    driving's included) with ``frames`` and ``sets`` applied (``apply_overrides``); a set written
    ``METHOD:key=value`` applies to that method's runs only (e.g.
    ``sar:method_options.num_theta=128``). Unless ``sets`` say otherwise, runs show no progress bar
    of their own (``progress=false``; the sweep shows one) and, when ``threads_per_run`` is given,
    use that many torch threads (``num_threads``). ``recorded``: a folder of records whose
    finished runs are not trained again (:attr:`RunSpec.record_dir`).

    Raises:
        ValueError: empty methods/tasks/seeds, duplicates, or a bad ``--set``.
    """
    for name, values in (("methods", methods), ("tasks", tasks), ("seeds", seeds)):
        if not values:
            raise ValueError(f"no {name} given")
        if len(set(values)) != len(values):
            raise ValueError(f"duplicate {name}: {list(values)}")
    from sarl.envs.dmc import check_task

    for task in tasks:  # every name checked before any run starts
        check_task(task)
    set_keys = {split_set(s)[1].split("=", 1)[0] for s in sets}
    defaults: list[str] = []
    if "progress" not in set_keys:
        defaults.append("progress=false")
    if threads_per_run is not None and "num_threads" not in set_keys:
        defaults.append(f"num_threads={int(threads_per_run)}")
    axes = parse_grid(grid, sets)
    specs = []
    for seed in seeds:
        for task in tasks:
            for method in methods:
                mine = [kv for m, kv in map(split_set, sets) if m is None or m == method]
                for point in grid_points(axes, method):
                    cfg = default_config(task, method, int(seed))
                    if frames is not None:
                        cfg = replace(cfg, frames=int(frames))
                    cfg = validate_config(apply_overrides(cfg, [*defaults, *mine, *point]))
                    name = "+".join(point)
                    if name:
                        cfg = replace(cfg, label=f"{cfg.label or method} {' '.join(point)}")
                    d = run_dir_for(runs_dir, task, method, int(seed), name)
                    rec = (
                        None
                        if recorded is None
                        else str(run_dir_for(recorded, task, method, int(seed), name))
                    )
                    specs.append(
                        RunSpec(
                            method=method, task=task, seed=int(seed), run_dir=str(d), cfg=cfg,
                            record_dir=rec, point=name,
                        )
                    )  # fmt: skip
    return specs


def split_set(item: str) -> tuple[str | None, str]:
    """``"sar:method_options.num_theta=16"`` -> ``("sar", "method_options.num_theta=16")``."""
    key = item.split("=", 1)[0]
    if ":" in key:
        method, rest = item.split(":", 1)
        return method, rest
    return None, item


def config_conflicts(run_dir: Path, cfg: TrainConfig) -> list[str]:
    """Differences between the run's stored config and ``cfg`` that a resume may not make
    (:func:`sarl.rundir.resume_conflicts`, both resolved; stored -> asked)."""
    try:
        stored = RunDir(run_dir).read_config()
    except (OSError, ValueError) as e:
        return [f"config.json is unreadable: {e}"]
    return resume_conflicts(stored, cfg, resolve_config)


def decide(spec: RunSpec) -> tuple[str, str]:
    """What to do with ``spec``'s run directory now: ``(action, message)``.

    ``new`` (absent or empty), ``skip`` (finished with at least the asked frames), ``extend``
    (finished with fewer frames), ``resume`` (exists, not finished), ``conflict`` (config differs),
    ``blocked`` (non-empty without config.json); ``recorded`` (absent here, finished as a record,
    :func:`decide_record`).
    """
    d = RunDir(spec.run_dir)
    if d.is_empty():
        if spec.record_dir is not None and RunDir(spec.record_dir).is_run():
            return decide_record(spec)
        return "new", ""
    if not d.is_run():
        return "blocked", f"{d.path} exists but holds no config.json; move it away to run this"
    diff = config_conflicts(d.path, spec.cfg)
    if diff:
        return "conflict", "stored config differs (stored -> asked): " + "; ".join(diff)
    status = d.read_status()
    state = status.state if status is not None else None
    if state == "finished":
        target = run_frames(spec.cfg)  # the frame it finishes at
        if status.frame >= target:
            return "skip", ""
        return "extend", f"finished at frame {status.frame} < {target}"
    has_ckpt = CheckpointStore(d.checkpoints).has_checkpoint()
    return "resume", f"status {state or 'missing'}, " + (
        "from checkpoint" if has_ckpt else "no checkpoint: restart"
    )


def decide_record(spec: RunSpec) -> tuple[str, str]:
    """``recorded`` if ``spec.record_dir`` holds a finished record of this run (its config, at
    least the asked frames), else ``conflict``: a record holds no checkpoint, so it can be
    neither resumed nor extended, and training the run anew would give a second, different record
    of the same run."""
    rec = RunDir(spec.record_dir)
    diff = config_conflicts(rec.path, spec.cfg)
    if diff:
        return "conflict", f"its record {rec.path} has another config (recorded -> asked): " + "; ".join(diff)
    status = rec.read_status()
    target = run_frames(spec.cfg)
    if status is None or status.state != "finished" or status.frame < target:
        had = "no status.json" if status is None else f"{status.state} at frame {status.frame}"
        return "conflict", (
            f"its record {rec.path} did not finish {target} frames ({had}); a record cannot be "
            "resumed: move it away to train this run again"
        )
    return "recorded", f"finished record in {rec.path}"


def _done_frame(spec: RunSpec, action: str) -> int:
    """The frame a skipped (``skip``) or ``recorded`` run stands at."""
    return _status(Path(spec.record_dir if action == "recorded" else spec.run_dir))[1]


def _status(run_dir: Path) -> tuple[str, int, str]:
    s = RunDir(run_dir).read_status()
    return (s.state, s.frame, s.message) if s is not None else ("unknown", -1, "")


# --------------------------------------------------------------------------------------------
# Executing one run (in a worker process or Ray trial)
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _run_lock(path: Path) -> Iterator[bool]:
    """Hold an exclusive non-blocking ``flock`` on ``path``; yields False if another process has it."""
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        while True:
            f = stack.enter_context(open(path, "a+"))
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                yield False
                return
            try:  # the holder before us may have removed the file between our open and flock
                if os.stat(path).st_ino == os.fstat(f.fileno()).st_ino:
                    break
            except FileNotFoundError:
                pass
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        try:
            yield True
        finally:
            # Removed while still held, so no lock file outlives the sweep that made it.
            with contextlib.suppress(OSError):
                path.unlink()
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _lock_held(path: Path) -> bool:
    """Whether another process holds the :func:`_run_lock` of ``path`` now (no lock file is
    created for a run that has none)."""
    if not path.exists():
        return False
    with _run_lock(path) as got:
        return not got


def execute_run(
    train_fn: TrainFn, spec: RunSpec, max_failures: int = 0, raise_errors: bool = False
) -> RunOutcome:
    """Train ``spec`` unless it is done, retrying up to ``max_failures`` times (resuming each time).

    Args:
        train_fn: the training function (:func:`sarl.train.train` or a stand-in).
        spec: the run.
        max_failures: retries after a failed call.
        raise_errors: re-raise the training function's exception after the last attempt (Ray
            counts trial failures this way) instead of returning a ``failed`` outcome.
    """
    from sarl.train import RunInterrupted

    if _PREEMPTED is not None and _PREEMPTED.is_set():
        return RunOutcome(spec, "?", "interrupted", message="not started: preempted")
    t0 = time.time()
    run_dir = Path(spec.run_dir)
    with _run_lock(spec.lock_path) as got:
        if not got:
            return RunOutcome(spec, "busy", "busy", message=f"{spec.lock_path} is held by another process")
        first_action, msg = decide(spec)
        if first_action in ("skip", "recorded"):
            return RunOutcome(
                spec, first_action, "skipped", frame=_done_frame(spec, first_action), message=msg
            )
        if first_action in ("conflict", "blocked"):
            return RunOutcome(spec, first_action, first_action, message=msg)
        out = RunOutcome(spec, first_action, "failed", message=msg)
        action = first_action
        while True:
            out.attempts += 1
            try:
                train_fn(spec.cfg, run_dir, resume=action in ("resume", "extend"))
            except RunInterrupted as e:  # preempted: checkpointed; the next sweep resumes it
                out.state, out.frame, out.message = "interrupted", _status(run_dir)[1], str(e)
                out.seconds = time.time() - t0
                return out
            except Exception as e:  # noqa: BLE001 - any failure of a run is recorded, the sweep goes on
                out.errors.append(f"{type(e).__name__}: {e}")
                action, why = decide(spec)
                # not runnable: e.g. the failure left a directory without config.json
                runnable = action in ("new", "resume", "extend")
                if runnable and out.attempts <= max_failures:
                    continue
                out.state, out.frame = "failed", _status(run_dir)[1]
                out.message = out.errors[-1] if runnable else f"{out.errors[-1]}; not retried: {action} {why}"
                out.seconds = time.time() - t0
                if raise_errors:
                    raise
                return out
            state, frame, message = _status(run_dir)
            out.state, out.frame = state, frame
            out.message = message if state != "finished" else ""
            out.seconds = time.time() - t0
            return out


# --------------------------------------------------------------------------------------------
# Engines
# --------------------------------------------------------------------------------------------


#: Seconds between two reads of the runs' status.json files by the sweep's progress bar.
PROGRESS_POLL_S = 5.0


def run_frames(cfg: TrainConfig) -> int:
    """The frames a run of ``cfg`` trains: ``cfg.frames`` rounded down to whole agent steps."""
    ar = cfg.env.resolved_action_repeat
    return (cfg.frames // ar) * ar


class SweepProgress:
    """The sweep's progress bar, in frames: the frames its runs have reached out of the frames they
    train, so its rate and ETA cover hours-long runs, not only whole runs; the postfix counts the
    runs by state. A run's frames are the later of its status.json (rewritten at every
    checkpoint) and the last row of its train.csv (one per episode).

    Its rate and ETA count only the frames that cost training (:mod:`sarl.progress`): frames
    already trained when the sweep starts (resumed or extended runs) and each run's random seed
    steps count as done, not into the rate. A run's count never goes back: one resumed from
    a checkpoint before the frame it had reached counts again once it passes that frame. A run
    whose directory the sweep cannot read (a Ray trial on another node without shared storage)
    adds no frames."""

    def __init__(self, specs: Sequence[RunSpec], enabled: bool):
        self.dirs = [RunDir(spec.run_dir) for spec in specs]
        self.totals = [run_frames(spec.cfg) for spec in specs]
        self.seed_frames = [
            min(spec.cfg.seed_steps * spec.cfg.env.resolved_action_repeat, total)
            for spec, total in zip(specs, self.totals, strict=True)
        ]
        self.enabled = enabled
        self.reached = self.frames() if enabled else [0] * len(specs)
        #: below these frames a run's frames come at no training cost (see the class docstring)
        self.free_below = [max(r, s) for r, s in zip(self.reached, self.seed_frames, strict=True)]
        self.bar = frame_bar(sum(self.totals), sum(self.reached), f"sweep ({len(specs)} runs)", enabled)
        self._last_poll = time.monotonic()

    def frames(self) -> list[int]:
        """The frames each run has reached, from its status.json and its train.csv."""
        out = []
        for rd, total in zip(self.dirs, self.totals, strict=True):
            status = rd.read_status()
            reached = max(status.frame if status is not None else 0, last_logged_frame(rd.train_csv))
            out.append(min(max(reached, 0), total))
        return out

    def poll(self, counts: dict[str, int] | None = None, force: bool = False) -> None:
        """Read the runs' frames (at most every :data:`PROGRESS_POLL_S` unless ``force``) and show
        ``counts`` (runs by state) after the bar."""
        if not self.enabled:
            return
        if counts is not None:
            self.bar.set_postfix(counts, refresh=False)
        now = time.monotonic()
        if not force and now - self._last_poll < PROGRESS_POLL_S:
            return
        self._last_poll = now
        self.reached = [max(old, new) for old, new in zip(self.reached, self.frames(), strict=True)]
        # tqdm's average rate is (n - initial) / elapsed: the free frames go into initial. Both are
        # set before the one refresh (update() would draw a rate from the new n and the old initial).
        self.bar.n = sum(self.reached)
        self.bar.initial = sum(min(r, f) for r, f in zip(self.reached, self.free_below, strict=True))
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.poll(force=True)
            self.bar.close()

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the bar: Ray Tune saves its callbacks with the experiment's state, and
        a bar writing to a stream that does not pickle (pytest's captured stderr) would fail it.
        A copy shows nothing."""
        return {**self.__dict__, "bar": None, "enabled": False}

    def __enter__(self) -> SweepProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _counts(outcomes: Sequence[RunOutcome]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for o in outcomes:
        counts[o.state] = counts.get(o.state, 0) + 1
    return counts


#: In a local sweep's worker: set once the sweep is preempted (:func:`_init_worker`). A worker
#: takes its next run from the pool's queue before the current one ends, where cancelling its
#: future cannot reach it: :func:`execute_run` reads this first and starts nothing.
_PREEMPTED: Any = None


def _init_worker(preempted: Any) -> None:
    global _PREEMPTED
    _PREEMPTED = preempted


@contextlib.contextmanager
def _forward_preemption(pool: cf.ProcessPoolExecutor, futures: dict, preempted: Any) -> Iterator[list[int]]:
    """While the pool runs: SIGTERM/SIGINT to the sweep start no new run (queued futures are
    cancelled, and ``preempted``, an event the workers share, is set for the run a worker already
    holds) and send SIGTERM to every worker, whose run then checkpoints and stops
    (``interrupted``). Yields the signals received."""
    import signal
    import threading

    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def handle(signum: int, _frame: Any) -> None:
        received.append(signum)
        preempted.set()
        for f in futures:
            f.cancel()
        for proc in list(getattr(pool, "_processes", {}).values()):
            with contextlib.suppress(ProcessLookupError, OSError):
                os.kill(proc.pid, signal.SIGTERM)  # (a Ctrl-C reached them already as SIGINT)

    old = {sig: signal.signal(sig, handle) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield received
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _run_local(
    specs: Sequence[RunSpec], train_fn: TrainFn, workers: int, max_failures: int, progress: bool
) -> list[RunOutcome]:
    ctx = multiprocessing.get_context("spawn")
    outcomes: dict[int, RunOutcome] = {}
    preempted = ctx.Event()
    with (
        SweepProgress(specs, progress) as bar,
        cf.ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(preempted,)
        ) as pool,
    ):
        futures = {pool.submit(execute_run, train_fn, s, max_failures): i for i, s in enumerate(specs)}
        with _forward_preemption(pool, futures, preempted) as received:
            waiting = set(futures)
            while waiting:
                ended, waiting = cf.wait(waiting, timeout=PROGRESS_POLL_S, return_when=cf.FIRST_COMPLETED)
                for fut in ended:
                    i = futures[fut]
                    if fut.cancelled():
                        why = "not started: preempted"
                        outcomes[i] = RunOutcome(specs[i], "?", "interrupted", message=why)
                        continue
                    try:
                        outcomes[i] = fut.result()
                    except Exception as e:  # noqa: BLE001 - a worker died (killed by the OS) or pickling failed
                        state = "interrupted" if received else "failed"
                        why = f"worker error: {type(e).__name__}: {e}"
                        outcomes[i] = RunOutcome(specs[i], "?", state, message=why)
                bar.poll(_counts(list(outcomes.values())), force=bool(ended))
    return [outcomes[i] for i in range(len(specs))]


def _ray_trainable(config: dict[str, Any], specs: Sequence[RunSpec], train_fn: TrainFn) -> None:
    """Ray Tune function trainable: one run; raises on failure so Tune retries (and resumes) it."""
    from ray import tune

    out = execute_run(train_fn, specs[config["index"]], max_failures=0, raise_errors=True)
    tune.report({"state": out.state, "frame": out.frame, "action": out.action, "message": out.message})


def _import_ray():
    try:
        import ray
        from ray import tune
    except ImportError as e:
        raise SetupError(
            "--engine ray needs the ray extra: pip install 'sarl[ray]' (ray[tune]); "
            f"or use the default --engine local ({e})"
        ) from e
    return ray, tune


def _tune_progress(tune: Any, bar: SweepProgress, done: dict[int, tuple[str, int]]) -> type:
    """A Tune callback class that advances ``bar`` (on every turn of Tune's loop, at most every
    :data:`PROGRESS_POLL_S`) and records each trial's end in ``done``."""

    def counts() -> dict[str, int]:
        return {
            "ok": sum(v == "ok" for v, _ in done.values()),
            "error": sum(v == "error" for v, _ in done.values()),
        }

    class _Bar(tune.Callback):
        def on_step_begin(self, iteration: int, trials: list, **info: Any) -> None:
            bar.poll(counts())

        def _end(self, trial: Any, state: str) -> None:
            i = int(trial.config["index"])
            done[i] = (state, int(getattr(trial, "num_failures", 0)))
            bar.poll(counts(), force=True)

        def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self._end(trial, "ok")

        def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self._end(trial, "error")

    return _Bar


def _run_ray(
    specs: Sequence[RunSpec],
    train_fn: TrainFn,
    runs_dir: Path,
    workers: int | None,
    max_failures: int,
    progress: bool,
    address: str | None,
    cpus_per_trial: float,
    gpus_per_trial: float,
) -> list[RunOutcome]:
    os.environ.setdefault("RAY_AUTH_MODE", "disabled")  # no auth token written under $HOME
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_CHDIR_TO_TRIAL_DIR", "0")  # relative paths in configs keep working
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # with verbose=0: no Tune status tables, our bar only
    ray, tune = _import_ray()
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        bar = SweepProgress(specs, progress)
        done: dict[int, tuple[str, int]] = {}  # spec index -> (ok | error, failures Tune saw)
        _Bar = _tune_progress(tune, bar, done)

        trainable = tune.with_resources(
            tune.with_parameters(_ray_trainable, specs=list(specs), train_fn=train_fn),
            {"cpu": cpus_per_trial, "gpu": gpus_per_trial},
        )
        tuner = tune.Tuner(
            trainable,
            param_space={"index": tune.grid_search(list(range(len(specs))))},
            tune_config=tune.TuneConfig(
                max_concurrent_trials=workers,
                trial_name_creator=lambda t: specs[t.config["index"]].label.replace("/", "_"),
                trial_dirname_creator=lambda t: specs[t.config["index"]].label.replace("/", "_"),
            ),
            run_config=tune.RunConfig(
                name=f"sweep-{time.strftime('%Y%m%d-%H%M%S')}",
                storage_path=str((runs_dir / ".ray_tune").absolute()),
                failure_config=tune.FailureConfig(max_failures=max_failures),
                callbacks=[_Bar()],
                verbose=0,
            ),
        )
        results = tuner.fit()
        bar.close()
    finally:
        if started:
            ray.shutdown()
    return _ray_outcomes(specs, results, done)


def _ray_outcomes(
    specs: Sequence[RunSpec], results: Any, done: dict[int, tuple[str, int]]
) -> list[RunOutcome]:
    """One outcome per spec from Tune's results, the run directories' status and the failures the
    callback counted."""
    outcomes: list[RunOutcome] = []
    by_index: dict[int, Any] = {}
    for r in results:
        if r.config is not None and "index" in r.config:
            by_index[int(r.config["index"])] = r
    for i, spec in enumerate(specs):
        r = by_index.get(i)
        metrics = (r.metrics or {}) if r is not None else {}
        state, frame, message = _status(Path(spec.run_dir))
        action = str(metrics.get("action", "?"))
        if metrics.get("state") == "skipped":
            state = "skipped"
        elif metrics.get("state") in ("busy", "conflict", "blocked"):
            state, message = str(metrics["state"]), str(metrics.get("message", ""))
        elif r is None or r.error is not None:
            state = "failed"
            err = getattr(r.error, "cause", None) or r.error if r is not None else None  # unwrap RayTaskError
            message = f"{type(err).__name__}: {err}" if err is not None else "no Tune result"
        # Tune counts failures: a trial that completed ran failures + 1 times, a failed one failures times.
        tune_state, failures = done.get(i, ("", 0))
        attempts = (
            0
            if state in ("skipped", "busy", "conflict", "blocked")
            else (failures if tune_state == "error" else failures + 1)
        )
        outcomes.append(
            RunOutcome(
                spec,
                action,
                state,
                frame=frame,
                attempts=attempts,
                message=message,
                seconds=float(metrics.get("time_total_s", 0.0)),
            )
        )
    return outcomes


def _settle(specs: Sequence[RunSpec]) -> tuple[dict[int, RunOutcome], list[int], dict[int, str]]:
    """Finished, conflicting and blocked runs are settled here, so no worker or trial starts for
    them (execute_run decides again under the run's lock, so a run finished meanwhile is still
    skipped). Returns the settled outcomes, the indices still to run and every run's first action."""
    settled: dict[int, RunOutcome] = {}
    todo: list[int] = []
    first_action: dict[int, str] = {}
    for i, spec in enumerate(specs):
        action, msg = decide(spec)
        first_action[i] = action
        if action in ("skip", "recorded"):
            settled[i] = RunOutcome(spec, action, "skipped", frame=_done_frame(spec, action), message=msg)
        elif action in ("conflict", "blocked"):
            settled[i] = RunOutcome(spec, action, action, message=msg)
        else:
            todo.append(i)
    return settled, todo, first_action


def run_sweep(
    methods: Sequence[str],
    tasks: Sequence[str],
    seeds: Sequence[int],
    runs_dir: str | os.PathLike = "runs",
    frames: int | None = None,
    sets: Sequence[str] = (),
    workers: int | None = None,
    engine: str = "local",
    ray_address: str | None = None,
    cpus_per_trial: float = 1.0,
    gpus_per_trial: float = 0.0,
    max_failures: int = 0,
    train_fn: TrainFn | None = None,
    progress: bool = True,
    recorded: str | os.PathLike | None = None,
    grid: Sequence[str] = (),
) -> list[RunOutcome]:
    """Run every (method, task, seed, grid point) not yet finished; returns one outcome per run
    (plan order).

    Args:
        methods, tasks, seeds: what to run.
        runs_dir: root of the run directories.
        frames: frames per run (``None``: the TrainConfig default).
        sets: ``key=value`` config overrides applied to every run.
        workers: parallel runs (local: pool size, default ``os.cpu_count()``; ray: max concurrent
            trials, default limited by resources only, and the CPUs of a local Ray instance).
        engine: ``local`` or ``ray``.
        ray_address: Ray cluster to join (``ray.init(address=...)``); default a local instance.
        cpus_per_trial, gpus_per_trial: Ray resources of each trial.
        max_failures: retries of a failing run (each retry resumes it).
        train_fn: the training function (default :func:`sarl.train.train`).
        progress: show a tqdm bar over the runs' frames (:class:`SweepProgress`).
        recorded: a folder of records (``sarl records --out``): runs that have a finished record
            there and no directory under ``runs_dir`` are not trained (``recorded``).
        grid: ``[METHOD:]KEY=V1,V2,...`` items: a run per point of their product
            (:func:`plan_runs`).
    """
    if engine not in ("local", "ray"):
        raise ValueError(f"--engine must be 'local' or 'ray', got {engine!r}")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be >= 1 (or left out: one per core), got {workers}")
    if max_failures < 0:
        raise ValueError(f"--max-failures must be >= 0, got {max_failures}")
    if train_fn is None:
        from sarl.train import train as train_fn
    runs_dir = Path(runs_dir)
    ncpu = os.cpu_count() or 1
    axes = parse_grid(grid, sets)
    n_runs = sum(len(grid_points(axes, m)) for m in methods) * len(tasks) * len(seeds)
    if engine == "local":
        # Share the cores between concurrent runs (unless --set num_threads=... says otherwise).
        pool = max(1, min(workers or ncpu, n_runs))
        threads = max(1, ncpu // pool)
    else:
        threads = max(1, int(cpus_per_trial))
    specs = plan_runs(
        methods, tasks, seeds, runs_dir, frames, sets, threads_per_run=threads, recorded=recorded, grid=grid
    )
    runs_dir.mkdir(parents=True, exist_ok=True)
    settled, todo, first_action = _settle(specs)
    pending = [specs[i] for i in todo]
    ran: list[RunOutcome] = []
    if pending and engine == "local":
        ran = _run_local(pending, train_fn, min(pool, len(pending)), max_failures, progress)
    elif pending:
        ran = _run_ray(
            pending,
            train_fn,
            runs_dir,
            workers,
            max_failures,
            progress,
            ray_address,
            cpus_per_trial,
            gpus_per_trial,
        )
    for i, o in zip(todo, ran, strict=True):
        if o.state not in ("skipped", "busy", "conflict", "blocked"):
            o.action = first_action[i]  # a Ray retry starts as "resume"; report what the run needed first
        settled[i] = o
    return [settled[i] for i in range(len(specs))]


def format_outcomes(outcomes: Sequence[RunOutcome]) -> str:
    """A fixed-width table of run states plus a one-line summary."""
    header = ("task", "method", "seed", "action", "state", "frame", "tries", "time", "message")
    # frame -1: the run has no status.json (not started), shown as "-"
    rows = [header] + [
        (
            o.spec.task,
            f"{o.spec.method} {o.spec.point}".strip(),
            str(o.spec.seed),
            o.action,
            o.state,
            str(o.frame) if o.frame >= 0 else "-",
            str(o.attempts),
            f"{o.seconds:.0f}s",
            (o.message[:80] + "…") if len(o.message) > 81 else o.message,
        )
        for o in outcomes
    ]
    widths = [max(len(r[j]) for r in rows) for j in range(len(header) - 1)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r[:-1], widths, strict=True)) + "  " + r[-1] for r in rows]
    counts = _counts(outcomes)
    lines.append(f"{len(outcomes)} runs: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def _split(values: Sequence[str]) -> list[str]:
    """Accept both ``--methods sar drq`` and ``--methods sar,drq``."""
    return [v for item in values for v in item.split(",") if v]


def parse_seeds(values: Sequence[str]) -> list[int]:
    """Seeds from ``1 2 3``, ``1,2,3`` or ranges ``1-5`` (inclusive)."""
    seeds: list[int] = []
    for v in _split(values):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", v.strip())
        if m is None or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise ValueError(f"bad seed {v!r}: use non-negative integers or inclusive ranges like 1-5")
        lo = int(m.group(1))
        seeds += list(range(lo, int(m.group(2) or lo) + 1))
    return seeds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``sarl sweep``."""
    parser.add_argument("--methods", nargs="+", required=True, help="e.g. sar drq curl cresp dbc")
    parser.add_argument("--tasks", nargs="+", required=True, help="e.g. cartpole-swingup cheetah-run")
    parser.add_argument("--seeds", nargs="+", required=True, help="e.g. 1 2 3, or 1-5")
    parser.add_argument("--frames", type=int, default=None, help="frames per run (default: TrainConfig's)")
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override for every run, e.g. agent.batch_size=128; METHOD:key=value for one method's "
        "runs only, e.g. sar:method_options.num_theta=128 (repeatable)",
    )
    parser.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="a run per value, e.g. agent.lr=1e-3,5e-4 (repeatable: a run per point of the product; "
        "METHOD:KEY=... for one method's runs). Each point has its folder METHOD/KEY=V/seedN and the "
        "report label 'METHOD KEY=V'",
    )
    parser.add_argument("--runs-dir", default="runs", help="root of the run directories (default: runs)")
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="parallel runs (local default: os.cpu_count(); ray: max concurrent trials)",
    )
    parser.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="local process pool (default) or Ray Tune (needs the ray extra)",
    )
    parser.add_argument(
        "--ray-address", default=None, help="Ray cluster address (default: start a local Ray)"
    )
    parser.add_argument("--cpus-per-trial", type=float, default=1.0, help="Ray CPUs per run (default 1)")
    parser.add_argument("--gpus-per-trial", type=float, default=0.0, help="Ray GPUs per run (default 0)")
    parser.add_argument(
        "--max-failures", type=int, default=0, help="retries of a failing run, each resuming it"
    )
    parser.add_argument(
        "--recorded",
        metavar="DIR",
        default=None,
        help="records of finished runs (sarl records --out DIR, e.g. results/<experiment>): a run "
        "with a finished record there and no run directory here is not trained again",
    )
    parser.add_argument("--dry-run", action="store_true", help="print what each run would do and exit")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Run ``sarl sweep``; exit status 1 when a run did not finish."""
    methods, tasks, seeds = _split(args.methods), _split(args.tasks), parse_seeds(args.seeds)
    if args.dry_run:
        specs = plan_runs(
            methods,
            tasks,
            seeds,
            args.runs_dir,
            args.frames,
            args.sets,
            recorded=args.recorded,
            grid=args.grid,
        )
        outcomes = [RunOutcome(s, *_dry(s)) for s in specs]
        print(format_outcomes(outcomes))
        return 0
    if args.engine == "local" and args.ray_address:
        raise ValueError("--ray-address needs --engine ray")
    outcomes = run_sweep(
        methods,
        tasks,
        seeds,
        runs_dir=args.runs_dir,
        frames=args.frames,
        sets=args.sets,
        workers=args.workers,
        engine=args.engine,
        ray_address=args.ray_address,
        cpus_per_trial=args.cpus_per_trial,
        gpus_per_trial=args.gpus_per_trial,
        max_failures=args.max_failures,
        progress=not args.no_progress,
        recorded=args.recorded,
        grid=args.grid,
    )
    print(format_outcomes(outcomes))
    if any(o.state == "interrupted" for o in outcomes):
        from sarl.train import EXIT_INTERRUPTED

        print("sweep interrupted: run the same command again to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0 if all(o.ok for o in outcomes) else 1


def _dry(spec: RunSpec) -> tuple[str, str, int, int, float, str]:
    """What the sweep would do with ``spec`` (touching no file). A run another process trains now
    is ``busy``, at the frame of its train.csv (its status.json holds its last checkpoint's)."""
    run_dir = Path(spec.run_dir)
    if _lock_held(spec.lock_path):
        frame = max(_status(run_dir)[1], last_logged_frame(RunDir(run_dir).train_csv))
        return (
            "busy",
            "busy",
            frame,
            0,
            0.0,
            f"another process trains it now (it holds {spec.lock_path.name})",
        )
    action, msg = decide(spec)
    if action in ("skip", "recorded"):
        return action, "skipped", _done_frame(spec, action), 0, 0.0, msg
    return action, "planned", _status(run_dir)[1], 0, 0.0, msg
