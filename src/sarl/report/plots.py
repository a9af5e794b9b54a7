"""Figures of the report (PNG bytes out): learning curves, decay, rliable aggregates, performance
profiles, probability of improvement, per-video returns.

Figures are drawn on :class:`matplotlib.figure.Figure` with the Agg canvas directly (no pyplot),
so importing this module never changes the user's matplotlib backend.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sarl.report import stats
from sarl.report.aggregates import METRIC_NAMES, METRICS, Aggregate, Interval, Profile
from sarl.report.tables import Decay, Run, VideoTable, learning_curves, order_methods

#: One colour per method, stable across figures (paper methods first).
_PALETTE = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#9467bd",
    "#d62728",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)


def method_colors(methods: Sequence[str]) -> dict[str, str]:
    """Colour of each method: the paper's methods keep theirs in every figure (SAR red), others follow."""
    from sarl.objectives.base import method_order

    known = dict(zip(method_order(), _PALETTE, strict=False))
    others = [m for m in order_methods(methods) if m not in known]
    free = [c for c in _PALETTE if c not in known.values()]
    colors = {m: known[m] for m in methods if m in known}
    colors.update({m: free[i % len(free)] for i, m in enumerate(others)})
    return colors


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """Render ``fig`` to PNG bytes."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def learning_curves_png(
    runs: Sequence[Run],
    task: str,
    methods: Sequence[str],
    backgrounds: Sequence[str] = ("unseen", "train"),
    reps: int = stats.DEFAULT_REPS,
    seed: int = 0,
) -> bytes:
    """Eval return vs frames for ``task``: one panel per background set, one line per method.

    Line = mean over seeds; band = 95% percentile-bootstrap CI of that mean over seeds (a single
    seed draws no band).
    """
    colors = method_colors(methods)
    fig = Figure(figsize=(5.0 * len(backgrounds), 3.6))
    axes = fig.subplots(1, len(backgrounds), squeeze=False)[0]
    for ax, bg in zip(axes, backgrounds, strict=True):
        for method in order_methods(methods):
            frames, matrix, seeds = learning_curves(runs, task, method, bg)
            if not frames.size:
                continue
            mean, lo, hi = stats.bootstrap_mean_ci(matrix, reps=reps, seed=seed)
            # A single evaluation is a point: markers make it visible, whiskers its interval.
            marker = "o" if len(frames) == 1 else None
            ax.plot(
                frames, mean, color=colors[method], label=f"{method} (n={len(seeds)})", lw=1.6, marker=marker
            )
            if len(seeds) > 1 and len(frames) > 1:
                ax.fill_between(frames, lo, hi, color=colors[method], alpha=0.2, lw=0)
            elif len(seeds) > 1:
                ax.errorbar(
                    frames, mean, yerr=[mean - lo, hi - mean], color=colors[method], capsize=4, lw=1.2
                )
        ax.set_title(f"{task} — {bg} backgrounds")
        ax.set_xlabel("environment frames")
        ax.set_ylabel("eval return")
        ax.grid(alpha=0.3)
        if ax.has_data():
            ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return figure_png(fig)


def decay_png(
    decay: Mapping[tuple[str, str], Decay], tasks: Sequence[str], methods: Sequence[str], which: str = "best"
) -> bytes:
    """Grouped bars of rho per task (one bar per method), whiskers = paired bootstrap 95% CI."""
    methods = order_methods(methods)
    colors = method_colors(methods)
    fig = Figure(figsize=(max(5.0, 1.4 * len(tasks) * max(1, len(methods)) / 2.5), 3.8))
    ax = fig.subplots()
    width = 0.8 / max(1, len(methods))
    x = np.arange(len(tasks))
    for j, method in enumerate(methods):
        vals, lo_err, hi_err = [], [], []
        for t in tasks:
            d = decay.get((t, method))
            rho = d.rho if d is not None else math.nan
            vals.append(rho)
            ok = d is not None and math.isfinite(d.lo) and math.isfinite(d.hi)
            lo_err.append(max(0.0, rho - d.lo) if ok else 0.0)
            hi_err.append(max(0.0, d.hi - rho) if ok else 0.0)
        ax.bar(
            x + (j - (len(methods) - 1) / 2) * width,
            np.nan_to_num(vals, nan=0.0),
            width,
            yerr=[lo_err, hi_err],
            capsize=2,
            color=colors[method],
            label=method,
        )
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xticks(x, tasks, rotation=20, ha="right")
    ax.set_ylabel(f"decay rho ({which} score)")
    ax.set_title("Generalization decay rho = (train - unseen) / train  (lower is better)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return figure_png(fig)


def aggregates_png(panels: Mapping[str, Mapping[str, Aggregate]], title: str) -> bytes:
    """rliable aggregates with 95% CIs: one row of panels per key of ``panels``, one panel per metric.

    Args:
        panels: row label (e.g. ``"unseen, final"``) -> method -> :class:`Aggregate`.
        title: figure title.
    """
    methods = order_methods({m for a in panels.values() for m in a})
    colors = method_colors(methods)
    rows = max(1, len(panels))
    fig = Figure(figsize=(3.0 * len(METRICS), (0.35 * len(methods) + 1.2) * rows))
    axes = fig.subplots(rows, len(METRICS), squeeze=False)
    for r, (label, agg) in enumerate(panels.items()):
        for c, key in enumerate(METRICS):
            ax = axes[r, c]
            for i, m in enumerate(methods):
                a = agg.get(m)
                if a is None or not math.isfinite(a.metrics[key].point):
                    continue
                e = a.metrics[key]
                _interval_mark(ax, i, e, colors[m])
            ax.set_yticks(range(len(methods)), methods if c == 0 else [""] * len(methods))
            ax.set_title(f"{METRIC_NAMES[key]} — {label}", fontsize=9)
            ax.set_xlabel("normalised score" + (" (lower is better)" if key == "optimality_gap" else ""))
            ax.grid(axis="x", alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return figure_png(fig)


def profiles_png(profiles: Mapping[str, Mapping[str, Profile]], title: str) -> bytes:
    """Performance profiles (score distributions) with 95% CI bands; one panel per key of ``profiles``."""
    methods = order_methods({m for p in profiles.values() for m in p})
    colors = method_colors(methods)
    fig = Figure(figsize=(4.6 * max(1, len(profiles)), 3.6))
    axes = fig.subplots(1, max(1, len(profiles)), squeeze=False)[0]
    for ax, (label, by_method) in zip(axes, profiles.items(), strict=False):
        for m in methods:
            p = by_method.get(m)
            if p is None:
                continue
            ax.plot(p.taus, p.fraction, color=colors[m], lw=1.6, label=m)
            ax.fill_between(p.taus, p.lo, p.hi, color=colors[m], alpha=0.2, lw=0)
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("normalised score tau (return / 1000)")
        ax.set_ylabel("fraction of runs with score > tau")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        if ax.has_data():
            ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return figure_png(fig)


def _interval_mark(ax: Any, y: float, e: Interval, color: str) -> None:
    """An interval as a bar from ``e.lo`` to ``e.hi`` with its point as a black tick and dot; an
    interval of no width (every resample the same) keeps the tick, the dot and a coloured edge."""
    ax.barh(y, e.hi - e.lo, left=e.lo, height=0.6, color=color, alpha=0.5, edgecolor=color, lw=1.5)
    ax.plot([e.point, e.point], [y - 0.3, y + 0.3], color="black", lw=1.5, clip_on=False)
    ax.plot([e.point], [y], marker="o", ms=4, color="black", clip_on=False, zorder=3)


def improvement_png(poi: Mapping[str, Mapping[str, Interval]], method: str, title: str) -> bytes:
    """P(``method`` > baseline) with 95% CIs: one panel per key of ``poi``, one bar per baseline."""
    baselines = order_methods({b for p in poi.values() for b in p})
    colors = method_colors([method, *baselines])
    fig = Figure(figsize=(4.2 * max(1, len(poi)), 0.4 * len(baselines) + 1.4))
    axes = fig.subplots(1, max(1, len(poi)), squeeze=False)[0]
    for ax, (label, by_base) in zip(axes, poi.items(), strict=False):
        for i, b in enumerate(baselines):
            e = by_base.get(b)
            if e is None:
                continue
            _interval_mark(ax, i, e, colors[b])
        ax.axvline(0.5, color="grey", lw=0.8, ls="--")
        ax.set_xlim(-0.03, 1.03)
        ax.set_yticks(range(len(baselines)), [f"{method} > {b}" for b in baselines])
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("probability of improvement")
        ax.grid(axis="x", alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return figure_png(fig)


def videos_png(table: VideoTable, task: str, background: str = "unseen") -> bytes:
    """Mean return per background video (hardest at the top): one marker per method, a bar for the
    mean over methods (the sort key)."""
    colors = method_colors(table.methods)
    markers = "os^Dv<>Ph*"
    n_v = len(table.videos)
    fig = Figure(figsize=(6.4, 0.32 * n_v + 1.5))
    ax = fig.subplots()
    y = np.arange(n_v)
    ax.barh(y, [table.difficulty(v) for v in table.videos], 0.6, color="0.85", label="mean over methods")
    for j, m in enumerate(table.methods):
        pts = [(table.cells[(v, m)][0], i) for i, v in enumerate(table.videos) if (v, m) in table.cells]
        marker = markers[j % len(markers)]
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        ax.scatter(xs, ys, s=28, color=colors[m], marker=marker, zorder=3, label=m)
    ax.set_yticks(y, table.videos)
    ax.set_ylim(n_v - 0.5, -0.5)  # hardest first, at the top
    ax.set_xlabel("mean eval return")
    ax.set_title(f"{task} — per video, {background} backgrounds (hardest first)", fontsize=10)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return figure_png(fig)
