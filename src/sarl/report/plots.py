"""Figures of the report (PNG bytes out): learning curves, decay, rliable aggregates, performance
profiles, probability of improvement, per-video returns.

Figures are drawn on :class:`matplotlib.figure.Figure` with the Agg canvas directly (no pyplot),
so importing this module never changes the user's matplotlib backend.
"""

from __future__ import annotations

import io
import math
import textwrap
from collections.abc import Mapping, Sequence
from functools import partial
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sarl.config.methods import method_order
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
    known = dict(zip(method_order(), _PALETTE, strict=False))
    others = [m for m in order_methods(methods) if m not in known]
    free = [c for c in _PALETTE if c not in known.values()]
    colors = {m: known[m] for m in methods if m in known}
    colors.update({m: free[i % len(free)] for i, m in enumerate(others)})
    return colors


def fit_titles(fig: Figure) -> bool:
    """Wrap the figure's title and each panel's title onto more lines where it is wider than the
    figure (a panel's: than its panel, or the figure); returns whether any changed. Wider, a
    title would run past the figure's edge, or over the next panel's."""
    renderer = FigureCanvasAgg(fig).get_renderer()
    width = fig.bbox.width
    texts = [(t, 0.98 * width) for t in [getattr(fig, "_suptitle", None)] if t is not None and t.get_text()]
    for ax in fig.axes:  # (a colorbar's axes has no title)
        if ax.title.get_text():
            texts += [(ax.title, max(ax.get_window_extent(renderer).width * 1.15, 0.3 * width))]
    changed = False
    for text, room in texts:
        room = min(room, 0.98 * width)
        lines = text.get_text().splitlines()
        chars = max(len(line) for line in lines)
        while text.get_window_extent(renderer).width > room and chars > 10:
            chars = int(chars * 0.85)
            # (each line broken at spaces only, its own line breaks kept)
            wrap = partial(textwrap.fill, width=chars, break_long_words=False, break_on_hyphens=False)
            text.set_text("\n".join(map(wrap, lines)))
            changed = True
    return changed


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """Render ``fig`` to PNG bytes, its titles wrapped to fit it (:func:`fit_titles`)."""
    if fit_titles(fig):
        fig.tight_layout()
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def _frames_axis(ax: Any) -> None:
    """Frames on the x axis as ``10k 20k ...`` (``1.5M`` past a million), at most 6 ticks."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    def label(x: float, _pos: int) -> str:
        if x == 0:
            return "0"
        if abs(x) >= 1e6:
            return f"{x / 1e6:g}M"
        return f"{x / 1e3:g}k" if abs(x) >= 1e3 else f"{x:g}"

    ax.xaxis.set_major_locator(MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10], integer=True))
    ax.xaxis.set_major_formatter(FuncFormatter(label))


def _seeds(n: int) -> str:
    return f"{n} seed{'s' if n != 1 else ''}"


def learning_curves_png(
    runs: Sequence[Run],
    task: str,
    methods: Sequence[str],
    backgrounds: Sequence[str] = ("unseen", "train"),
    reps: int = stats.DEFAULT_REPS,
    seed: int = 0,
) -> bytes:
    """Eval return vs frames for ``task``: one panel per background set, one line per method.

    Line = mean over seeds; band = 95% percentile-bootstrap CI of that mean over seeds. A method
    with one seed draws no band, and its legend says "1 seed".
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
            band = ", 95% CI" if len(seeds) > 1 else ""
            ax.plot(
                frames, mean, color=colors[method], label=f"{method} ({_seeds(len(seeds))}{band})", lw=1.6,
                marker=marker,
            )  # fmt: skip
            if len(seeds) > 1 and len(frames) > 1:
                ax.fill_between(frames, lo, hi, color=colors[method], alpha=0.2, lw=0)
            elif len(seeds) > 1:
                ax.errorbar(
                    frames, mean, yerr=[mean - lo, hi - mean], color=colors[method], capsize=4, lw=1.2
                )
        ax.set_title(f"{task} — {bg} backgrounds")
        ax.set_xlabel("environment frames")
        _frames_axis(ax)
        ax.set_ylabel("eval return")
        ax.grid(alpha=0.3)
        if ax.has_data():
            ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return figure_png(fig)


def decay_png(
    decay: Mapping[tuple[str, str], Decay], tasks: Sequence[str], methods: Sequence[str], which: str = "best"
) -> bytes:
    """Grouped bars of rho per task (one bar per method), whiskers = paired bootstrap 95% CI; a
    (task, method) of one seed draws none, and the legend gives each method's seeds."""
    methods = order_methods(methods)
    colors = method_colors(methods)
    fig = Figure(figsize=(max(5.0, 1.4 * len(tasks) * max(1, len(methods)) / 2.5), 3.8))
    ax = fig.subplots()
    width = 0.8 / max(1, len(methods))
    x = np.arange(len(tasks))
    for j, method in enumerate(methods):
        vals, lo_err, hi_err, any_ci = [], [], [], False
        for t in tasks:
            d = decay.get((t, method))
            rho = d.rho if d is not None else math.nan
            vals.append(rho)
            if d is not None and len(d.seeds) > 1 and math.isfinite(d.lo) and math.isfinite(d.hi):
                any_ci = True
                lo_err.append(max(0.0, rho - d.lo))
                hi_err.append(max(0.0, d.hi - rho))
            else:
                lo_err.append(0.0)
                hi_err.append(0.0)
        ax.bar(
            x + (j - (len(methods) - 1) / 2) * width,
            np.nan_to_num(vals, nan=0.0),
            width,
            yerr=[lo_err, hi_err] if any_ci else None,
            capsize=2,
            color=colors[method],
            label=f"{method} ({_seed_range([decay[(t, method)] for t in tasks if (t, method) in decay])})",
        )
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xticks(x, tasks, rotation=20, ha="right")
    ax.set_ylabel(f"decay rho ({which} score)")
    multi = any(len(d.seeds) > 1 for d in decay.values())
    ax.set_title(
        "Generalization decay rho = (train - unseen) / train\n(lower is better"
        + ("; whiskers: 95% CI over seeds)" if multi else "; 1 seed: no CI)"),
        fontsize=10,
    )
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return figure_png(fig)


