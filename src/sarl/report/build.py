"""The report: tables and figures from run directories, one function per section (the command
line, ``sarl report RUNS_DIR``, is :mod:`sarl.commands.report`).

Sections: runs, cost, scores, learning curves, every evaluation, decay (sarl's statistics),
aggregates, performance profiles and probability of improvement (rliable,
:mod:`sarl.report.aggregates`), per background video, driving, invariance.

:func:`report_files` renders the blocks as ``report.md`` (images linked), a self-contained
``report.html`` (images embedded) and the PNGs; :func:`write_files` puts them into a folder
through a temporary sibling and renames, replacing nothing unless forced. Definitions:
``docs/analysis.md``.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import re
import shutil
import tempfile
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import sarl
from sarl.config import ADDED_ENV_FIELDS
from sarl.files import DIR_MODE
from sarl.report import plots, stats
from sarl.report.aggregates import (
    DMC_MAX_RETURN,
    METRIC_NAMES,
    METRICS,
    OPTIMALITY_GAMMA,
    Aggregate,
    Interval,
    Profile,
    ScoreMatrix,
    aggregate_table,
    common_tasks,
    improvement_table,
    performance_profiles,
    score_matrices,
)
from sarl.report.html import Block, Heading, Image, Paragraph, Table, to_html, to_markdown
from sarl.report.tables import (
    BACKGROUNDS,
    DRIVING_TABLE,
    INVARIANCE_FILE,
    Cell,
    Run,
    Which,
    decay_table,
    driving_table,
    format_pm,
    group_runs,
    learning_curves,
    order_methods,
    order_tasks,
    score_table,
    video_table,
)

#: The method whose probability of improvement over each other method the report shows.
IMPROVEMENT_METHOD = "sar"


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text)


def _bold_extreme(rows: list[list[float]], lower_is_better: bool = False) -> set[tuple[int, int]]:
    """(row, col) of the best finite value in each column of ``rows`` (values[row][col])."""
    bold: set[tuple[int, int]] = set()
    if not rows:
        return bold
    for j in range(len(rows[0])):
        col = [(r[j], i) for i, r in enumerate(rows) if math.isfinite(r[j])]
        if len(col) < 2:
            continue
        best = min(col)[0] if lower_is_better else max(col)[0]
        bold |= {(i, j + 1) for v, i in col if v == best}
    return bold


def _method_table(methods: list[str], cols: list[str], cell, lower_is_better: bool = False) -> Table:
    """One row per method, one column per ``cols`` entry; ``cell(col, method)`` gives
    ``(text, value)`` or ``None`` (shown as "–"). Bold: the best value in each column."""
    rows, vals = [], []
    for m in methods:
        row, vrow = [m], []
        for c in cols:
            got = cell(c, m)
            row.append(got[0] if got else "–")
            vrow.append(got[1] if got else math.nan)
        rows.append(row)
        vals.append(vrow)
    return Table(["Method", *cols], rows, _bold_extreme(vals, lower_is_better=lower_is_better))


def _score_block(cells: dict[tuple[str, str], Cell], tasks: list[str], methods: list[str]) -> Table:
    def cell(t: str, m: str) -> tuple[str, float] | None:
        c = cells.get((t, m))
        return (f"{format_pm(c.mean, c.std)} (n={c.n})", c.mean) if c else None

    return _method_table(methods, tasks, cell)


def _fmt_ci(point: float, lo: float, hi: float, digits: int = 1) -> str:
    if not math.isfinite(point):
        return "–"
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{point:.{digits}f}"
    return f"{point:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


@dataclass
class _Context:
    """What every report section reads."""

    runs: Sequence[Run]
    groups: dict[tuple[str, str], list[Run]]
    tasks: list[str]
    methods: list[str]
    rho_score: Which
    reps: int
    seed: int
    video_evals: int


def build_report(
    runs: Sequence[Run],
    runs_dir: str,
    warnings: Sequence[str] = (),
    rho_score: Which = "best",
    reps: int = stats.DEFAULT_REPS,
    seed: int = 0,
    video_evals: int = 1,
) -> list[Block]:
    """All report blocks (tables and figures) for ``runs``, section after section.

    Args:
        runs: the runs.
        runs_dir: shown in the header.
        warnings: shown under the header.
        rho_score: the score the decay rho is computed on.
        reps: bootstrap resamples of every CI.
        seed: seed of every bootstrap.
        video_evals: the per-video section uses each run's last ``video_evals`` evaluations.
    """
    ctx = _Context(
        runs=runs,
        groups=group_runs(runs),
        tasks=order_tasks({r.task for r in runs}),
        methods=order_methods({r.method for r in runs}),
        rho_score=rho_score,
        reps=reps,
        seed=seed,
        video_evals=video_evals,
    )
    blocks = _header_section(ctx, runs_dir, warnings)
    for section in (
        _inventory_section,
        _cost_section,
        _scores_section,
        _curves_section,
        _evaluations_section,
        _decay_section,
        _aggregates_section,
        _profiles_section,
        _improvement_section,
        _videos_section,
        _driving_section,
        _invariance_section,
        _conditions_section,
    ):
        blocks += section(ctx)
    return blocks


def _header_section(ctx: _Context, runs_dir: str, warnings: Sequence[str]) -> list[Block]:
    blocks: list[Block] = [
        Heading("sarl report", 1),
        Paragraph(
            f"Runs directory `{runs_dir}`: {len(ctx.runs)} runs, {len(ctx.tasks)} task(s), "
            f"{len(ctx.methods)} method(s). "
            f"Generated {_dt.datetime.now().isoformat(timespec='seconds')} by sarl {sarl.__version__}. "
            "Scores are mean eval returns per evaluation; mean ± sample std (ddof=1) over seeds; "
            f"CIs are 95% percentile bootstraps ({ctx.reps} resamples, seed {ctx.seed}). "
            "Aggregates, performance profiles and probabilities of improvement are computed by rliable. "
            "Definitions: docs/analysis.md."
        ),
    ]
    blocks += _few_runs_note(ctx)
    if warnings:
        blocks += [Heading("Warnings", 2), *[Paragraph(f"- {w}") for w in warnings]]
    return blocks


def _few_runs_note(ctx: _Context) -> list[Block]:
    """A caution when some (task, method) group has fewer than ``stats.FEW_RUNS`` runs."""
    if not ctx.groups:
        return []
    n = min(len(g) for g in ctx.groups.values())
    if n >= stats.FEW_RUNS:
        return []
    fewest = ", ".join(f"{t} {m}" for (t, m), g in sorted(ctx.groups.items()) if len(g) == n)
    return [
        Paragraph(
            f"Few runs: the smallest (task, method) group has {n} run(s) ({fewest}). A bootstrap over "
            f"{n} runs can draw only {stats.distinct_resamples(n)} different resamples, and a percentile "
            "interval of a mean never reaches past the lowest and highest run, so with fewer than "
            f"{stats.FEW_RUNS} runs per group every [lo, hi] here describes the runs at hand and is "
            "narrower, by construction, than the uncertainty about the method."
        )
    ]


def _inventory_section(ctx: _Context) -> list[Block]:
    rows = []
    for t in ctx.tasks:
        for m in ctx.methods:
            group = ctx.groups.get((t, m), [])
            if not group:
                continue
            states: dict[str, int] = defaultdict(int)
            for r in group:
                states[r.state] += 1
            rows.append(
                [
                    t,
                    m,
                    ", ".join(str(r.seed) for r in group),
                    ", ".join(f"{k} {v}" for k, v in sorted(states.items())),
                    f"{min(r.frame for r in group)}–{max(r.frame for r in group)}"
                    f" / {max(r.frames_budget for r in group)}",
                    ", ".join(sorted({bg for r in group for bg in r.evals})) or "none yet",
                    ", ".join(sorted({_backgrounds(r.config) for r in group})),
                ]
            )
    header = ["Task", "Method", "Seeds", "States", "Frames reached / budget", "Evaluated on", "Backgrounds"]
    return [Heading("Runs", 2), Table(header, rows)]


def _backgrounds(config: dict) -> str:
    """A run's background source and how it was composited (``builtin, skybox``); a config
    written before ``env.compositing`` existed pasted (:data:`sarl.config.ADDED_ENV_FIELDS`)."""
    env = config.get("env") or {}
    source = env.get("backgrounds", "builtin")
    if env.get("task") == "driving":  # the simulator (a config without the field: not recorded)
        sim = {"highway": "highway-env stand-in", "carla": "CARLA"}.get(env.get("driving_backend"), "")
        return ", ".join(x for x in ("none" if source == "none" else "driving", sim) if x)
    if source == "none":
        return "none"
    return f"{source}, {env.get('compositing', ADDED_ENV_FIELDS['compositing'])}"


def _revisions(meta: dict) -> str:
    """The git revisions (short) of the process that started a run and of each resume."""
    out: list[str] = []
    for m in (meta, *(meta.get("resumed") or [])):
        git = m.get("git") or {}
        rev = str(git.get("revision") or "?")[:7] + ("+dirty" if git.get("dirty") else "")
        if rev not in out:
            out.append(rev)
    return ", ".join(out) if meta else "—"


def _machine(meta: dict) -> str:
    """Device, its model where known, and torch's threads."""
    if not meta:
        return "—"
    model = meta.get("cuda_device") or meta.get("cpu") or meta.get("platform") or "?"
    threads = meta.get("torch_threads")
    return f"{meta.get('device', '?')}: {model}" + (f", {threads} thread(s)" if threads else "")


