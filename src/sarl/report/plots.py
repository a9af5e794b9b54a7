"""Figures of the report: learning curves, decay bars, aggregate IQM. PNG bytes out.

Figures are drawn on :class:`matplotlib.figure.Figure` with the Agg canvas directly (no pyplot),
so importing this module never changes the user's matplotlib backend.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sarl.report import stats
from sarl.report.tables import METHOD_ORDER, Aggregate, Decay, Run, learning_curves, order_methods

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
    known = {m: _PALETTE[i] for i, m in enumerate(METHOD_ORDER)}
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
            ax.plot(frames, mean, color=colors[method], label=f"{method} (n={len(seeds)})", lw=1.6)
            if len(seeds) > 1:
                ax.fill_between(frames, lo, hi, color=colors[method], alpha=0.2, lw=0)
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


def aggregate_png(aggs: Mapping[str, Mapping[str, Aggregate]], title: str) -> bytes:
    """IQM with stratified-bootstrap 95% CIs per method; one panel per key of ``aggs``.

    Args:
        aggs: panel label (e.g. ``"unseen, final"``) -> method -> :class:`Aggregate`.
        title: figure title.
    """
    methods = order_methods({m for a in aggs.values() for m in a})
    colors = method_colors(methods)
    fig = Figure(figsize=(3.2 * max(1, len(aggs)), 0.45 * len(methods) + 1.6))
    axes = fig.subplots(1, max(1, len(aggs)), squeeze=False)[0]
    for ax, (label, agg) in zip(axes, aggs.items(), strict=False):
        for i, m in enumerate(methods):
            a = agg.get(m)
            if a is None or not math.isfinite(a.iqm):
                continue
            ax.barh(i, a.iqm_hi - a.iqm_lo, left=a.iqm_lo, height=0.6, color=colors[m], alpha=0.5)
            ax.plot([a.iqm, a.iqm], [i - 0.3, i + 0.3], color="black", lw=1.5)
        ax.set_yticks(range(len(methods)), methods)
        ax.set_title(f"IQM — {label}", fontsize=10)
        ax.set_xlabel("return")
        ax.grid(axis="x", alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return figure_png(fig)
