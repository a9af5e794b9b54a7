"""Read run directories (docs/run_directory.md) and compute the paper's tables from them.

A run is a directory holding ``config.json`` and ``eval.csv``. Its evaluation at frame F on a
background set (``train`` or ``unseen``) scores the mean ``return`` over that evaluation's
episodes. Per run and background set:

- best score = max over evaluations of that mean; final score = the one at the last frame.

Per (task, method), over seeds: mean and sample std (ddof=1) of those per-seed scores.
Generalization decay ``rho`` is computed on the seed MEANS (ratio of means, see :func:`decay_table`).
The formulas are collected in ``docs/analysis.md``.
"""

from __future__ import annotations

import csv
import math
import os
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from sarl import rundir
from sarl.config import PAPER_TASKS
from sarl.config.methods import method_order
from sarl.report import stats

#: The background sets of eval.csv.
BACKGROUNDS: tuple[str, ...] = ("unseen", "train", "clean")

#: eval.csv columns of driving runs (paper Table 4), in the table's order.
DRIVING_COLUMNS: tuple[str, ...] = (
    "distance",
    "reached_horizon",
    "mean_abs_steer",
    "mean_brake",
    "crash_intensity",
)

#: The name of a run's optional invariance file (written by ``sarl tsne``).
INVARIANCE_FILE = rundir.INVARIANCE

Which = Literal["best", "final"]


# --------------------------------------------------------------------------------------------
# Reading runs
# --------------------------------------------------------------------------------------------


@dataclass
class EvalCurve:
    """One run's evaluations on one background set.

    Attributes:
        frames: ``(n,)`` int, increasing evaluation frames.
        scores: ``(n,)`` float, mean ``return`` over the episodes of each evaluation.
        episodes: ``(n,)`` int, episodes in each evaluation.
        metrics: column -> ``(n,)`` per-evaluation episode means of other numeric columns
            (``length`` and, for driving runs, :data:`DRIVING_COLUMNS`).
        videos: per evaluation, ``(video, return)`` of each of its episodes that names the
            background video (or driving scenery) it showed; ``None`` when eval.csv has no
            ``video`` column (files written before it existed).
    """

    frames: np.ndarray
    scores: np.ndarray
    episodes: np.ndarray
    metrics: dict[str, np.ndarray] = field(default_factory=dict)
    videos: list[list[tuple[str, float]]] | None = None

    @property
    def best_index(self) -> int:
        """Index of the best evaluation (the first one on ties)."""
        return int(np.argmax(self.scores))

    @property
    def best(self) -> float:
        """Best score: max over evaluations of the mean return."""
        return float(self.scores[self.best_index])

    @property
    def final(self) -> float:
        """Final score: the mean return of the last evaluation."""
        return float(self.scores[-1])

    def score(self, which: Which) -> float:
        """``best`` or ``final`` score."""
        if which == "best":
            return self.best
        if which == "final":
            return self.final
        raise ValueError(f"score must be 'best' or 'final', got {which!r}")


@dataclass
class Run:
    """What the report needs from one run directory."""

    path: Path
    task: str
    method: str
    seed: int
    state: str
    """``status.json`` state (``running``/``finished``/``failed``), ``unknown`` without one."""
    frame: int
    """Frame reached (status.json, else the last evaluation frame)."""
    frames_budget: int
    config: dict[str, Any]
    evals: dict[str, EvalCurve]
    """background set -> evaluations (only the sets present in eval.csv)."""
    is_driving: bool
    invariance: dict[str, Any] | None = None
    """Contents of ``RUN_DIR/invariance.json`` when ``sarl tsne`` wrote one."""
    wall_time: float | None = None
    """Seconds of training the records hold (:func:`read_wall_time`); ``None`` without train.csv."""
    meta: dict[str, Any] = field(default_factory=dict)
    """``meta.json`` (revision, device, threads, platform, resumes); empty without one."""

    @property
    def key(self) -> tuple[str, str]:
        """``(task, method)``."""
        return self.task, self.method


def _optional_json(path: Path) -> Any:
    """The JSON in ``path``, or None when it is absent or unreadable (the run's optional files)."""
    try:
        return rundir.read_json(path)
    except (OSError, ValueError):
        return None


