"""Learning benchmark: train at a small budget, report eval returns on train and unseen backgrounds.

Prints ONE JSON line per (method, seed) run, plus one line for a uniformly random policy:

    python benchmarks/learn.py --methods drq sar --task cartpole-swingup --frames 40000 --fast

Each run writes a normal run directory under --runs-dir (default: a fresh temporary folder), so
its curves can be looked at with ``sarl report``.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from sarl.config import AgentConfig, EnvConfig, TrainConfig, apply_overrides, default_config
from sarl.envs import make_env
from sarl.machine import cpu_model
from sarl.rundir import RunDir
from sarl.sweep import split_set
from sarl.train import train


def random_policy_returns(env_cfg: EnvConfig, split: str, episodes: int, seed: int) -> list[float]:
    """Returns of a uniformly random policy on ``split`` backgrounds."""
    env = make_env(env_cfg, split, seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    try:
        for _ in range(episodes):
            env.reset()
            ret, done = 0.0, False
            while not done:
                res = env.step(rng.uniform(-1, 1, env.action_dim).astype(np.float32))
                ret, done = ret + res.reward, res.done
            out.append(ret)
    finally:
        env.close()
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", nargs="+", default=["drq"])
    p.add_argument("--task", default="cartpole-swingup")
    p.add_argument("--frames", type=int, default=40_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[1])
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--eval-every", type=int, default=20_000)
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--fast", action="store_true", help="bf16 autocast + channels_last")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--runs-dir", type=Path, default=None)
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        help="key=value for every run, or METHOD:key=value for one method's runs",
    )
    p.add_argument("--random-episodes", type=int, default=5)
    args = p.parse_args()

    runs_dir = args.runs_dir or Path(tempfile.mkdtemp(prefix="sarl-learn-"))
    machine = {
        "machine": platform.node(),
        "cpu": cpu_model(),
        "cpu_threads": args.threads or torch.get_num_threads(),
        "device": "cuda" if torch.cuda.is_available() else "cpu",
    }
    # The environment every run gets (--set env.* included): the random baseline plays it too.
    env_cfg = apply_overrides(
        default_config(args.task),
        [kv for m, kv in map(split_set, args.sets) if m is None],
    ).env
    sets = {"train": "train", "unseen": "unseen"} if env_cfg.distracting else {"clean": "train"}
    if args.random_episodes:
        rand = {
            name: random_policy_returns(env_cfg, split, args.random_episodes, 1234)
            for name, split in sets.items()
        }
        print(
            json.dumps(
                {
                    "bench": "learn",
                    "method": "random",
                    "task": args.task,
                    **{f"{s}_return": float(np.mean(v)) for s, v in rand.items()},
                    **machine,
                }
            ),
            flush=True,
        )
    for method in args.methods:
        for seed in args.seeds:
            cfg = TrainConfig(
                env=env_cfg,
                method=method,
                seed=seed,
                frames=args.frames,
                agent=AgentConfig(
                    batch_size=args.batch_size,
                    precision="bf16" if args.fast else "fp32",
                    channels_last=args.fast,
                ),
                eval_every_frames=args.eval_every,
                eval_episodes=args.eval_episodes,
                checkpoint_every_frames=10**9,
                save_video=False,
                num_threads=args.threads,
            )
            mine = [kv for m, kv in map(split_set, args.sets) if m is None or m == method]
            cfg = apply_overrides(cfg, mine)
            run_dir = runs_dir / args.task / method / f"seed{seed}"
            t0 = time.time()
            summary = train(cfg, run_dir)
            evals: dict[str, dict[int, list[float]]] = {}
            import csv

            if RunDir(run_dir).eval_csv.exists():  # none with eval_episodes=0
                with RunDir(run_dir).eval_csv.open() as f:
                    for row in csv.DictReader(f):
                        by_frame = evals.setdefault(row["background"], {})
                        by_frame.setdefault(int(row["frame"]), []).append(float(row["return"]))
            out = {
                "bench": "learn",
                "method": method,
                "task": args.task,
                "seed": seed,
                "frames": summary["frames"],
                "batch_size": args.batch_size,
                "fast": args.fast,
                "wall_s": round(time.time() - t0, 1),
                "fps": round(summary["process_frames_per_s"], 1),
                "run_dir": str(run_dir),
            }
            for bg, by_frame in evals.items():
                means = {f: float(np.mean(v)) for f, v in sorted(by_frame.items())}
                out[f"{bg}_return"] = means[max(means)]
                out[f"{bg}_curve"] = means
            out.update(machine)
            print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
