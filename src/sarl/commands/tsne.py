"""``sarl tsne RUN_DIR [RUN_DIR ...]``: t-SNE of latents over swapped backgrounds (paper Fig. 6).

For each run: play ``--episodes`` episodes with the run's deterministic policy on the UNSEEN
backgrounds, keep (up to ``--max-states``) visited physical states, render every kept state over
``--videos`` different unseen videos (the env re-renders them, the episode is not disturbed),
encode all renderings with the run's encoder and embed them with t-SNE. One panel per run, side by
side: points coloured by the reward of the state's step, grey segments link the renderings of the
same state (short segments = background-invariant latents). ``--panels`` draws only some of the
runs (e.g. one seed per method) while every run still gets its numbers, from the same states.

By default (``--states shared``) the states are collected ONCE with the first run's policy and
rendered once, and every run encodes the same images, so panels differ only by their encoder (the
paper: "transitions come from the same batch of 4-episode interaction data"); all runs must then
share their environment config. ``--states own`` lets every run collect with its own policy.

``--states-file FILE`` keeps the shared states for later calls: the first call collects them and
writes FILE (:func:`sarl.analysis.collect.save_states`: the physical states, their timeline,
probe targets and rewards, the backgrounds chosen and the env config, a few hundred kB); every
later call loads FILE instead
of collecting, so runs trained and analysed on other days or machines (an experiment committed run
by run as records, the other runs' checkpoints long gone) are measured on the very same states.

Besides the PNG it writes ``<out>.json`` with each run's invariance score and linear-probe R^2
(:mod:`sarl.analysis.invariance`) and, unless ``--no-run-files``, ``RUN_DIR/invariance.json`` which
``sarl report`` picks up. Existing files are replaced only with ``--force``.

The command parses its arguments, calls :func:`sarl.analysis.analyse_runs`, draws the figure and
the markdown table (:mod:`sarl.report.tsne`), writes the files and prints the numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from sarl.analysis import Analysis, AnalysisOptions, analyse_runs
from sarl.analysis.controls import CONTROLS
from sarl.analysis.run import checked_run_dirs, panel_order
from sarl.commands.arguments import add_threads, limit_threads
from sarl.report.tables import INVARIANCE_FILE
from sarl.report.tsne import Panel, numbers_markdown, tsne_png
from sarl.rundir import RunDir, write_atomic


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``sarl tsne``."""
    parser.add_argument(
        "run_dirs", nargs="+", metavar="RUN_DIR", help="runs to compare (e.g. a SAR and a DrQ run)"
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=10,
        help="episodes collected with the policy (default 10: the probe's 5 folds of 2)",
    )
    parser.add_argument(
        "--videos",
        type=int,
        default=None,
        help="unseen background videos each state is rendered over (default 3)",
    )
    parser.add_argument(
        "--backgrounds",
        dest="videos_alias",
        type=int,
        default=None,
        help="deprecated alias of --videos (in sarl train, --backgrounds is the background source)",
    )
    parser.add_argument(
        "--max-states",
        type=int,
        default=300,
        help="states kept, evenly spaced over the episodes (default 300)",
    )
    parser.add_argument(
        "--states",
        choices=("shared", "own"),
        default="shared",
        help="shared: collect once with the first run's policy (default); own: per run",
    )
    parser.add_argument(
        "--states-file",
        metavar="FILE",
        help="keep the shared states in FILE: collect and write it if absent, else load it "
        "(the same states for runs analysed on other days or machines; with --states shared)",
    )
    parser.add_argument("--out", default="tsne.png", help="output PNG (default tsne.png); JSON beside it")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of env, video choice, t-SNE and probe split"
    )
    parser.add_argument("--perplexity", type=float, default=30.0, help="t-SNE perplexity (default 30)")
    parser.add_argument("--device", default="cpu", help="device of the encoders (default cpu)")
    parser.add_argument(
        "--panels",
        nargs="+",
        metavar="RUN_DIR",
        help="the runs drawn in the figure, in this order (default: every RUN_DIR); the others get "
        "their invariance score and probe only",
    )
    parser.add_argument(
        "--controls",
        nargs="+",
        choices=CONTROLS,
        default=[],
        help="also measure encoders and inputs whose answer is known (docs/analysis.md): random "
        "(a freshly initialised encoder of the first run's config), masked (every encoder on the "
        "same views with every pixel where a background can show set to one grey), clean (every "
        "encoder on the states rendered without a background: the probe only); into <out>.json's "
        "'controls', with --states shared",
    )
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="env.FIELD=VALUE",
        help="measure every run under another distraction than its own, as sarl eval --set: e.g. a "
        "run trained without backgrounds on the built-in videos (env.backgrounds=builtin); with "
        "--no-run-files (repeatable)",
    )
    parser.add_argument("--no-run-files", action="store_true", help=f"do not write RUN_DIR/{INVARIANCE_FILE}")
    parser.add_argument("--force", action="store_true", help="replace existing output files")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    add_threads(parser)


