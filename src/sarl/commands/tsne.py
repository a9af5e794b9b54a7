"""``sarl tsne RUN_DIR...``: the t-SNE figure and the invariance score and probe of each run's
encoder (:mod:`sarl.report.tsne`), its command line."""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sarl import rundir
from sarl.envs.capabilities import VideoCounting
from sarl.evaluation import checked_env_sets
from sarl.report.invariance import encode_observations
from sarl.report.tables import INVARIANCE_FILE
from sarl.report.tsne import (
    CONTROLS,
    Panel,
    SavedStates,
    States,
    _check_saved_env,
    analyse_latents,
    collect_states,
    control_inputs,
    env_as_run,
    load_states,
    masked_views,
    render_views,
    save_states,
    tsne_embed,
    tsne_png,
)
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


def _pick_videos(env: Any, n: int, seed: int) -> list[int]:
    nv = env.num_videos if isinstance(env, VideoCounting) else 0
    if nv < 2:
        raise ValueError(
            f"the unseen split has {nv} background video(s); the analysis needs at least 2 "
            "(use backgrounds builtin/davis/folder, not none; a run trained without backgrounds is "
            "measured over the built-in videos with --set env.backgrounds=builtin --no-run-files)"
        )
    if n < 2:
        raise ValueError("--videos must be >= 2 (renderings of a state over different backgrounds)")
    rng = np.random.default_rng(seed)
    return sorted(int(v) for v in rng.choice(nv, size=min(n, nv), replace=False))


def _panel_order(run_dirs: list[Path], panels: Sequence[str] | None) -> list[int]:
    """Indices into ``run_dirs`` of the runs drawn, in ``panels`` order (``None``: all, as given)."""
    if panels is None:
        return list(range(len(run_dirs)))
    where = {d.resolve(): i for i, d in enumerate(run_dirs)}
    order = []
    for p in panels:
        i = where.get(Path(p).resolve())
        if i is None:
            raise ValueError(
                f"--panels {p} is not one of the RUN_DIRs ({', '.join(map(str, run_dirs))}); "
                "a panel must be a run the command analyses"
            )
        if i in order:
            raise ValueError(f"--panels names {p} twice; give each run once")
        order.append(i)
    return order


def _check_args(args: argparse.Namespace) -> tuple[list[Path], list[int], Path, Path]:
    """``(run_dirs, panel_order, out, out_json)`` after checking the arguments and that no output
    would be replaced."""
    if args.episodes < 1 or args.max_states < 3:
        raise ValueError("--episodes must be >= 1 and --max-states >= 3")
    args.videos = _videos(args)
    if args.controls and args.states != "shared":
        raise ValueError(
            "--controls measures encoders on the shared states: use --states shared (the default)"
        )
    if args.states_file is not None and args.states != "shared":
        raise ValueError("--states-file keeps shared states: use it with --states shared (the default)")
    if args.sets and not args.no_run_files:
        raise ValueError(
            "--set measures the runs under another environment than their own, so their "
            f"{INVARIANCE_FILE} would not describe them: add --no-run-files (the results go to "
            "<out>.json)"
        )
    run_dirs = [Path(d) for d in args.run_dirs]
    for d in run_dirs:
        if not RunDir(d).is_run():
            raise FileNotFoundError(f"{d} is not a run directory (no {rundir.CONFIG})")
    order = _panel_order(run_dirs, args.panels)
    out = Path(args.out)
    out_json = out.with_suffix(".json")
    targets = [out, out_json, out.with_suffix(".md")]
    targets += [] if args.no_run_files else [RunDir(d).invariance_path for d in run_dirs]
    existing = [str(p) for p in targets if p.exists()]
    if existing and not args.force:
        raise FileExistsError(f"{', '.join(existing)} exist(s); pass --force to replace")
    return run_dirs, order, out, out_json