def _to_float(v: str | None) -> float:
    if v is None or v == "":
        return float("nan")
    try:
        return float(v)
    except ValueError:
        low = v.strip().lower()
        if low in ("true", "false"):
            return 1.0 if low == "true" else 0.0
        return float("nan")


def read_wall_time(path: Path) -> float | None:
    """Seconds of training recorded in ``train.csv``, summed over the run's processes.

    ``wall_time`` goes on across resumes (the checkpoint keeps it) and the last row holds the
    total. In older records (some of those under results/) it counted from the start of the
    process that wrote the row and started again from 0 after a resume; for those the total is the
    sum of the last ``wall_time`` of each stretch where it keeps growing (a stretch whose first row
    is above the previous stretch's last is then missed). The time a killed process spent after its last
    checkpoint is not in the records and not counted. ``None`` when the file or the
    column is missing or holds no number.
    """
    try:
        with open(path, newline="", encoding="utf-8") as f:
            values = [_to_float(row.get("wall_time")) for row in csv.DictReader(f)]
    except OSError:
        return None
    values = [v for v in values if math.isfinite(v)]
    if not values:
        return None
    total, prev = 0.0, values[0]
    for v in values[1:]:
        if v < prev:  # a new process
            total += prev
        prev = v
    return total + prev


def _wall_time(run: Path) -> float | None:
    """The larger of summary.json's ``wall_time`` (which includes the final evaluation) and
    train.csv's (:func:`read_wall_time`; current while a resumed run goes on)."""
    times = [read_wall_time(run / rundir.TRAIN_CSV)]
    try:
        times.append(float(_optional_json(run / rundir.SUMMARY)["wall_time"]))
    except (KeyError, TypeError, ValueError):
        pass
    finite = [t for t in times if t is not None and math.isfinite(t)]
    return max(finite) if finite else None


def read_eval_csv(path: Path) -> dict[str, EvalCurve]:
    """Parse ``eval.csv`` (one row per evaluation episode) into per-background :class:`EvalCurve`.

    Rows missing ``frame``, ``background`` or ``return`` (e.g. a line cut by a crash) are skipped.
    With a ``video`` column, each episode's video is kept (:attr:`EvalCurve.videos`).
    """
    rows: dict[str, dict[int, list[dict[str, str]]]] = defaultdict(lambda: defaultdict(list))
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        fields = reader.fieldnames or []
        missing = {"frame", "background", "return"} - set(fields)
        if fields and missing:
            raise ValueError(f"{path}: eval.csv lacks column(s) {sorted(missing)} (has {fields})")
        for row in reader:
            frame, bg, ret = row.get("frame"), row.get("background"), row.get("return")
            if not frame or not bg or ret is None or not math.isfinite(_to_float(ret)):
                continue
            try:
                rows[bg][int(float(frame))].append(row)
            except ValueError:
                continue
    extra = [c for c in ("length", *DRIVING_COLUMNS) if c in fields]
    curves: dict[str, EvalCurve] = {}
    for bg, by_frame in rows.items():
        frames = np.array(sorted(by_frame), dtype=np.int64)
        scores = np.array([np.mean([_to_float(r["return"]) for r in by_frame[f]]) for f in frames])
        episodes = np.array([len(by_frame[f]) for f in frames], dtype=np.int64)
        metrics = {
            c: np.array([np.nanmean([_to_float(r.get(c)) for r in by_frame[f]]) for f in frames])
            for c in extra
        }
        videos = None
        if "video" in fields:
            videos = [
                [(r["video"], _to_float(r["return"])) for r in by_frame[f] if r.get("video")] for f in frames
            ]
        curves[bg] = EvalCurve(
            frames=frames, scores=scores, episodes=episodes, metrics=metrics, videos=videos
        )
    return curves