def _videos(args: argparse.Namespace) -> int:
    """The number of videos ``--videos`` or its deprecated alias ``--backgrounds`` asks for (a
    warning line for the alias)."""
    import sys

    if args.videos_alias is not None:
        print(
            f"sarl tsne: warning: --backgrounds is deprecated: use --videos {args.videos_alias} "
            "(--backgrounds is the background source in sarl train)",
            file=sys.stderr,
        )
        if args.videos is not None and args.videos != args.videos_alias:
            raise ValueError(
                f"--videos {args.videos} and --backgrounds {args.videos_alias} disagree: give --videos only"
            )
    n = args.videos if args.videos is not None else args.videos_alias
    return 3 if n is None else n


def _check_args(args: argparse.Namespace) -> tuple[list[Path], AnalysisOptions, Path, Path]:
    """``(run_dirs, options, out, out_json)`` after checking the arguments and that no output
    would be replaced."""
    options = AnalysisOptions(
        episodes=args.episodes,
        videos=_videos(args),
        max_states=args.max_states,
        states=args.states,
        states_file=Path(args.states_file) if args.states_file is not None else None,
        seed=args.seed,
        perplexity=args.perplexity,
        device=args.device,
        controls=tuple(args.controls),
        sets=tuple(args.sets),
        progress=not args.no_progress,
    )
    if args.sets and not args.no_run_files:
        raise ValueError(
            "--set measures the runs under another environment than their own, so their "
            f"{INVARIANCE_FILE} would not describe them: add --no-run-files (the results go to "
            "<out>.json)"
        )
    run_dirs = checked_run_dirs(args.run_dirs)
    panel_order(run_dirs, args.panels)
    out = Path(args.out)
    out_json = out.with_suffix(".json")
    targets = [out, out_json, out.with_suffix(".md")]
    targets += [] if args.no_run_files else [RunDir(d).invariance_path for d in run_dirs]
    existing = [str(p) for p in targets if p.exists()]
    if existing and not args.force:
        raise FileExistsError(f"{', '.join(existing)} exist(s); pass --force to replace")
    return run_dirs, options, out, out_json


def _write_outputs(out: Path, out_json: Path, png: bytes, analysis: Analysis, run_files: bool) -> None:
    """The figure, the JSON of all runs and (``run_files``) each run's ``invariance.json``. A
    run's file that already holds the same result but for its ``created`` time (the same call
    again, on the same machine) is kept as it is, so records exported from it still match."""
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, png)
    # (the figure named as seen from the JSON beside it: no machine path in a file one may commit;
    # the runs' own files keep the whole path, which sarl records checks and makes relative)
    doc = analysis.to_dict()
    results = doc["runs"]
    doc["runs"] = [{**r, "tsne_png": out.name if r["tsne_png"] else None} for r in results]
    write_atomic(out_json, (json.dumps(doc, indent=2, default=_json_default) + "\n").encode())
    write_atomic(out.with_suffix(".md"), numbers_markdown(results, doc.get("controls", [])).encode())
    if run_files:
        for r in results:
            rd = RunDir(r["run_dir"])
            record = json.loads(json.dumps(r, default=_json_default))  # (as it reads back)
            if not _same_result(rd.read_invariance(), record):
                rd.write_invariance(record)


def _same_result(old: dict[str, Any] | None, new: dict[str, Any]) -> bool:
    """Whether a run's invariance.json (``old``, None when absent or unreadable) holds the
    result ``new`` (as read back from JSON) but for its ``created`` time."""
    return old is not None and {**old, "created": None} == {**new, "created": None}


def run(args: argparse.Namespace) -> int:
    """Run ``sarl tsne``."""
    run_dirs, options, out, out_json = _check_args(args)
    limit_threads(args.threads)
    analysis = analyse_runs(run_dirs, options, panels=args.panels)
    figure = str(out.resolve())
    analysis = dataclasses.replace(
        analysis,
        runs=[
            dataclasses.replace(r, tsne_png=figure) if i in analysis.panels else r
            for i, r in enumerate(analysis.runs)
        ],
    )
    panels = []
    for i in analysis.panels:
        r = analysis.runs[i]
        assert r.embedding is not None, "every run drawn is embedded"
        title = (
            f"{r.method} — {r.task} seed {r.seed}\n"
            f"invariance {r.scores.invariance_score:.3f}, probe R² {r.scores.probe_r2:.3f}"
        )
        panels.append(Panel(title, r.embedding.points, r.embedding.rewards, r.embedding.state_ids))
    png = tsne_png(
        panels,
        f"t-SNE of latents; each state rendered over {analysis.runs[-1].num_backgrounds} unseen backgrounds "
        "(grey links join renderings of one state)\ninvariance score: lower is better (0: the "
        "background does not move the latent); probe R²: higher is better",
    )
    _write_outputs(out, out_json, png, analysis, run_files=not args.no_run_files)
    for r in analysis.runs:
        print(
            f"{r.run_dir}: invariance {r.scores.invariance_score:.3f}, probe R^2 {r.scores.probe_r2:.3f} "
            f"({r.num_states} states x {r.num_backgrounds} backgrounds)"
        )
    for c in analysis.controls:
        print(f"control {c.encoder} on {c.input}: invariance {c.scores.invariance_score:.3f}, "
              f"probe R^2 {c.scores.probe_r2:.3f}")  # fmt: skip
    print(f"wrote {out}, {out_json} and {out.with_suffix('.md')}")
    return 0


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        v = o.item()
        return None if isinstance(v, float) and not math.isfinite(v) else v
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
