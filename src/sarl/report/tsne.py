"""``sarl tsne``'s figure and its numbers as a report, drawn from what the analysis measured
(:mod:`sarl.analysis`): the t-SNE panels side by side (:func:`tsne_png`: points coloured by the
reward of the state's step, grey segments linking the renderings of one state: short segments =
background-invariant latents) and the invariance score and probe of each encoder as a markdown
table (:func:`numbers_markdown`, from the records as ``<out>.json`` holds them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


def link_segments(points: np.ndarray, state_ids: np.ndarray) -> np.ndarray:
    """Segments linking the renderings of each state: ``(M, 2, 2)`` (from, to) x (x, y).

    For a state rendered k times, its first rendering (in row order) is linked to each of the
    other k - 1, so ``M = sum_states (k - 1)``.
    """
    p = np.asarray(points, dtype=np.float64)
    ids = np.asarray(state_ids)
    segs = []
    for s in np.unique(ids):
        rows = np.flatnonzero(ids == s)
        for r in rows[1:]:
            segs.append((p[rows[0]], p[r]))
    return np.array(segs, dtype=np.float64).reshape(-1, 2, 2)


@dataclass
class Panel:
    """One run's panel: ``points (N, 2)``, ``rewards (N,)``, ``state_ids (N,)`` and a title."""

    title: str
    points: np.ndarray
    rewards: np.ndarray
    state_ids: np.ndarray


def tsne_png(panels: Sequence[Panel], suptitle: str = "") -> bytes:
    """Side-by-side scatter panels (viridis by reward: purple low, yellow high) with link segments."""
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    from sarl.report.plots import figure_png

    fig = Figure(figsize=(5.2 * len(panels), 4.8))
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, p in zip(axes, panels, strict=True):
        segs = link_segments(p.points, p.state_ids)
        if len(segs):
            ax.add_collection(LineCollection(list(segs), colors="0.35", linewidths=0.5, alpha=0.45, zorder=1))
        sc = ax.scatter(
            p.points[:, 0], p.points[:, 1], c=p.rewards, cmap="viridis", s=9, zorder=2, edgecolors="none"
        )
        fig.colorbar(sc, ax=ax, fraction=0.046, pad=0.02, label="reward")
        ax.set_title(p.title, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    return figure_png(fig)


def _number(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3f}"


def numbers_markdown(results: list[dict[str, Any]], controls: list[dict[str, Any]]) -> str:
    """The numbers of one call as a markdown report (``<out>.md``): what was measured, then one
    table row per encoder and input, the runs' own on the unseen views first, then the
    controls'. Its ``## Encoders`` table is what ``sarl page`` copies into a page."""
    first = results[0]
    overrides = ", ".join(first.get("env_overrides", [])) or "none (each run's own environment)"
    lines = [
        "# Invariance score and linear probe",
        "",
        f"{first['num_states']} states, from {first['episodes']} episodes of the policy of "
        f"{first['states_from']}, each rendered over {first['num_backgrounds']} unseen "
        f"backgrounds ({', '.join(map(str, first['videos']))}). Environment changes: {overrides}. "
        "Invariance: mean distance between one state's renderings over mean distance between "
        "different states' (0 = background-invariant; — with one rendering per state). Probe: "
        "cross-validated R^2 of the task's state from the latent, the mean over the state's "
        "dimensions (the task's observation, in its order) and each one (docs/analysis.md).",
        "",
        "## Encoders",
        "",
        "| encoder | run | input | invariance | probe R^2 | per state dimension |",
        "|---|---|---|---:|---:|---|",
    ]
    rows = [(f"{r['method']} seed {r['seed']}", r["run_dir"], "unseen", r) for r in results]
    rows += [(c["encoder"], c["run_dir"] or "—", c["input"], c) for c in controls]
    for encoder, run_dir, view, r in rows:
        inv, r2 = _number(r["invariance_score"]), _number(r["probe_r2"])
        dims = " ".join(f"{v:.2f}" for v in r.get("probe_r2_dims", []))
        lines.append(f"| {encoder} | {run_dir} | {view} | {inv} | {r2} | {dims} |")
    return "\n".join(lines) + "\n"