def load_run(path: str | os.PathLike) -> Run:
    """Read one run directory. Raises ``ValueError`` on a malformed config.json or eval.csv."""
    path = Path(path)
    try:
        config = rundir.read_json(path / rundir.CONFIG)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: cannot read {rundir.CONFIG}: {e}") from e
    env = config.get("env") or {}
    if "method" not in config or "task" not in env:
        raise ValueError(f"{path}: config.json lacks 'method' or 'env.task'")
    evals = read_eval_csv(path / rundir.EVAL_CSV)
    state, frame = "unknown", -1
    if (path / rundir.STATUS).exists():
        status = rundir.RunDir(path).read_status()
        state, frame = (status.state, status.frame) if status is not None else ("unreadable", -1)
    if frame < 0:
        frame = max((int(c.frames[-1]) for c in evals.values()), default=0)
    invariance = rundir.RunDir(path).read_invariance()
    meta = _optional_json(path / rundir.META)
    is_driving = env.get("task") == "driving" and any(
        all(c in curve.metrics for c in DRIVING_COLUMNS) for curve in evals.values()
    )
    return Run(
        path=path,
        task=str(env["task"]),
        method=str(config.get("label") or config["method"]),
        seed=int(config.get("seed", 0)),
        state=state,
        frame=frame,
        frames_budget=int(config.get("frames", 0)),
        config=config,
        evals=evals,
        is_driving=is_driving,
        invariance=invariance,
        wall_time=_wall_time(path),
        meta=meta if isinstance(meta, dict) else {},
    )


def why_no_evals(run: Path) -> str:
    """Why the run directory ``run`` has no eval.csv, from its config.json and status.json."""
    try:
        episodes = rundir.read_json(run / rundir.CONFIG).get("eval_episodes")
    except (OSError, ValueError, AttributeError):
        episodes = None
    if episodes == 0:
        return (
            "no eval.csv: trained with eval_episodes=0, so no evaluation ran (sarl eval RUN_DIR "
            "scores its agent)"
        )
    status = rundir.RunDir(run).read_status()
    if status is None:
        return "no eval.csv and no status.json"
    if status.state == "finished":
        return f"no eval.csv, though it finished at frame {status.frame} with eval_episodes={episodes}"
    return f"no eval.csv: no evaluation yet ({status.state} at frame {status.frame})"


def load_runs(root: str | os.PathLike) -> tuple[list[Run], list[str]]:
    """Load every run under ``root`` (a folder of runs, or one run directory). Returns ``(runs,
    warnings)``; each run left out is a warning ``skipped PATH: why`` (no eval.csv, unreadable).

    Raises:
        FileNotFoundError: ``root`` is missing or holds no run directory with an eval.csv (the
            message says why each run it holds has none).
    """
    without: list[Path] = []
    dirs = rundir.find_runs(root, without_evals=without)
    reasons = [f"{d}: {why_no_evals(d)}" for d in without]
    if not dirs:
        if reasons:
            raise FileNotFoundError(f"nothing to report under {str(root)!r}: " + "; ".join(reasons))
        raise FileNotFoundError(
            f"no run directories under {str(root)!r} (a run directory holds config.json and eval.csv; "
            "see docs/run_directory.md)"
        )
    runs: list[Run] = []
    warnings: list[str] = [f"skipped {r}" for r in reasons]
    for d in dirs:
        try:
            runs.append(load_run(d))
        except (ValueError, OSError) as e:
            warnings.append(f"skipped {d}: {e}")
    seen: dict[tuple[str, str, int], Path] = {}
    for r in runs:
        k = (r.task, r.method, r.seed)
        if k in seen:
            warnings.append(f"{r.path} and {seen[k]} are both {r.task}/{r.method} seed {r.seed}; both count")
        seen.setdefault(k, r.path)
    draft = [r for r in runs if (r.config.get("env") or {}).get("render_quality") == "draft"]
    if draft:
        warnings.append(
            f"{len(draft)} of {len(runs)} runs rendered with env.render_quality='draft' (no shadows or "
            f"reflections, e.g. {draft[0].path}): their scores compare with no published number"
        )
    return runs, warnings


# --------------------------------------------------------------------------------------------
# Ordering
# --------------------------------------------------------------------------------------------


def order_tasks(tasks: Iterable[str]) -> list[str]:
    """Paper task order (:data:`sarl.config.PAPER_TASKS`), then the rest alphabetically."""
    tasks = set(tasks)
    return [t for t in PAPER_TASKS if t in tasks] + sorted(tasks - set(PAPER_TASKS))


def order_methods(methods: Iterable[str]) -> list[str]:
    """The paper's method order (:func:`sarl.config.methods.method_order`), then the rest (names
    no declared method has) alphabetically."""
    methods, order = set(methods), method_order()
    return [m for m in order if m in methods] + sorted(methods - set(order))