def _cost_section(ctx: _Context) -> list[Block]:
    rows = []
    for t in ctx.tasks:
        for m in ctx.methods:
            for r in ctx.groups.get((t, m), []):
                wall = r.wall_time
                rows.append(
                    [
                        t,
                        m,
                        str(r.seed),
                        str(r.frame),
                        "—" if wall is None else f"{wall / 3600:.2f} h",
                        "—" if not wall else f"{r.frame / wall:.1f}",
                        _machine(r.meta),
                        str(1 + len(r.meta.get("resumed") or [])),
                        _revisions(r.meta),
                    ]
                )
    if not rows:
        return []
    header = ["Task", "Method", "Seed", "Frames", "Wall time", "Frames/s", "Machine", "Processes", "Revision"]
    note = Paragraph(
        "Wall time: training and evaluation over every process of a resumed run, from summary.json "
        "and train.csv (what a killed process did after its last checkpoint is not counted); "
        "frames/s = frames reached / wall time. Machine and revision from meta.json."
    )
    return [Heading("Cost", 2), note, Table(header, rows)]


def _scores_section(ctx: _Context) -> list[Block]:
    blocks: list[Block] = [
        Heading("Scores (Table 1 style)", 2),
        Paragraph(
            "Best = max over evaluations of the mean eval return; final = the last evaluation. "
            "Bold: highest mean in the column."
        ),
    ]
    for which in ("best", "final"):
        for bg in BACKGROUNDS:
            cells = score_table(ctx.runs, bg, which)
            if not cells:
                continue
            tasks = [t for t in ctx.tasks if any(k[0] == t for k in cells)]
            blocks.append(Heading(f"{which.capitalize()} score, {bg} backgrounds", 3))
            blocks.append(_score_block(cells, tasks, ctx.methods))
    return blocks


