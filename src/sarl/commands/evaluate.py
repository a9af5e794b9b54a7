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
import json
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from sarl.commands.arguments import add_threads, limit_threads
from sarl.evaluation import EVAL_COMMAND_SEED_OFFSET

if TYPE_CHECKING:
    from sarl.envs.base import Split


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
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help=f"environment seed (default: run seed + {EVAL_COMMAND_SEED_OFFSET})",
    )
    p.add_argument("--device", default="cpu")
    add_threads(p)


def _checkpoint(value: str) -> Literal["auto", "weights"] | int:
    if value == "auto":
        return "auto"
    if value == "weights":
        return "weights"
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"--checkpoint {value!r}: use auto, weights or an agent step (an integer)") from None


def _split(args: argparse.Namespace) -> Split:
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
    """Evaluate (:func:`sarl.evaluation.evaluate_run`); prints a JSON line of the result, which
    is written under ``--out`` (default RUN_DIR/evals/), never overwriting."""
    from sarl.evaluation import evaluate_run

    limit_threads(args.threads)
    result = evaluate_run(
        args.run_dir,
        split=_split(args),
        sets=args.sets,
        checkpoint=_checkpoint(args.checkpoint),
        episodes=args.episodes,
        seed=args.seed,
        video=args.video,
        out=args.out,
        device=args.device,
    )
    print(json.dumps({k: v for k, v in result.items() if k != "episodes"}))
    return 0
