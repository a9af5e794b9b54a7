"""``sarl eval RUN_DIR``: evaluate a trained agent, under the run's distraction or any other.

The agent (the newest checkpoint, one at a given agent step, or the final weights a records
folder keeps: ``--checkpoint``) plays ``--episodes`` episodes on the ``--split`` (``train`` or
``unseen`` backgrounds) of the run's environment, changed by ``--set env.FIELD=VALUE``: another
background source or folder, the other compositing, camera and colour distractions, no background
at all (``env.backgrounds=none``). What would change the agent itself (the task, image size, frame
stack, action repeat) is refused. Each call writes one JSON, named by its condition and a time
stamp, never over another, under ``--out`` (default ``RUN_DIR/evals/``, where ``sarl report``
tabulates a run's scores over the conditions it was evaluated on). A records folder (``sarl
records``: final weights, no checkpoints) is a record to keep as it is: its evaluations need
``--out``.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import re
from pathlib import Path

import numpy as np

#: Env fields an evaluation may not change: the agent's networks and inputs depend on them.
AGENT_FIELDS: tuple[str, ...] = ("task", "image_size", "frame_stack", "action_repeat")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``sarl eval``."""
    p.add_argument("run_dir", type=Path, help="a run directory written by sarl train, or its records")
    p.add_argument(
        "--split",
        choices=["train", "unseen"],
        default=None,
        help="the backgrounds played on: the run's training ones or the unseen ones (default unseen)",
    )
    p.add_argument(
        "--backgrounds",
        dest="split_alias",
        choices=["train", "unseen"],
        default=None,
        help="deprecated alias of --split (in sarl train, --backgrounds is the background source)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder of the evaluation's JSON (and video); default RUN_DIR/evals, refused for a "
        "records folder, which stays as sarl records wrote it",
    )
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="env.FIELD=VALUE",
        help="evaluate under another distraction, e.g. env.compositing=paste, env.camera_distraction=0.5, "
        "env.backgrounds=davis --set env.video_dir=DIR, env.backgrounds=none (repeatable)",
    )
    p.add_argument(
        "--checkpoint",
        default="auto",
        help="auto (the newest checkpoint, else the records' weights.safetensors; default), weights, "
        "or the agent step of a checkpoint the run keeps",
    )
    p.add_argument("--video", action="store_true", help="save the first episode as mp4")
    p.add_argument("--seed", type=int, default=None, help="environment seed (default: run seed + 30000)")
    p.add_argument("--device", default="cpu")


def condition_of(split: str, sets: list[str]) -> str:
    """A file-name-safe name of an evaluation condition: the split, then each override
    (``unseen``, ``unseen+compositing=paste+camera_distraction=0.5``)."""
    parts = [split] + [s.removeprefix("env.") for s in sets]
    return re.sub(r"[^A-Za-z0-9_.=+-]", "_", "+".join(parts))


def checked_env_sets(sets: list[str], command: str = "sarl eval") -> list[str]:
    """``sets`` sorted, after checking that each is an ``env.FIELD=VALUE`` that leaves the agent's
    inputs (:data:`AGENT_FIELDS`) as the run's."""
    for item in sets:
        key = item.split("=", 1)[0]
        if not key.startswith("env.") or "=" not in item:
            raise ValueError(
                f"--set {item!r}: {command} changes only the environment (env.FIELD=VALUE, e.g. "
                "env.compositing=paste); the agent is the run's"
            )
        if key.removeprefix("env.") in AGENT_FIELDS:
            raise ValueError(
                f"--set {item!r} would change the agent's inputs ({', '.join(AGENT_FIELDS)} are "
                "the run's): change the distraction instead, or train a new run"
            )
    return sorted(sets)


def _checkpoint(value: str) -> str | int:
    if value in ("auto", "weights"):
        return value
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"--checkpoint {value!r}: use auto, weights or an agent step (an integer)") from None


def is_records(run_dir: Path) -> bool:
    """Whether ``run_dir`` is a records folder (``sarl records``): the final weights and no
    checkpoint, as committed under ``results/``."""
    from sarl.rundir import WEIGHTS, RunDir

    ckpts = RunDir(run_dir).checkpoints
    return (run_dir / WEIGHTS).is_file() and not (ckpts.is_dir() and any(ckpts.iterdir()))


def _split(args: argparse.Namespace) -> str:
    """The split ``--split`` or its deprecated alias ``--backgrounds`` names (a warning line for
    the alias)."""
    import sys

    if args.split_alias is not None:
        print(
            "sarl eval: warning: --backgrounds is deprecated: use --split "
            f"{args.split_alias} (--backgrounds is the background source in sarl train)",
            file=sys.stderr,
        )
        if args.split is not None and args.split != args.split_alias:
            raise ValueError(
                f"--split {args.split} and --backgrounds {args.split_alias} disagree: give --split only"
            )
    return args.split or args.split_alias or "unseen"


def run(args: argparse.Namespace) -> int:
    """Evaluate; prints a JSON line and writes it under ``--out`` (default RUN_DIR/evals/),
    never overwriting. Every argument is checked before the learner is imported."""
    from sarl.config import apply_overrides
    from sarl.rundir import RunDir, write_json

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    split = _split(args)
    sets = checked_env_sets(args.sets)
    source = _checkpoint(args.checkpoint)
    run_dir = Path(args.run_dir)
    if args.out is None and is_records(run_dir):
        raise ValueError(
            f"{run_dir} is a records folder (final weights, no checkpoints): it stays as sarl "
            "records wrote it; pass --out DIR for the evaluation's files"
        )
    apply_overrides(RunDir(run_dir).read_config(), sets)  # (checked before the agent loads)
    from sarl.build import load_agent
    from sarl.envs import make_env
    from sarl.evaluation import evaluate

    agent, cfg = load_agent(run_dir, device=args.device, prefer=source)
    cfg = apply_overrides(cfg, sets)  # validated as any config, before anything is written
    seed = cfg.seed + 30_000 if args.seed is None else args.seed
    env = make_env(cfg.env, split, seed=seed)
    condition = condition_of(split, sets)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    out_dir = RunDir(run_dir).evals if args.out is None else args.out
    out_dir.mkdir(parents=args.out is not None, exist_ok=True)
    video = out_dir / f"{condition}_{stamp}.mp4" if args.video else None
    try:
        rows = evaluate(agent, env, args.episodes, video)
    finally:
        env.close()
    returns = [r["return"] for r in rows]
    result = {
        "run_dir": str(run_dir),
        "split": split,
        "condition": condition,
        "env_overrides": sets,
        "checkpoint": source,
        "episodes": rows,
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "updates": agent.num_updates,
        "seed": seed,
        "video": str(video) if video else None,
    }
    write_json(out_dir / f"{condition}_{stamp}.json", result)
    print(json.dumps({k: v for k, v in result.items() if k != "episodes"}))
    return 0