def _write_outputs(
    out: Path,
    out_json: Path,
    png: bytes,
    results: list[dict[str, Any]],
    run_files: bool,
    controls: list[dict[str, Any]] | None = None,
) -> None:
    """The figure, the JSON of all runs and (``run_files``) each run's ``invariance.json``. A
    run's file that already holds the same result but for its ``created`` time (the same call
    again, on the same machine) is kept as it is, so records exported from it still match."""
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, png)
    # (the figure named as seen from the JSON beside it: no machine path in a file one may commit;
    # the runs' own files keep the whole path, which sarl records checks and makes relative)
    runs = [{**r, "tsne_png": out.name if r["tsne_png"] else None} for r in results]
    doc: dict[str, Any] = {"runs": runs, **({"controls": controls} if controls else {})}
    write_atomic(out_json, (json.dumps(doc, indent=2, default=_json_default) + "\n").encode())
    write_atomic(out.with_suffix(".md"), numbers_markdown(results, controls or []).encode())
    if run_files:
        for r in results:
            rd = RunDir(r["run_dir"])
            record = json.loads(json.dumps(r, default=_json_default))  # (as it reads back)
            if not _same_result(rd.read_invariance(), record):
                rd.write_invariance(record)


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


def _same_result(old: dict[str, Any] | None, new: dict[str, Any]) -> bool:
    """Whether a run's invariance.json (``old``, None when absent or unreadable) holds the
    result ``new`` (as read back from JSON) but for its ``created`` time."""
    return old is not None and {**old, "created": None} == {**new, "created": None}


def _views(
    args: argparse.Namespace, run_dir: Path, agent: Any, cfg: Any, states_file: Path | None, saved: Any
) -> tuple[tuple[States, np.ndarray, np.ndarray, list[int], list[str], str], dict[str, Any], Any]:
    """``(shared, extras, saved)``: the states (``saved``'s, else collected with this run's
    policy and, with a ``states_file``, written to it), their renderings over the unseen
    backgrounds, and what the controls need (:func:`~sarl.report.tsne.control_inputs`)."""
    from sarl.envs import make_env

    env = make_env(cfg.env, "unseen", seed=args.seed)
    try:
        names = list(env.video_names) if isinstance(env, VideoCounting) else []
        env_cfg = env_as_run(cfg.env)  # as a file would hold it
        if saved is not None:
            assert states_file is not None, "saved states come from --states-file"
            _check_saved_env(states_file, saved, env_cfg, names)
            states, videos = saved.states, saved.videos
        else:
            videos = _pick_videos(env, args.videos, args.seed)
            states = collect_states(
                agent, env, args.episodes, cfg.env.frame_stack, args.max_states, not args.no_progress
            )
        obs, sid, _ = render_views(env, states, videos, not args.no_progress)
        extras = control_inputs(env, cfg.env, states, args.controls, args.seed)
        policy_run = saved.policy if saved is not None else str(run_dir)
        if states_file is not None and saved is None:
            policy_run = f"{cfg.env.task}/{cfg.method}/seed{cfg.seed}"
            saved = SavedStates(
                states, videos, [names[v] for v in videos], env_cfg, policy_run, args.episodes
            )
            save_states(states_file, saved)
        return (states, obs, sid, videos, [names[v] for v in videos], policy_run), extras, saved
    finally:
        env.close()


