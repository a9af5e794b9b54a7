"""Aggregates over tasks with rliable (Agarwal et al., 2021): the statistics the field reports.

Everything here is computed by ``rliable`` 1.2.0; sarl only builds its inputs and seeds it:

- :func:`score_matrix` turns runs into the ``(num_runs, num_tasks)`` matrix rliable wants, in
  normalised scores (DMC return / :data:`DMC_MAX_RETURN`), keeping the seeds every task has
  (rliable needs a rectangular matrix; see :func:`score_matrix`).
- :func:`interval_estimates`: IQM, median, mean and optimality gap with stratified-bootstrap
  percentile CIs (``rly.get_interval_estimates``, ``metrics.aggregate_*``).
- :func:`performance_profiles`: score distributions with CIs (``rly.create_performance_profile``).
- :func:`probability_of_improvement`: P(X > Y) averaged over tasks, with CIs
  (``metrics.probability_of_improvement`` through ``rly.get_interval_estimates``).

rliable's bootstraps draw from numpy's legacy global RNG (``np.random.choice``; the
``random_state`` argument is not used by its resampling), so each call here runs inside
:func:`seeded_global_rng`: the global RNG is seeded with ``seed`` and restored afterwards. Each
method (or pair) is bootstrapped in its own call with that seed, so its interval does not depend on
which other methods are in the report.
"""

from __future__ import annotations

import contextlib
from collections import defaultdict
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from rliable import library as rly
from rliable import metrics

from sarl.report import stats
from sarl.report.tables import Run, Which, group_runs, order_methods, order_tasks

#: DMC returns lie in [0, 1000] on every task (1 reward per step at most, 1,000 steps): rliable's
#: scores are returns divided by this, so the optimality gap's threshold gamma = 1 means "solved".
DMC_MAX_RETURN = 1000.0

#: The aggregate metrics, in table order.
METRICS: tuple[str, ...] = ("iqm", "median", "mean", "optimality_gap")

#: Headers of :data:`METRICS`.
METRIC_NAMES: dict[str, str] = {
    "iqm": "IQM",
    "median": "Median",
    "mean": "Mean",
    "optimality_gap": "Optimality gap",
}

#: Thresholds tau (normalised score) of the performance profiles.
PROFILE_TAUS: np.ndarray = np.linspace(0.0, 1.0, 101)

#: Threshold gamma of the optimality gap, in normalised score.
OPTIMALITY_GAMMA = 1.0