def _curves_section(ctx: _Context) -> list[Block]:
    blocks: list[Block] = [
        Heading("Learning curves", 2),
        Paragraph(
            "Eval return vs environment frames: line = mean over seeds, band = 95% bootstrap CI of the mean "
            "over seeds (per evaluation frame)."
        ),
    ]
    for t in ctx.tasks:
        task_runs = [r for r in ctx.runs if r.task == t and r.evals]
        if not task_runs:
            continue
        bgs = [bg for bg in BACKGROUNDS if any(bg in r.evals for r in task_runs)]
        methods = order_methods({r.method for r in task_runs})
        png = plots.learning_curves_png(task_runs, t, methods, bgs, reps=ctx.reps, seed=ctx.seed)
        blocks.append(Image(f"curves_{_safe_name(t)}.png", png, f"learning curves {t}"))
    return blocks


def _frame_label(frame: int) -> str:
    return f"{frame // 1000}k" if frame % 1000 == 0 else str(frame)


def _evaluations_section(ctx: _Context) -> list[Block]:
    """Every evaluation of every run (the numbers behind the learning curves): one table per task,
    method and background set, a row per seed and, with several seeds, their mean ± std."""
    blocks: list[Block] = []
    for t in ctx.tasks:
        for m in ctx.methods:
            for bg in BACKGROUNDS:
                frames, matrix, seeds = learning_curves(ctx.runs, t, m, bg)
                if not seeds:
                    continue
                rows = [
                    [str(s), *("—" if np.isnan(v) else f"{v:.1f}" for v in row)]
                    for s, row in zip(seeds, matrix, strict=True)
                ]
                if len(seeds) > 1:
                    rows.append(["mean ± std", *(format_pm(*stats.mean_std(col)) for col in matrix.T)])
                header = ["Seed", *(_frame_label(int(f)) for f in frames)]
                blocks += [Heading(f"{t}, {m}, {bg} backgrounds", 3), Table(header, rows)]
    if not blocks:
        return []
    note = Paragraph(
        "Mean eval return of each evaluation (columns: environment frames); mean ± std over the "
        "seeds that have that evaluation (sample std)."
    )
    return [Heading("Every evaluation", 2), note, *blocks]