def _seed_range(decays: Sequence[Decay]) -> str:
    """``"3 seeds"``, or ``"1-3 seeds"`` where tasks differ."""
    ns = sorted({len(d.seeds) for d in decays}) or [0]
    return _seeds(ns[0]) if len(ns) == 1 else f"{ns[0]}-{ns[-1]} seeds"


def aggregates_png(panels: Mapping[str, Mapping[str, Aggregate]], title: str) -> bytes:
    """rliable aggregates with 95% CIs: one row of panels per key of ``panels``, one panel per
    metric. A method of one seed per task draws its point only (its label says "1 seed").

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
                _interval_mark(ax, i, e, colors[m], ci=len(a.matrix.seeds) > 1)
            labels = [_method_label(m, [p.get(m) for p in panels.values()]) for m in methods]
            ax.set_yticks(range(len(methods)), labels if c == 0 else [""] * len(methods))
            if any(len(x.matrix.seeds) == 1 for x in agg.values()):
                ax.margins(x=0.08)  # (a point alone at the axis's end stays inside it)
            ax.set_title(f"{METRIC_NAMES[key]} — {label}", fontsize=9)
            ax.set_xlabel("normalised score" + (" (lower is better)" if key == "optimality_gap" else ""))
            ax.grid(axis="x", alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return figure_png(fig)


def _method_label(method: str, aggs: Sequence[Aggregate | None]) -> str:
    """``method``, with "(1 seed)" where its matrices hold one seed per task."""
    ns = {len(a.matrix.seeds) for a in aggs if a is not None}
    return f"{method}\n(1 seed)" if ns == {1} else method


def profiles_png(
    profiles: Mapping[str, Mapping[str, Profile]], title: str, seeds: Mapping[str, int] | None = None
) -> bytes:
    """Performance profiles (score distributions) with 95% CI bands; one panel per key of
    ``profiles``. ``seeds``: each method's seeds per task; one draws no band ("1 seed")."""
    seeds = seeds or {}
    methods = order_methods({m for p in profiles.values() for m in p})
    colors = method_colors(methods)
    fig = Figure(figsize=(4.6 * max(1, len(profiles)), 3.6))
    axes = fig.subplots(1, max(1, len(profiles)), squeeze=False)[0]
    for ax, (label, by_method) in zip(axes, profiles.items(), strict=False):
        for m in methods:
            p = by_method.get(m)
            if p is None:
                continue
            one = seeds.get(m) == 1
            ax.plot(p.taus, p.fraction, color=colors[m], lw=1.6, label=f"{m} (1 seed)" if one else m)
            if not one:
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


def _interval_mark(ax: Any, y: float, e: Interval, color: str, ci: bool = True) -> None:
    """An interval as a bar from ``e.lo`` to ``e.hi`` with its point as a black tick and dot; an
    interval of no width (every resample the same) keeps the tick, the dot and a coloured edge.
    Without ``ci`` (one seed: no interval to draw) the point only, as a dot of its colour."""
    if not ci:
        ax.plot([e.point], [y], marker="o", ms=7, color=color, mec="black", clip_on=False, zorder=3)
        return
    ax.barh(y, e.hi - e.lo, left=e.lo, height=0.6, color=color, alpha=0.5, edgecolor=color, lw=1.5)
    ax.plot([e.point, e.point], [y - 0.3, y + 0.3], color="black", lw=1.5, clip_on=False)
    ax.plot([e.point], [y], marker="o", ms=4, color="black", clip_on=False, zorder=3)


def improvement_png(
    poi: Mapping[str, Mapping[str, Interval]], method: str, title: str, seeds: Mapping[str, int] | None = None
) -> bytes:
    """P(``method`` > baseline) with 95% CIs: one panel per key of ``poi``, one bar per baseline.
    ``seeds``: each method's seeds per task; a pair with a side of one seed draws its point only."""
    seeds = seeds or {}
    baselines = order_methods({b for p in poi.values() for b in p})
    colors = method_colors([method, *baselines])
    fig = Figure(figsize=(4.2 * max(1, len(poi)), 0.4 * len(baselines) + 1.4))
    axes = fig.subplots(1, max(1, len(poi)), squeeze=False)[0]
    for ax, (label, by_base) in zip(axes, poi.items(), strict=False):
        for i, b in enumerate(baselines):
            e = by_base.get(b)
            if e is None:
                continue
            _interval_mark(ax, i, e, colors[b], ci=1 not in (seeds.get(method), seeds.get(b)))
        ax.axvline(0.5, color="grey", lw=0.8, ls="--")
        ax.set_xlim(-0.03, 1.03)
        one = [1 in (seeds.get(method), seeds.get(b)) for b in baselines]
        ticks = [f"{method} > {b}" + ("\n(1 seed)" if o else "") for b, o in zip(baselines, one, strict=True)]
        ax.set_yticks(range(len(baselines)), ticks)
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
