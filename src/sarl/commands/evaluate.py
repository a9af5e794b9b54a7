"""``sarl eval RUN_DIR``: evaluate a run's latest checkpoint."""

from __future__ import annotations

import argparse
import datetime as _dt
import json
from pathlib import Path

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``sarl eval``."""
    p.add_argument("run_dir", type=Path, help="a run directory written by sarl train")
    p.add_argument("--backgrounds", choices=["train", "unseen"], default="unseen")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--video", action="store_true", help="save the first episode as mp4")
    p.add_argument("--seed", type=int, default=None, help="environment seed (default: run seed + 30000)")
    p.add_argument("--device", default="cpu")


def run(args: argparse.Namespace) -> int:
    """Evaluate; prints a JSON line and writes it under RUN_DIR/evals/ (never overwriting)."""
    from sarl.envs import make_env
    from sarl.rundir import EVALS, write_json
    from sarl.train import evaluate, load_agent

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    agent, cfg = load_agent(args.run_dir, device=args.device)
    seed = cfg.seed + 30_000 if args.seed is None else args.seed
    env = make_env(cfg.env, args.backgrounds, seed=seed)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    out_dir = args.run_dir / EVALS
    out_dir.mkdir(exist_ok=True)
    video = out_dir / f"{args.backgrounds}_{stamp}.mp4" if args.video else None
    try:
        rows = evaluate(agent, env, args.episodes, video)
    finally:
        env.close()
    returns = [r["return"] for r in rows]
    result = {
        "run_dir": str(args.run_dir),
        "backgrounds": args.backgrounds,
        "episodes": rows,
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "updates": agent.num_updates,
        "seed": seed,
        "video": str(video) if video else None,
    }
    write_json(out_dir / f"{args.backgrounds}_{stamp}.json", result)
    print(json.dumps({k: v for k, v in result.items() if k != "episodes"}))
    return 0