def group_runs(runs: Sequence[Run]) -> dict[tuple[str, str], list[Run]]:
    """``(task, method)`` -> runs sorted by seed."""
    groups: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for r in runs:
        groups[r.key].append(r)
    return {k: sorted(v, key=lambda r: (r.seed, str(r.path))) for k, v in groups.items()}


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


@dataclass
class Cell:
    """Per-seed values of one table cell and their mean and sample std (ddof=1)."""

    values: np.ndarray
    seeds: list[int]

    @property
    def n(self) -> int:
        """Number of seeds."""
        return int(self.values.size)

    @property
    def mean(self) -> float:
        """Mean over seeds."""
        return stats.mean_std(self.values)[0]

    @property
    def std(self) -> float:
        """Sample std over seeds (ddof=1; NaN for one seed)."""
        return stats.mean_std(self.values)[1]


def score_table(runs: Sequence[Run], background: str, which: Which = "best") -> dict[tuple[str, str], Cell]:
    """``(task, method)`` -> per-seed ``which`` score on ``background`` (Table 1 with ``best``).

    Runs without an evaluation on ``background`` are left out of the cell.
    """
    table: dict[tuple[str, str], Cell] = {}
    for key, group in group_runs(runs).items():
        vals = [(r.seed, r.evals[background].score(which)) for r in group if background in r.evals]
        if vals:
            table[key] = Cell(values=np.array([v for _, v in vals]), seeds=[s for s, _ in vals])
    return table


@dataclass
class Decay:
    """Generalization decay of one (task, method).

    Attributes:
        rho: ``(mean_train - mean_unseen) / mean_train`` over the paired seeds (NaN if mean_train <= 0).
        lo, hi: paired percentile-bootstrap CI of ``rho`` over seeds.
        train, unseen: the per-seed scores it was computed from (paired by index).
        seeds: the seeds.
    """

    rho: float
    lo: float
    hi: float
    train: np.ndarray
    unseen: np.ndarray
    seeds: list[int]


def decay_table(
    runs: Sequence[Run], which: Which = "best", reps: int = stats.DEFAULT_REPS, seed: int = 0
) -> dict[tuple[str, str], Decay]:
    """``(task, method)`` -> generalization decay ``rho`` on the ``which`` score.

    Definition: with ``T_i``, ``U_i`` the ``which`` scores of seed i on the train and unseen
    backgrounds, ``rho = (mean_i T_i - mean_i U_i) / mean_i T_i`` (ratio of the seed means, which
    stays defined when one seed scores ~0 on the train backgrounds). Only runs evaluated on both
    sets count.
    """
    table: dict[tuple[str, str], Decay] = {}
    for key, group in group_runs(runs).items():
        paired = [r for r in group if "train" in r.evals and "unseen" in r.evals]
        if not paired:
            continue
        t = np.array([r.evals["train"].score(which) for r in paired])
        u = np.array([r.evals["unseen"].score(which) for r in paired])
        rho, lo, hi = stats.decay_bootstrap_ci(t, u, reps=reps, seed=seed)
        table[key] = Decay(rho=rho, lo=lo, hi=hi, train=t, unseen=u, seeds=[r.seed for r in paired])
    return table


