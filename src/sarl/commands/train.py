"""``sarl train``: train one agent into a run directory."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sarl.config import EnvConfig, TrainConfig, apply_overrides, default_config


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``sarl train``."""
    p.add_argument("--task", default=EnvConfig.task, help="dm_control task (domain-task) or 'driving'")
    p.add_argument("--method", default=TrainConfig.method, help="sar | drq | curl | cresp | dbc")
    p.add_argument("--variant", default=None, help="SAR variant: paper (default) or reference")
    p.add_argument("--seed", type=int, default=TrainConfig.seed)
    p.add_argument("--frames", type=int, default=None, help="environment frames (default 500000)")
    p.add_argument("--backgrounds", default=None, help="builtin | davis | folder | none")
    p.add_argument("--video-dir", default=None, help="DAVIS root or video folder")
    p.add_argument("--device", default=None, help="auto | cpu | cuda | cuda:N")
    p.add_argument("--fast", action="store_true",
                   help="CPU/GPU fast path: bf16 autocast + channels_last (fp32 is the exact default)")
    p.add_argument("--run-dir", type=Path, default=None,
                   help="run directory (default runs/<task>/<method>/seed<seed>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its checkpoint")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config field, e.g. agent.batch_size=128, eval_episodes=5, "
                        "method_options.num_theta=128 (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The TrainConfig the arguments describe (a stored one when resuming)."""
    if args.resume:
        if args.run_dir is None:
            raise ValueError("--resume needs --run-dir RUN_DIR")
        from sarl.train import read_config

        cfg = read_config(args.run_dir)
        sets = list(args.sets)
        if args.frames is not None:
            sets.append(f"frames={args.frames}")
        if args.device is not None:
            sets.append(f"device={json.dumps(args.device)}")
        if args.no_progress:
            sets.append("progress=false")
        return apply_overrides(cfg, sets)
    cfg = default_config(args.task, args.method, args.seed)
    sets = []
    if args.frames is not None:
        sets.append(f"frames={args.frames}")
    if args.variant is not None:
        sets.append(f"method_options.variant={json.dumps(args.variant)}")
    if args.backgrounds is not None:
        sets.append(f"env.backgrounds={json.dumps(args.backgrounds)}")
    if args.video_dir is not None:
        sets.append(f"env.video_dir={json.dumps(args.video_dir)}")
    if args.device is not None:
        sets.append(f"device={json.dumps(args.device)}")
    if args.fast:
        sets += ["agent.precision=\"bf16\"", "agent.channels_last=true"]
    if args.no_progress:
        sets.append("progress=false")
    return apply_overrides(cfg, sets + list(args.sets))


def run(args: argparse.Namespace) -> int:
    """Train; prints the summary JSON."""
    from sarl.envs import make_env  # noqa: F401  (fail early on a broken GL set-up)
    from sarl.objectives.base import available_methods
    from sarl.train import train

    cfg = config_from_args(args)
    if cfg.method not in available_methods():
        raise ValueError(f"unknown method {cfg.method!r}; valid methods: {available_methods()}")
    run_dir = args.run_dir or Path("runs") / cfg.env.task / cfg.method / f"seed{cfg.seed}"
    summary = train(cfg, run_dir, resume=args.resume)
    print(json.dumps(summary))
    return 0
