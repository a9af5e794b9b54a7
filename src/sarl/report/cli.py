"""``sarl report RUNS_DIR``: tables, learning curves, decay and aggregate IQM from run directories.

Writes ``report.md`` (images linked) and a self-contained ``report.html`` (images embedded) plus
the PNGs into ``--out`` (default ``RUNS_DIR/report``). Existing report files are never replaced
unless ``--force``; files are written to a temporary directory first and renamed into place.
Definitions: ``docs/analysis.md``.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import os
import re
import shutil
import tempfile
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import sarl
from sarl.report import plots, stats
from sarl.report.html import Block, Heading, Image, Paragraph, Table, to_html, to_markdown
from sarl.report.tables import (
    BACKGROUNDS,
    DRIVING_TABLE,
    INVARIANCE_FILE,
    Cell,
    Run,
    Which,
    aggregate_table,
    common_tasks,
    decay_table,
    driving_table,
    format_pm,
    load_runs,
    order_methods,
    order_tasks,
    score_table,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``sarl report``."""
    parser.add_argument("runs_dir", metavar="RUNS_DIR", help="directory searched recursively for runs")
    parser.add_argument("--out", default=None, help="output directory (default: RUNS_DIR/report)")
    parser.add_argument("--force", action="store_true", help="replace existing report files in --out")
    parser.add_argument(
        "--rho-score",
        choices=("best", "final"),
        default="best",
        help="score the generalization decay rho is computed on (default: best, as Table 1)",
    )
    parser.add_argument(
        "--finished-only", action="store_true", help="only use runs whose status.json says finished"
    )
    parser.add_argument(
        "--bootstrap-reps",
        type=int,
        default=stats.DEFAULT_REPS,
        help=f"bootstrap resamples for every CI (default {stats.DEFAULT_REPS})",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap resampling")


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


def build_report(
    runs: Sequence[Run],
    runs_dir: str,
    warnings: Sequence[str] = (),
    rho_score: Which = "best",
    reps: int = stats.DEFAULT_REPS,
    seed: int = 0,
) -> list[Block]:
    """All report blocks (tables and figures) for ``runs``."""
    tasks = order_tasks({r.task for r in runs})
    methods = order_methods({r.method for r in runs})
    blocks: list[Block] = [
        Heading("sarl report", 1),
        Paragraph(
            f"Runs directory `{runs_dir}`: {len(runs)} runs, {len(tasks)} task(s), {len(methods)} method(s). "
            f"Generated {_dt.datetime.now().isoformat(timespec='seconds')} by sarl {sarl.__version__}. "
            "Scores are mean eval returns per evaluation; mean ± sample std (ddof=1) over seeds; "
            f"CIs are 95% percentile bootstraps ({reps} resamples, seed {seed}). "
            "Definitions: docs/analysis.md."
        ),
    ]
    if warnings:
        blocks += [Heading("Warnings", 2), *[Paragraph(f"- {w}") for w in warnings]]

    # ---- inventory
    inv_rows = []
    by_key: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for r in runs:
        by_key[r.key].append(r)
    for t in tasks:
        for m in methods:
            group = sorted(by_key.get((t, m), []), key=lambda r: r.seed)
            if not group:
                continue
            states = defaultdict(int)
            for r in group:
                states[r.state] += 1
            inv_rows.append(
                [
                    t,
                    m,
                    ", ".join(str(r.seed) for r in group),
                    ", ".join(f"{k} {v}" for k, v in sorted(states.items())),
                    f"{min(r.frame for r in group)}–{max(r.frame for r in group)}"
                    f" / {max(r.frames_budget for r in group)}",
                    ", ".join(sorted({bg for r in group for bg in r.evals})) or "none yet",
                ]
            )
    blocks += [
        Heading("Runs", 2),
        Table(["Task", "Method", "Seeds", "States", "Frames reached / budget", "Evaluated on"], inv_rows),
    ]

    # ---- Table 1 style
    blocks.append(Heading("Scores (Table 1 style)", 2))
    blocks.append(
        Paragraph(
            "Best = max over evaluations of the mean eval return; final = the last evaluation. "
            "Bold: highest mean in the column."
        )
    )
    for which in ("best", "final"):
        for bg in BACKGROUNDS:
            cells = score_table(runs, bg, which)
            if not cells:
                continue
            blocks.append(Heading(f"{which.capitalize()} score, {bg} backgrounds", 3))
            blocks.append(_score_block(cells, [t for t in tasks if any(k[0] == t for k in cells)], methods))

    # ---- learning curves
    blocks.append(Heading("Learning curves", 2))
    blocks.append(
        Paragraph(
            "Eval return vs environment frames: line = mean over seeds, band = 95% bootstrap CI of the mean "
            "over seeds (per evaluation frame)."
        )
    )
    for t in tasks:
        task_runs = [r for r in runs if r.task == t and r.evals]
        if not task_runs:
            continue
        bgs = [bg for bg in BACKGROUNDS if any(bg in r.evals for r in task_runs)]
        png = plots.learning_curves_png(
            task_runs, t, order_methods({r.method for r in task_runs}), bgs, reps=reps, seed=seed
        )
        blocks.append(Image(f"curves_{_safe_name(t)}.png", png, f"learning curves {t}"))

    # ---- decay
    decay = decay_table(runs, rho_score, reps=reps, seed=seed)
    if decay:
        blocks.append(Heading("Generalization decay", 2))
        blocks.append(
            Paragraph(
                f"rho = (mean_seeds T - mean_seeds U) / mean_seeds T on the {rho_score} score, "
                "T on the training "
                "backgrounds, U on the unseen ones (lower = generalizes better; NaN when mean T <= 0). "
                "[lo, hi] = paired 95% bootstrap CI over seeds. Bold: lowest rho in the column."
            )
        )
        dtasks = [t for t in tasks if any(k[0] == t for k in decay)]

        def decay_cell(t: str, m: str) -> tuple[str, float] | None:
            d = decay.get((t, m))
            return (f"{_fmt_ci(d.rho, d.lo, d.hi, 3)} (n={len(d.seeds)})", d.rho) if d else None

        blocks.append(_method_table(methods, dtasks, decay_cell, lower_is_better=True))
        blocks.append(Image("decay.png", plots.decay_png(decay, dtasks, methods, rho_score), "decay rho"))

    # ---- aggregate IQM
    agg_tasks = common_tasks(runs)
    if agg_tasks:
        blocks.append(Heading("Aggregate over tasks (IQM, rliable-style)", 2))
        blocks.append(
            Paragraph(
                "IQM = scipy.stats.trim_mean(scores, 0.25) over all runs x tasks (mean of the middle 50%); "
                "mean = plain mean over the same scores. [lo, hi] = 95% stratified-bootstrap CI "
                "(seeds resampled "
                f"within each task). Tasks: {', '.join(agg_tasks)} (the non-driving tasks every method has)."
            )
        )
        panels = {}
        for bg in BACKGROUNDS:
            aggs = {
                which: aggregate_table(runs, bg, which, agg_tasks, reps=reps, seed=seed)
                for which in ("final", "best")
            }
            if not any(aggs.values()):
                continue
            rows = []
            for m in methods:
                f, b = aggs["final"].get(m), aggs["best"].get(m)
                if f is None and b is None:
                    continue
                a = f or b
                rows.append(
                    [
                        m,
                        _fmt_ci(f.iqm, f.iqm_lo, f.iqm_hi) if f else "–",
                        _fmt_ci(b.iqm, b.iqm_lo, b.iqm_hi) if b else "–",
                        _fmt_ci(f.mean, f.mean_lo, f.mean_hi) if f else "–",
                        _fmt_ci(b.mean, b.mean_lo, b.mean_hi) if b else "–",
                        str(len(a.tasks)),
                        str(a.runs),
                    ]
                )
            blocks.append(Heading(f"{bg} backgrounds", 3))
            blocks.append(
                Table(["Method", "IQM final", "IQM best", "Mean final", "Mean best", "Tasks", "Runs"], rows)
            )
            for which in ("final", "best"):
                panels[f"{bg}, {which}"] = aggs[which]
        blocks.append(
            Image(
                "iqm.png",
                plots.aggregate_png(panels, "IQM over tasks, 95% stratified-bootstrap CI"),
                "aggregate IQM",
            )
        )

    # ---- driving
    for bg in BACKGROUNDS:
        drive = driving_table(runs, bg)
        if not drive:
            continue
        blocks.append(Heading(f"Driving (Table 4 style), {bg} conditions", 2))
        blocks.append(
            Paragraph(
                "Per seed, the metrics of its best evaluation (highest mean return); mean ± std over seeds. "
                "Reached horizon = share of episodes that ran to the step limit."
            )
        )
        rows, vals = [], []
        for m, cells in drive.items():
            rows.append(
                [
                    m,
                    *[
                        format_pm(cells[k].mean, cells[k].std, 1, scale, suf)
                        for k, _, scale, suf in DRIVING_TABLE
                    ],
                    str(cells["return"].n),
                ]
            )
            vals.append([cells[k].mean for k, *_ in DRIVING_TABLE])
        bold = _bold_extreme(
            [[v[0], v[1], v[2]] for v in vals]
        )  # higher is better: reward, distance, horizon
        blocks.append(Table(["Method", *[h for _, h, _, _ in DRIVING_TABLE], "Seeds"], rows, bold))

    # ---- invariance
    inv = [r for r in runs if isinstance(r.invariance, dict)]
    if inv:
        blocks.append(Heading("Background invariance of the latents", 2))
        blocks.append(
            Paragraph(
                f"From each run's `{INVARIANCE_FILE}` (written by `sarl tsne`). "
                "Invariance score = mean latent distance between renderings of the same state over "
                "different backgrounds / mean distance between different states (lower = more invariant). "
                "Probe R^2 = ridge regression of the true physical state "
                "from the latent, on held-out states (unseen backgrounds)."
            )
        )
        rows = []
        per_key: dict[tuple[str, str], list[tuple[float, float]]] = defaultdict(list)
        for r in sorted(inv, key=lambda r: (tasks.index(r.task), methods.index(r.method), r.seed)):
            s = _num(r.invariance.get("invariance_score"))
            p = _num(r.invariance.get("probe_r2"))
            per_key[r.key].append((s, p))
            rows.append(
                [
                    r.task,
                    r.method,
                    str(r.seed),
                    f"{s:.3f}",
                    f"{p:.3f}",
                    str(r.invariance.get("num_states", "")),
                    str(r.invariance.get("num_backgrounds", "")),
                ]
            )
        blocks.append(
            Table(["Task", "Method", "Seed", "Invariance score", "Probe R^2", "States", "Backgrounds"], rows)
        )
        summary = []
        for (t, m), vals in per_key.items():
            s = stats.mean_std(np.array([v[0] for v in vals]))
            p = stats.mean_std(np.array([v[1] for v in vals]))
            summary.append([t, m, format_pm(*s, 3), format_pm(*p, 3), str(len(vals))])
        blocks.append(Table(["Task", "Method", "Invariance score", "Probe R^2", "Runs"], summary))
    return blocks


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


def run(args: argparse.Namespace) -> int:
    """Run ``sarl report``."""
    runs_dir = Path(args.runs_dir)
    out = Path(args.out) if args.out else runs_dir / "report"
    if args.bootstrap_reps < 1:
        raise ValueError("--bootstrap-reps must be >= 1")
    runs, warnings = load_runs(runs_dir)
    if args.finished_only:
        runs = [r for r in runs if r.state == "finished"]
        if not runs:
            raise FileNotFoundError(
                f"no finished runs under {str(runs_dir)!r} (drop --finished-only to use all)"
            )
    if not any(r.evals for r in runs):
        raise ValueError(f"none of the {len(runs)} runs under {str(runs_dir)!r} has an evaluation yet")
    # Fail before the (slow) figures when the output would be refused anyway.
    if not args.force and (out / "report.md").exists():
        raise FileExistsError(
            f"{out / 'report.md'} exists; pass --force to replace the report, or choose --out"
        )
    blocks = build_report(runs, str(runs_dir), warnings, args.rho_score, args.bootstrap_reps, args.seed)
    files = report_files(blocks, f"sarl report — {runs_dir}")
    write_files(out, files, force=args.force)
    for w in warnings:
        print(f"warning: {w}")
    print(
        f"wrote {out / 'report.md'}, {out / 'report.html'} and {len(files) - 2} figure(s) "
        f"from {len(runs)} runs"
    )
    return 0
