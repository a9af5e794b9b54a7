"""The report's sections of rliable's interval estimates (:mod:`sarl.report.aggregates`):
aggregate scores, performance profiles, probability of improvement. Definitions:
``docs/analysis.md``.
"""

from __future__ import annotations

import numpy as np

from sarl.config.methods import headline_method
from sarl.report import plots
from sarl.report.aggregates import (
    DMC_MAX_RETURN,
    METRIC_NAMES,
    METRICS,
    OPTIMALITY_GAMMA,
    Aggregate,
    Interval,
    Profile,
    aggregate_table,
    common_tasks,
    improvement_table,
    performance_profiles,
    score_matrices,
)
from sarl.report.html import Block, Heading, Image, Paragraph, Table
from sarl.report.sections import Context, dropped_note, fmt_ci
from sarl.report.tables import BACKGROUNDS


def aggregates_section(ctx: Context) -> list[Block]:
    blocks: list[Block] = []
    panels: dict[str, dict[str, Aggregate]] = {}
    for bg in BACKGROUNDS:
        tasks = common_tasks(ctx.runs, bg)
        if not tasks:
            continue
        aggs = {w: aggregate_table(ctx.runs, bg, w, tasks, ctx.reps, ctx.seed) for w in ("final", "best")}
        if not aggs["final"]:
            continue
        blocks.append(Heading(f"{bg} backgrounds", 3))
        blocks.append(Paragraph(f"Tasks: {', '.join(tasks)}."))
        for which, agg in aggs.items():
            rows = [
                [
                    m,
                    *[fmt_ci(e.point, e.lo, e.hi, 3) for e in (a.metrics[k] for k in METRICS)],
                    str(len(a.matrix.seeds)),
                    str(a.runs),
                ]
                for m, a in agg.items()
            ]
            header = ["Method", *[f"{METRIC_NAMES[k]} ({which})" for k in METRICS], "Seeds", "Runs"]
            blocks.append(Table(header, rows))
        blocks += dropped_note({m: a.matrix for m, a in aggs["final"].items()})
        panels[f"{bg}, final"] = aggs["final"]
    if not panels:
        return []
    intro: list[Block] = [
        Heading("Aggregates over tasks (rliable)", 2),
        Paragraph(
            "Computed by rliable on each method's runs x tasks matrix of normalised scores "
            f"(return / {DMC_MAX_RETURN:g}; driving excluded), over the non-driving tasks every method "
            "evaluated on that background set. IQM = 25% trimmed mean of all runs x tasks; median and mean "
            f"of the per-task means; optimality gap = {OPTIMALITY_GAMMA:g} - mean(min(score, "
            f"{OPTIMALITY_GAMMA:g})) (lower is better). [lo, hi] = 95% stratified-bootstrap CI (seeds "
            "resampled within each task). The figure shows the final score."
        ),
    ]
    one = all(len(a.matrix.seeds) == 1 for agg in panels.values() for a in agg.values())
    cis = "1 seed: no CI" if one else "95% stratified-bootstrap CIs"
    title = f"rliable aggregates over tasks (final score), {cis}"
    return [*intro, *blocks, Image("aggregates.png", plots.aggregates_png(panels, title), "aggregates")]


def profiles_section(ctx: Context) -> list[Block]:
    blocks: list[Block] = []
    profiles: dict[str, dict[str, Profile]] = {}
    seeds: dict[str, int] = {}
    show = [0.25, 0.5, 0.75, 0.9]
    for bg in BACKGROUNDS:
        mats = score_matrices(ctx.runs, bg, "final", common_tasks(ctx.runs, bg))
        if not mats:
            continue
        for m, sm in mats.items():
            seeds[m] = max(seeds.get(m, 0), len(sm.seeds))
        prof = performance_profiles({m: sm.scores for m, sm in mats.items()}, reps=ctx.reps, seed=ctx.seed)
        profiles[f"{bg} backgrounds, final score"] = prof
        rows = []
        for m, p in prof.items():
            idx = [int(np.argmin(np.abs(p.taus - tau))) for tau in show]
            rows.append([m, *[fmt_ci(p.fraction[i], p.lo[i], p.hi[i], 2) for i in idx]])
        header = ["Method", *[f"P(score > {t:g})" for t in show]]
        blocks += [Heading(f"{bg} backgrounds", 3), Table(header, rows)]
    if not profiles:
        return []
    intro: list[Block] = [
        Heading("Performance profiles (rliable)", 2),
        Paragraph(
            "Score distributions by rliable: the fraction of all runs x tasks whose normalised final score "
            f"(return / {DMC_MAX_RETURN:g}) exceeds tau, with 95% stratified-bootstrap CIs, on the same "
            "matrices as the aggregates."
        ),
    ]
    title = "Performance profiles (final score), " + (
        "1 seed: no CI" if set(seeds.values()) == {1} else "95% CIs"
    )
    png = plots.profiles_png(profiles, title, seeds)
    return [*intro, *blocks, Image("profiles.png", png, "performance profiles")]


def improvement_section(ctx: Context) -> list[Block]:
    method = headline_method()
    if method not in ctx.methods:
        return []
    blocks: list[Block] = []
    panels: dict[str, dict[str, Interval]] = {}
    for bg in BACKGROUNDS:
        poi = improvement_table(ctx.runs, bg, "final", method, reps=ctx.reps, seed=ctx.seed)
        if not poi:
            continue
        rows = [
            [f"{method} > {b}", fmt_ci(e.point, e.lo, e.hi, 3), ", ".join(t)] for b, (e, t) in poi.items()
        ]
        blocks += [Heading(f"{bg} backgrounds", 3), Table(["Pair", "P(improvement), final", "Tasks"], rows)]
        blocks += [Paragraph(_no_width_note(method, b, e)) for b, (e, _) in poi.items() if e.lo == e.hi]
        panels[f"{bg} backgrounds, final score"] = {b: e for b, (e, _) in poi.items()}
    if not panels:
        return []
    intro: list[Block] = [
        Heading(f"Probability of improvement of {method} (rliable)", 2),
        Paragraph(
            f"P({method} > X) by rliable: per task, the probability that a run of {method} scores higher "
            "than a run of X (Mann-Whitney U / (n_x n_y), ties count half), averaged over the non-driving "
            "tasks both methods evaluated; final scores. [lo, hi] = 95% stratified bootstrap, each method's "
            "runs resampled independently within each task. 0.5 = no difference."
        ),
    ]
    seeds: dict[str, int] = {}
    for bg in BACKGROUNDS:
        tasks = common_tasks(ctx.runs, bg)
        for m, sm in score_matrices(ctx.runs, bg, "final", tasks).items() if tasks else ():
            seeds[m] = max(seeds.get(m, 0), len(sm.seeds))
    one = all(1 in (seeds.get(method), seeds.get(b)) for p in panels.values() for b in p)
    title = f"Probability of improvement of {method}, " + ("1 seed: no CI" if one else "95% CIs")
    png = plots.improvement_png(panels, method, title, seeds)
    return [*intro, *blocks, Image("improvement.png", png, "probability of improvement")]


def _no_width_note(method: str, other: str, e: Interval) -> str:
    """Why a probability-of-improvement interval has no width, and what that does not mean."""
    if e.point in (0.0, 1.0):
        low, high = (other, method) if e.point == 1.0 else (method, other)
        why = f"on every task each run of {high} scores above each run of {low}, so every resample does too"
    else:
        why = "every resample gives the same value"
    return (
        f"{method} > {other}: the interval has no width because {why}; it says nothing about how "
        "likely that order is to hold for new seeds."
    )