def _decay_section(ctx: _Context) -> list[Block]:
    decay = decay_table(ctx.runs, ctx.rho_score, reps=ctx.reps, seed=ctx.seed)
    if not decay:
        return []
    dtasks = [t for t in ctx.tasks if any(k[0] == t for k in decay)]

    def cell(t: str, m: str) -> tuple[str, float] | None:
        d = decay.get((t, m))
        return (f"{_fmt_ci(d.rho, d.lo, d.hi, 3)} (n={len(d.seeds)})", d.rho) if d else None

    return [
        Heading("Generalization decay", 2),
        Paragraph(
            f"rho = (mean_seeds T - mean_seeds U) / mean_seeds T on the {ctx.rho_score} score, "
            "T on the training backgrounds, U on the unseen ones (lower = generalizes better; NaN when "
            "mean T <= 0). [lo, hi] = paired 95% bootstrap CI over seeds (computed by sarl). "
            "Bold: lowest rho in the column."
        ),
        _method_table(ctx.methods, dtasks, cell, lower_is_better=True),
        Image("decay.png", plots.decay_png(decay, dtasks, ctx.methods, ctx.rho_score), "decay rho"),
    ]


def _dropped_note(mats: dict[str, ScoreMatrix]) -> list[Block]:
    dropped = [f"{m}: {', '.join(sm.dropped)}" for m, sm in mats.items() if sm.dropped]
    if not dropped:
        return []
    return [
        Paragraph(
            "Left out to keep each method's runs x tasks matrix rectangular (only seeds every task has "
            "count): " + "; ".join(dropped) + "."
        )
    ]


