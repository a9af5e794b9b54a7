"""Stable-Baselines3's SAC with its CNN policy on a sarl Gymnasium id, SAR as an auxiliary loss
on the critic's features extractor (docs/own_agent.md, "Stable-Baselines3").

Run: ``python examples/sb3_sar.py`` (a small budget: 300 agent steps at 48 px, about a minute
on 2 CPU cores); ``--steps``, ``--task``, ``--image-size`` and ``--save`` change it. Prints one
JSON line: SAC's and SAR's update counts, SAR's last metrics, the model's path if saved.
Needs the ``sb3`` extra (``pip install 'sarl[sb3]'``).
"""

from __future__ import annotations

import argparse
import json

import gymnasium
import torch

import sarl  # noqa: F401  (registers the sarl/<task>-v0 ids)
from sarl.integrations.sb3 import SARSAC


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="cartpole-swingup", help="domain-task of the sarl/<task>-v0 id")
    p.add_argument("--steps", type=int, default=300, help="agent steps to train for")
    p.add_argument("--learning-starts", type=int, default=100, help="random steps before updates")
    p.add_argument("--image-size", type=int, default=48, help="pixels (SB3's NatureCNN needs >= 36)")
    p.add_argument("--save", default=None, help="write the model (SAC + SAR) to this .zip")
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    env = gymnasium.make(
        f"sarl/{args.task}-v0", image_size=args.image_size, render_quality="draft", backgrounds="builtin"
    )
    model = SARSAC(
        "CnnPolicy",
        env,
        buffer_size=10_000,
        learning_starts=args.learning_starts,
        batch_size=32,
        seed=0,
        sar_options={"hidden_dim": 128, "num_theta": 64},  # small widths: seconds, not hours
        policy_kwargs={"net_arch": [64, 64], "features_extractor_kwargs": {"features_dim": 50}},
    )
    model.learn(total_timesteps=args.steps)
    out = {
        "task": args.task,
        "sac_updates": int(model._n_updates),
        "sar_updates": int(model.sar_updates),
        "sar": {k: round(v, 4) for k, v in model.sar_metrics.items()},
    }
    if args.save:
        model.save(args.save)
        out["saved"] = args.save
    env.close()
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