@contextlib.contextmanager
def seeded_global_rng(seed: int) -> Iterator[None]:
    """Seed numpy's legacy global RNG (``np.random.seed``) for the block, restore it afterwards."""
    state = np.random.get_state()  # noqa: NPY002 (rliable draws from the legacy global RNG)
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def _check(reps: int, level: float) -> None:
    if reps < 1:
        raise ValueError(f"bootstrap reps must be >= 1, got {reps}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"confidence level must be in (0, 1), got {level}")


def _check_matrix(name: str, scores: np.ndarray) -> np.ndarray:
    x = np.asarray(scores, dtype=np.float64)
    if x.ndim != 2 or 0 in x.shape:
        raise ValueError(f"{name}: scores must be a non-empty (num_runs, num_tasks) matrix, got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: scores must be finite (rliable takes no NaN)")
    return x


# --------------------------------------------------------------------------------------------
# Runs -> score matrices
# --------------------------------------------------------------------------------------------


@dataclass
class ScoreMatrix:
    """One method's runs x tasks matrix of normalised scores.

    Attributes:
        scores: ``(len(seeds), len(tasks))``; ``scores[i, j]`` = seed ``seeds[i]`` on ``tasks[j]``,
            its return divided by :data:`DMC_MAX_RETURN`.
        tasks: the columns.
        seeds: the rows (seeds every task has).
        dropped: ``"task seed s"`` for each run left out to make the matrix rectangular.
    """

    scores: np.ndarray
    tasks: list[str]
    seeds: list[int]
    dropped: list[str] = field(default_factory=list)


def common_tasks(runs: Sequence[Run], background: str | None = None) -> list[str]:
    """Non-driving tasks on which every method has a run evaluated (on ``background`` if given).

    Only methods with at least one such evaluated run count; paper task order.
    """
    by_method: dict[str, set[str]] = defaultdict(set)
    for r in runs:
        ok = background in r.evals if background is not None else bool(r.evals)
        if ok and r.task != "driving":
            by_method[r.method].add(r.task)
    if not by_method:
        return []
    return order_tasks(set.intersection(*by_method.values()))


def score_matrix(
    runs: Sequence[Run], method: str, background: str, which: Which, tasks: Sequence[str]
) -> ScoreMatrix | None:
    """``method``'s ``which`` scores on ``background`` over ``tasks`` as a rectangular matrix.

    rliable needs as many runs on every task. Rows are the seeds that every task has (their
    intersection), sorted; a run whose seed some task lacks is left out, and so is a second run of
    the same (task, method, seed) (the first by path counts). Both are listed in ``dropped``.

    Returns:
        The matrix, or ``None`` when ``tasks`` is empty, a task has no evaluated run of
        ``method``, or no seed is common to all tasks.
    """
    groups = group_runs(runs)
    per_task: dict[str, dict[int, float]] = {}
    dropped: list[str] = []
    for t in tasks:
        by_seed: dict[int, float] = {}
        for r in groups.get((t, method), []):
            if background not in r.evals:
                continue
            if r.seed in by_seed:
                dropped.append(f"{t} seed {r.seed} ({r.path}: a second run of that seed)")
                continue
            by_seed[r.seed] = r.evals[background].score(which)
        if not by_seed:
            return None
        per_task[t] = by_seed
    if not per_task:
        return None
    seeds = sorted(set.intersection(*(set(s) for s in per_task.values())))
    if not seeds:
        return None
    for t, by_seed in per_task.items():
        dropped += [f"{t} seed {s}" for s in sorted(set(by_seed) - set(seeds))]
    scores = np.array([[per_task[t][s] for t in tasks] for s in seeds]) / DMC_MAX_RETURN
    return ScoreMatrix(scores=scores, tasks=list(tasks), seeds=seeds, dropped=dropped)


def score_matrices(
    runs: Sequence[Run], background: str, which: Which, tasks: Sequence[str]
) -> dict[str, ScoreMatrix]:
    """method -> :func:`score_matrix` for every method that has one (paper method order)."""
    out: dict[str, ScoreMatrix] = {}
    for m in order_methods({r.method for r in runs}):
        sm = score_matrix(runs, m, background, which, tasks)
        if sm is not None:
            out[m] = sm
    return out


# --------------------------------------------------------------------------------------------
# rliable
# --------------------------------------------------------------------------------------------


@dataclass
class Interval:
    """A point estimate and its percentile-bootstrap interval."""

    point: float
    lo: float
    hi: float


def _aggregates(scores: np.ndarray) -> np.ndarray:
    """The :data:`METRICS` of a runs x tasks matrix, with rliable's estimators."""
    return np.array(
        [
            metrics.aggregate_iqm(scores),
            metrics.aggregate_median(scores),
            metrics.aggregate_mean(scores),
            metrics.aggregate_optimality_gap(scores, gamma=OPTIMALITY_GAMMA),
        ]
    )


def interval_estimates(
    matrices: Mapping[str, np.ndarray],
    reps: int = stats.DEFAULT_REPS,
    seed: int = 0,
    level: float = stats.DEFAULT_LEVEL,
) -> dict[str, dict[str, Interval]]:
    """method -> metric (:data:`METRICS`) -> point and stratified-bootstrap CI, by rliable.

    rliable's definitions on a ``(num_runs, num_tasks)`` matrix: IQM = 25% trimmed mean of all
    entries; median and mean = median and mean of the per-task means; optimality gap = gamma -
    mean of ``min(score, gamma)``, gamma = :data:`OPTIMALITY_GAMMA`. One bootstrap per method
    (``rly.get_interval_estimates``, percentile method, runs resampled within each task).
    """
    _check(reps, level)
    out: dict[str, dict[str, Interval]] = {}
    for method, m in matrices.items():
        x = _check_matrix(method, m)
        with seeded_global_rng(seed):
            point, ci = rly.get_interval_estimates(
                {method: x}, _aggregates, reps=reps, confidence_interval_size=level
            )
        p, c = point[method], ci[method]
        out[method] = {
            k: Interval(float(p[i]), float(c[0, i]), float(c[1, i])) for i, k in enumerate(METRICS)
        }
    return out


@dataclass
class Profile:
    """A performance profile: fraction of runs (all tasks) with normalised score above each tau."""

    taus: np.ndarray
    fraction: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def performance_profiles(
    matrices: Mapping[str, np.ndarray],
    taus: np.ndarray | Sequence[float] = PROFILE_TAUS,
    reps: int = stats.DEFAULT_REPS,
    seed: int = 0,
    level: float = stats.DEFAULT_LEVEL,
) -> dict[str, Profile]:
    """method -> score distribution ``P(score > tau)`` over runs and tasks, with CIs (rliable's
    ``create_performance_profile``, score distributions, stratified bootstrap per method)."""
    _check(reps, level)
    taus = np.asarray(taus, dtype=np.float64)
    out: dict[str, Profile] = {}
    for method, m in matrices.items():
        x = _check_matrix(method, m)
        with seeded_global_rng(seed):
            prof, ci = rly.create_performance_profile(
                {method: x}, taus, reps=reps, confidence_interval_size=level
            )
        out[method] = Profile(taus, np.asarray(prof[method], float), ci[method][0], ci[method][1])
    return out


def probability_of_improvement(
    x: np.ndarray,
    others: Mapping[str, np.ndarray],
    reps: int = stats.DEFAULT_REPS,
    seed: int = 0,
    level: float = stats.DEFAULT_LEVEL,
) -> dict[str, Interval]:
    """other -> P(X > other), rliable's probability of improvement, with its bootstrap CI.

    ``P(X > Y)`` = per task the Mann-Whitney U statistic / (runs_x * runs_y) (the chance a run of X
    beats a run of Y, ties counting half), averaged over tasks. ``x`` and each ``others`` value
    are ``(num_runs, num_tasks)`` with the same tasks (run counts may differ); the CI resamples
    the runs of each independently within each task (``StratifiedIndependentBootstrap``).
    """
    _check(reps, level)
    xm = _check_matrix("x", x)
    out: dict[str, Interval] = {}
    for name, y in others.items():
        ym = _check_matrix(name, y)
        if ym.shape[1] != xm.shape[1]:
            raise ValueError(f"{name}: {ym.shape[1]} tasks, x has {xm.shape[1]}: they must share the tasks")
        with seeded_global_rng(seed):
            point, ci = rly.get_interval_estimates(
                {name: (xm, ym)},
                metrics.probability_of_improvement,
                reps=reps,
                confidence_interval_size=level,
            )
        lo, hi = np.ravel(ci[name])
        out[name] = Interval(float(point[name]), float(lo), float(hi))
    return out


# --------------------------------------------------------------------------------------------
# Report-level tables
# --------------------------------------------------------------------------------------------


@dataclass
class Aggregate:
    """One method's aggregates over tasks (normalised scores) and the matrix they came from."""

    metrics: dict[str, Interval]
    matrix: ScoreMatrix

    @property
    def runs(self) -> int:
        """Runs in the matrix (seeds x tasks)."""
        return int(self.matrix.scores.size)


def aggregate_table(
    runs: Sequence[Run],
    background: str,
    which: Which = "final",
    tasks: Sequence[str] | None = None,
    reps: int = stats.DEFAULT_REPS,
    seed: int = 0,
) -> dict[str, Aggregate]:
    """method -> rliable aggregates of its ``which`` scores on ``background`` over ``tasks``.

    ``tasks`` defaults to :func:`common_tasks` on ``background`` (driving excluded).
    """
    if tasks is None:
        tasks = common_tasks(runs, background)
    mats = score_matrices(runs, background, which, tasks)
    est = interval_estimates({m: sm.scores for m, sm in mats.items()}, reps=reps, seed=seed)
    return {m: Aggregate(est[m], mats[m]) for m in mats}


def improvement_table(
    runs: Sequence[Run],
    background: str,
    which: Which,
    method: str,
    reps: int = stats.DEFAULT_REPS,
    seed: int = 0,
) -> dict[str, tuple[Interval, list[str]]]:
    """baseline -> (P(``method`` > baseline), the tasks it is averaged over), on ``background``.

    Per baseline, the tasks are the non-driving ones both have evaluated runs on; each side's
    matrix keeps its own common seeds (:func:`score_matrix`). Baselines sharing no task with
    ``method`` are left out.
    """
    out: dict[str, tuple[Interval, list[str]]] = {}
    for other in order_methods({r.method for r in runs} - {method}):
        pair = [r for r in runs if r.method in (method, other)]
        tasks = common_tasks(pair, background)
        if not tasks:
            continue
        x = score_matrix(runs, method, background, which, tasks)
        y = score_matrix(runs, other, background, which, tasks)
        if x is None or y is None:
            continue
        poi = probability_of_improvement(x.scores, {other: y.scores}, reps=reps, seed=seed)
        out[other] = (poi[other], list(tasks))
    return out