def learning_curves(
    runs: Sequence[Run], task: str, method: str, background: str
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Per-seed eval curves of ``(task, method)`` on ``background`` on a common frame grid.

    Returns:
        ``(frames, matrix, seeds)``: ``frames`` ``(n_frames,)`` the union of evaluation frames,
        ``matrix`` ``(n_seeds, n_frames)`` mean eval return, NaN where a seed has no evaluation.
    """
    group = [r for r in group_runs(runs).get((task, method), []) if background in r.evals]
    if not group:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 0)), []
    frames = np.unique(np.concatenate([r.evals[background].frames for r in group]))
    matrix = np.full((len(group), frames.size), np.nan)
    for i, r in enumerate(group):
        c = r.evals[background]
        matrix[i, np.searchsorted(frames, c.frames)] = c.scores
    return frames, matrix, [r.seed for r in group]


@dataclass
class VideoTable:
    """Mean eval return per background video and method, for one task.

    Attributes:
        videos: the video names, hardest first (lowest mean over methods of their per-video
            means; ties by name).
        methods: the methods with at least one episode (paper order).
        cells: ``(video, method)`` -> ``(mean return, episodes)``; absent where that method never
            showed that video.
        runs: method -> runs that contributed.
    """

    videos: list[str]
    methods: list[str]
    cells: dict[tuple[str, str], tuple[float, int]]
    runs: dict[str, int]

    def difficulty(self, video: str) -> float:
        """Mean over methods of their mean return on ``video`` (the sort key, lower = harder)."""
        vals = [self.cells[(video, m)][0] for m in self.methods if (video, m) in self.cells]
        return float(np.mean(vals))


def video_table(runs: Sequence[Run], background: str = "unseen", last: int = 1) -> dict[str, VideoTable]:
    """task -> :class:`VideoTable` of the episodes on ``background`` in each run's ``last`` evaluations.

    A cell is the mean return over ALL those episodes that showed the video (every seed of the
    method pooled, one episode = one sample); the episode count comes with it. Runs whose eval.csv
    has no ``video`` column are skipped, as are episodes with an empty video name.

    Raises:
        ValueError: ``last < 1``.
    """
    if last < 1:
        raise ValueError(f"last must be >= 1 evaluation, got {last}")
    pooled: dict[str, dict[tuple[str, str], list[float]]] = defaultdict(lambda: defaultdict(list))
    counted: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for r in runs:
        curve = r.evals.get(background)
        if curve is None or curve.videos is None:
            continue
        episodes = [ep for per_eval in curve.videos[-last:] for ep in per_eval]
        for video, ret in episodes:
            pooled[r.task][(video, r.method)].append(ret)
        if episodes:
            counted[r.task][r.method] += 1
    out: dict[str, VideoTable] = {}
    for task in order_tasks(pooled):
        cells = {k: (float(np.mean(v)), len(v)) for k, v in pooled[task].items()}
        methods = order_methods({m for _, m in cells})
        table = VideoTable([], methods, cells, dict(counted[task]))
        table.videos = sorted({v for v, _ in cells}, key=lambda v: (table.difficulty(v), v))
        out[task] = table
    return out


#: Driving table columns: (key, header, scale for display, unit suffix).
DRIVING_TABLE: tuple[tuple[str, str, float, str], ...] = (
    ("return", "Reward", 1.0, ""),
    ("distance", "Distance (m)", 1.0, ""),
    ("reached_horizon", "Reached horizon", 100.0, "%"),
    ("mean_abs_steer", "Avg abs(steer)", 100.0, "%"),
    ("mean_brake", "Avg brake", 100.0, "%"),
    ("crash_intensity", "Crash intensity", 1.0, ""),
)


def driving_table(runs: Sequence[Run], background: str) -> dict[str, dict[str, Cell]]:
    """method -> metric -> per-seed values at each seed's BEST evaluation on ``background``.

    Per seed: the evaluation with the highest mean return (Table 1's best score) is chosen; the
    reported reward is that mean return and every other metric is its episode mean at that same
    evaluation (distance in m, share of episodes reaching the horizon, mean |steer|, mean brake,
    crash intensity). Only driving runs count (config ``env.task == "driving"`` and eval.csv has
    the :data:`DRIVING_COLUMNS`).
    """
    by_method: dict[str, list[Run]] = defaultdict(list)
    for r in runs:
        if r.is_driving and background in r.evals:
            by_method[r.method].append(r)
    out: dict[str, dict[str, Cell]] = {}
    for method in order_methods(by_method):
        group = sorted(by_method[method], key=lambda r: (r.seed, str(r.path)))
        per: dict[str, list[float]] = defaultdict(list)
        for r in group:
            c = r.evals[background]
            i = c.best_index
            per["return"].append(float(c.scores[i]))
            for col in DRIVING_COLUMNS:
                per[col].append(float(c.metrics[col][i]))
        seeds = [r.seed for r in group]
        out[method] = {k: Cell(values=np.array(v), seeds=seeds) for k, v in per.items()}
    return out


def format_pm(mean: float, std: float, digits: int = 1, scale: float = 1.0, suffix: str = "") -> str:
    """``"mean ± std"`` (``"mean ± –"`` when std is undefined, ``"–"`` when mean is)."""
    if not math.isfinite(mean):
        return "–"
    m = f"{mean * scale:.{digits}f}{suffix}"
    if not math.isfinite(std):
        return f"{m} ± –"
    return f"{m} ± {std * scale:.{digits}f}{suffix}"