def run(args: argparse.Namespace) -> int:
    """Run ``sarl tsne``."""
    from sarl.build import load_agent
    from sarl.config import apply_overrides

    run_dirs, order, out, out_json = _check_args(args)
    sets = checked_env_sets(args.sets, "sarl tsne")
    loaded = []
    for d in run_dirs:
        agent, cfg = load_agent(d, device=args.device)
        loaded.append((d, agent, apply_overrides(cfg, sets)))  # the env it is measured on
    if args.states == "shared":
        envs = {json.dumps(env_as_run(cfg.env), sort_keys=True) for _, _, cfg in loaded}
        if len(envs) > 1:
            raise ValueError(
                "--states shared needs runs with the same env config (task, backgrounds, image "
                "size...); these differ. Use --states own"
            )

    panels: dict[int, Panel] = {}
    results = []
    shared: tuple[States, np.ndarray, np.ndarray, list[int], list[str], str] | None = None
    states_file = Path(args.states_file) if args.states_file is not None else None
    saved = load_states(states_file) if states_file is not None and states_file.exists() else None
    episodes = saved.episodes if saved is not None else args.episodes
    for i, (d, agent, cfg) in enumerate(loaded):
        if shared is None or args.states == "own":
            shared, extras, saved = _views(args, d, agent, cfg, states_file, saved)
        states, obs, sid, videos, video_names, policy_run = shared
        latents = encode_observations(agent.encode, obs, device=args.device)
        res = analyse_latents(latents, sid, states.true_states, states.episodes, seed=args.seed)
        if i in order:  # the embedding costs seconds per run: only for the runs drawn
            points = tsne_embed(latents, seed=args.seed, perplexity=args.perplexity)
            title = (
                f"{cfg.method} — {cfg.env.task} seed {cfg.seed}\n"
                f"invariance {res['invariance_score']:.3f}, probe R² {res['probe_r2']:.3f}"
            )
            panels[i] = Panel(title, points, states.rewards[sid], sid)
        results.append(
            {
                "run_dir": str(d),
                "task": cfg.env.task,
                "method": cfg.method,
                "seed": cfg.seed,
                **res,
                "num_states": len(states.stacks),
                "num_backgrounds": len(videos),
                "episodes": episodes,
                "split": "unseen",
                **({"env_overrides": sets} if sets else {}),
                "videos": video_names,
                "states_from": policy_run,
                **({"states_file": states_file.name} if states_file is not None else {}),
                "tsne_png": str(out.resolve()) if i in order else None,
                "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            }
        )
    if shared is None:  # (_check_args refuses an empty list of runs)
        raise ValueError("sarl tsne needs at least one run directory")
    controls = _controls(args, loaded, shared, extras) if args.controls else None
    png = tsne_png(
        [panels[i] for i in order],
        f"t-SNE of latents; each state rendered over {len(shared[3])} unseen backgrounds "
        "(grey links join renderings of one state)\ninvariance score: lower is better (0: the "
        "background does not move the latent); probe R²: higher is better",
    )
    _write_outputs(out, out_json, png, results, run_files=not args.no_run_files, controls=controls)
    for r in results:
        print(
            f"{r['run_dir']}: invariance {r['invariance_score']:.3f}, probe R^2 {r['probe_r2']:.3f} "
            f"({r['num_states']} states x {r['num_backgrounds']} backgrounds)"
        )
    for c in controls or []:
        print(f"control {c['encoder']} on {c['input']}: invariance {c['invariance_score']:.3f}, "
              f"probe R^2 {c['probe_r2']:.3f}")  # fmt: skip
    print(f"wrote {out}, {out_json} and {out.with_suffix('.md')}")
    return 0


def _controls(
    args: argparse.Namespace, loaded: list[tuple[Path, Any, Any]], shared: Any, extras: dict[str, Any]
) -> list[dict[str, Any]]:
    """The ``--controls`` rows: each encoder (the runs', and a random one with ``random``) on
    each input (the unseen views, and the masked and clean ones when asked), but the runs' own
    encoders on the unseen views (their results)."""
    import torch

    from sarl.build import build_agent

    states, obs, sid, *_ = shared
    inputs: dict[str, tuple[np.ndarray, np.ndarray]] = {"unseen": (obs, sid)}
    if "masks" in extras:
        inputs["masked"] = (masked_views(obs, sid, extras["masks"]), sid)
    if "clean" in extras:
        inputs["clean"] = (extras["clean"], np.arange(len(states.stacks)))
    # (label, run directory (None: the random encoder), encoder)
    encoders: list[tuple[str, str | None, Callable[[Any], Any]]] = [
        (f"{cfg.method} seed {cfg.seed}", str(d), agent.encode) for d, agent, cfg in loaded
    ]
    if "random" in args.controls:
        _, first, cfg = loaded[0]
        torch.manual_seed(args.seed)
        fresh = build_agent(cfg, first.obs_shape, first.action_dim, torch.device(args.device))
        encoders.append(("random", None, fresh.encode))
    rows = []
    for label, run_dir, encoder in encoders:
        for name, (views, ids) in inputs.items():
            if name == "unseen" and run_dir is not None:
                continue  # a run's own result
            latents = encode_observations(encoder, views, device=args.device)
            res = analyse_latents(latents, ids, states.true_states, states.episodes, seed=args.seed)
            rows.append({"encoder": label, "run_dir": run_dir, "input": name, **res})
    return rows


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        v = o.item()
        return None if isinstance(v, float) and not math.isfinite(v) else v
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