def _aggregates_section(ctx: _Context) -> list[Block]:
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
                    *[_fmt_ci(e.point, e.lo, e.hi, 3) for e in (a.metrics[k] for k in METRICS)],
                    str(len(a.matrix.seeds)),
                    str(a.runs),
                ]
                for m, a in agg.items()
            ]
            header = ["Method", *[f"{METRIC_NAMES[k]} ({which})" for k in METRICS], "Seeds", "Runs"]
            blocks.append(Table(header, rows))
        blocks += _dropped_note({m: a.matrix for m, a in aggs["final"].items()})
        panels[f"{bg}, final"] = aggs["final"]
    if not panels:
        return []
    intro = [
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
    title = "rliable aggregates over tasks (final score), 95% stratified-bootstrap CIs"
    return [*intro, *blocks, Image("aggregates.png", plots.aggregates_png(panels, title), "aggregates")]


def _profiles_section(ctx: _Context) -> list[Block]:
    blocks: list[Block] = []
    profiles: dict[str, dict[str, Profile]] = {}
    show = [0.25, 0.5, 0.75, 0.9]
    for bg in BACKGROUNDS:
        mats = score_matrices(ctx.runs, bg, "final", common_tasks(ctx.runs, bg))
        if not mats:
            continue
        prof = performance_profiles({m: sm.scores for m, sm in mats.items()}, reps=ctx.reps, seed=ctx.seed)
        profiles[f"{bg} backgrounds, final score"] = prof
        rows = []
        for m, p in prof.items():
            idx = [int(np.argmin(np.abs(p.taus - tau))) for tau in show]
            rows.append([m, *[_fmt_ci(p.fraction[i], p.lo[i], p.hi[i], 2) for i in idx]])
        header = ["Method", *[f"P(score > {t:g})" for t in show]]
        blocks += [Heading(f"{bg} backgrounds", 3), Table(header, rows)]
    if not profiles:
        return []
    intro = [
        Heading("Performance profiles (rliable)", 2),
        Paragraph(
            "Score distributions by rliable: the fraction of all runs x tasks whose normalised final score "
            f"(return / {DMC_MAX_RETURN:g}) exceeds tau, with 95% stratified-bootstrap CIs, on the same "
            "matrices as the aggregates."
        ),
    ]
    title = "Performance profiles (final score), 95% CIs"
    png = plots.profiles_png(profiles, title)
    return [*intro, *blocks, Image("profiles.png", png, "performance profiles")]


def _improvement_section(ctx: _Context) -> list[Block]:
    method = IMPROVEMENT_METHOD
    if method not in ctx.methods:
        return []
    blocks: list[Block] = []
    panels: dict[str, dict[str, Interval]] = {}
    for bg in BACKGROUNDS:
        poi = improvement_table(ctx.runs, bg, "final", method, reps=ctx.reps, seed=ctx.seed)
        if not poi:
            continue
        rows = [
            [f"{method} > {b}", _fmt_ci(e.point, e.lo, e.hi, 3), ", ".join(t)] for b, (e, t) in poi.items()
        ]
        blocks += [Heading(f"{bg} backgrounds", 3), Table(["Pair", "P(improvement), final", "Tasks"], rows)]
        blocks += [Paragraph(_no_width_note(method, b, e)) for b, (e, _) in poi.items() if e.lo == e.hi]
        panels[f"{bg} backgrounds, final score"] = {b: e for b, (e, _) in poi.items()}
    if not panels:
        return []
    intro = [
        Heading(f"Probability of improvement of {method} (rliable)", 2),
        Paragraph(
            f"P({method} > X) by rliable: per task, the probability that a run of {method} scores higher "
            "than a run of X (Mann-Whitney U / (n_x n_y), ties count half), averaged over the non-driving "
            "tasks both methods evaluated; final scores. [lo, hi] = 95% stratified bootstrap, each method's "
            "runs resampled independently within each task. 0.5 = no difference."
        ),
    ]
    title = f"Probability of improvement of {method}, 95% CIs"
    png = plots.improvement_png(panels, method, title)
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


def _videos_section(ctx: _Context) -> list[Block]:
    tables = video_table(ctx.runs, "unseen", last=ctx.video_evals)
    if not tables:
        return []
    last = "final evaluation" if ctx.video_evals == 1 else f"last {ctx.video_evals} evaluations"
    blocks: list[Block] = [
        Heading("Per background video, unseen backgrounds", 2),
        Paragraph(
            f"Mean return over the episodes of each run's {last} on the unseen backgrounds that showed the "
            "video (all seeds pooled; n = episodes). Hardest first: lowest mean over the methods that "
            "showed it. Runs whose eval.csv names no video are left out."
        ),
    ]
    for task, tab in tables.items():
        rows = []
        for v in tab.videos:
            cells = [tab.cells.get((v, m)) for m in tab.methods]
            shown = [f"{c[0]:.1f} (n={c[1]})" if c else "–" for c in cells]
            rows.append([v, *shown, f"{tab.difficulty(v):.1f}"])
        blocks += [
            Heading(task, 3),
            Table(["Video", *tab.methods, "Mean over methods"], rows),
            Image(f"videos_{_safe_name(task)}.png", plots.videos_png(tab, task), f"per video {task}"),
        ]
    return blocks


def _driving_section(ctx: _Context) -> list[Block]:
    blocks: list[Block] = []
    for bg in BACKGROUNDS:
        drive = driving_table(ctx.runs, bg)
        if not drive:
            continue
        rows, vals = [], []
        for m, cells in drive.items():
            shown = [format_pm(cells[k].mean, cells[k].std, 1, sc, suf) for k, _, sc, suf in DRIVING_TABLE]
            rows.append([m, *shown, str(cells["return"].n)])
            vals.append([cells[k].mean for k, *_ in DRIVING_TABLE])
        bold = _bold_extreme([v[:3] for v in vals])  # higher is better: reward, distance, horizon
        blocks += [
            Heading(f"Driving (Table 4 style), {bg} conditions", 2),
            Paragraph(
                "Per seed, the metrics of its best evaluation (highest mean return); mean ± std over seeds. "
                "Reached horizon = share of episodes that ran to the step limit."
            ),
            Table(["Method", *[h for _, h, _, _ in DRIVING_TABLE], "Seeds"], rows, bold),
        ]
    return blocks


def _invariance_section(ctx: _Context) -> list[Block]:
    inv = [r for r in ctx.runs if isinstance(r.invariance, dict)]
    if not inv:
        return []
    rows = []
    per_key: dict[tuple[str, str], list[tuple[float, float]]] = defaultdict(list)
    for r in sorted(inv, key=lambda r: (ctx.tasks.index(r.task), ctx.methods.index(r.method), r.seed)):
        s, p = _num(r.invariance.get("invariance_score")), _num(r.invariance.get("probe_r2"))
        per_key[r.key].append((s, p))
        n_states, n_bgs = r.invariance.get("num_states", ""), r.invariance.get("num_backgrounds", "")
        rows.append([r.task, r.method, str(r.seed), f"{s:.3f}", f"{p:.3f}", str(n_states), str(n_bgs)])
    summary = []
    for (t, m), vals in per_key.items():
        s = stats.mean_std(np.array([v[0] for v in vals]))
        p = stats.mean_std(np.array([v[1] for v in vals]))
        summary.append([t, m, format_pm(*s, 3), format_pm(*p, 3), str(len(vals))])
    return [
        Heading("Background invariance of the latents", 2),
        Paragraph(
            f"From each run's `{INVARIANCE_FILE}` (written by `sarl tsne`). "
            "Invariance score = mean latent distance between renderings of the same state over "
            "different backgrounds / mean distance between different states (lower = more invariant). "
            "Probe R^2 = ridge regression of the true physical state "
            "from the latent, cross-validated over held-out episodes (unseen backgrounds)."
        ),
        Table(["Task", "Method", "Seed", "Invariance score", "Probe R^2", "States", "Backgrounds"], rows),
        Table(["Task", "Method", "Invariance score", "Probe R^2", "Runs"], summary),
    ]


def read_conditions(run: Path) -> dict[str, dict[str, object]]:
    """The latest ``sarl eval`` result of each condition in ``run/evals/`` (condition -> JSON);
    files written before conditions had names count under their split."""
    out: dict[str, tuple[str, dict[str, object]]] = {}
    for path in sorted((run / "evals").glob("*.json")):
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if not isinstance(doc, dict) or "mean_return" not in doc:
            continue
        cond = str(doc.get("condition") or doc.get("backgrounds") or "?")
        if cond not in out or path.name > out[cond][0]:  # names end in a sortable time stamp
            out[cond] = (path.name, doc)
    return {c: d for c, (_, d) in out.items()}


def _conditions_section(ctx: _Context) -> list[Block]:
    """Each run's ``sarl eval`` scores over the conditions it was evaluated on (train on one
    distraction, test on many)."""
    found = {r.path: read_conditions(r.path) for r in ctx.runs}
    conditions = sorted({c for by in found.values() for c in by})
    if not conditions:
        return []
    rows = []
    for r in sorted(ctx.runs, key=lambda r: (ctx.tasks.index(r.task), ctx.methods.index(r.method), r.seed)):
        by = found[r.path]
        if not by:
            continue
        cells = []
        for c in conditions:
            d = by.get(c)
            cells.append(f"{float(d['mean_return']):.1f} (n={len(d.get('episodes') or [])})" if d else "—")
        rows.append([r.task, r.method, str(r.seed), *cells])
    return [
        Heading("Evaluations by condition (`sarl eval`)", 2),
        Paragraph(
            "Mean return of each run's latest `sarl eval` per condition (its `evals/` folder): the "
            "split, then every `--set env.…` it changed; n = episodes."
        ),
        Table(["Task", "Method", "Seed", *conditions], rows),
    ]


def _num(v: object) -> float:
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def report_files(blocks: Sequence[Block], title: str) -> dict[str, bytes]:
    """File name -> contents: report.md, report.html and each PNG."""
    files = {
        "report.md": to_markdown(blocks).encode("utf-8"),
        "report.html": to_html(blocks, title).encode("utf-8"),
    }
    for b in blocks:
        if isinstance(b, Image):
            files[b.name] = b.png
    return files


def write_files(out: Path, files: dict[str, bytes], force: bool = False) -> None:
    """Write ``files`` into ``out`` via a temporary sibling directory and renames.

    Raises:
        FileExistsError: one of the files exists in ``out`` and ``force`` is False.
    """
    existing = sorted(n for n in files if (out / n).exists())
    if existing and not force:
        raise FileExistsError(
            f"{out} already holds {', '.join(existing)}; pass --force to replace them, "
            "or choose another --out"
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        os.chmod(tmp, DIR_MODE)  # mkdtemp makes it 0700; the report folder is for others to read
        for name, data in files.items():
            (tmp / name).write_bytes(data)
        if not out.exists():
            try:
                os.rename(tmp, out)
                return
            except OSError:
                out.mkdir(
                    parents=True, exist_ok=True
                )  # created concurrently: fall through to per-file renames
        for name in files:
            if (out / name).exists() and not force:
                raise FileExistsError(f"{out / name} appeared while writing; pass --force to replace it")
            os.replace(tmp / name, out / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
