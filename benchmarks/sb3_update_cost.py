"""Cost of SAR inside Stable-Baselines3's SAC: wall time of one SAC gradient step (``train(1,
batch)``) of SB3's ``SAC`` and of :class:`sarl.integrations.sb3.SARSAC`, same CNN policy, same
buffer contents, measured interleaved (the two alternate round by round, the order flipping each
round, so drifts in the machine's load hit both alike).

Both buffers hold the same random 84-px frame stacks in episodes of 125 steps (the cost does not
depend on the pixels). Prints one JSON line: median and quartiles of ms per update for each, the
ratio of the medians, the settings, the CPU model and the torch thread count.

Run: ``python benchmarks/sb3_update_cost.py`` (defaults: 84 px, batch 128, SAR's paper options
with ``num_theta=128``; about 2 minutes on 2 cores). Needs the ``sb3`` extra.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger

from sarl.integrations.sb3 import SARSAC


class _Spaces(gymnasium.Env):
    """Only the spaces: the benchmark fills the buffers itself and never steps an env."""

    def __init__(self, size: int, action_dim: int) -> None:
        self.observation_space = spaces.Box(0, 255, (9, size, size), np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, (action_dim,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):  # pragma: no cover
        return self.observation_space.sample(), {}

    def step(self, action):  # pragma: no cover
        return self.observation_space.sample(), 0.0, False, False, {}


def cpu_model() -> str:
    """``lscpu``'s model name (``/proc/cpuinfo``), or the platform's processor string."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def fill(model: SAC, transitions: int, episode: int, seed: int) -> None:
    """``transitions`` random frame stacks, an episode end every ``episode`` steps."""
    rng = np.random.default_rng(seed)
    shape = model.observation_space.shape
    a = model.action_space.shape[0]
    for t in range(transitions):
        obs = rng.integers(0, 256, (1, *shape), dtype=np.uint8)
        nxt = rng.integers(0, 256, (1, *shape), dtype=np.uint8)
        done = np.array([(t + 1) % episode == 0])
        model.replay_buffer.add(obs, nxt, rng.uniform(-1, 1, (1, a)), rng.uniform(0, 1, 1), done, [{}])


def measure(args: argparse.Namespace) -> dict[str, Any]:
    torch.set_num_threads(args.threads)
    env = _Spaces(args.image_size, args.action_dim)
    common = dict(buffer_size=args.transitions + 10, batch_size=args.batch, seed=0, device="cpu")
    models = {
        "sac": SAC("CnnPolicy", env, **common),
        "sar": SARSAC("CnnPolicy", env, sar_options={"num_theta": args.num_theta}, **common),
    }
    for m in models.values():
        m.set_logger(Logger(folder=None, output_formats=[]))
        fill(m, args.transitions, 125, seed=1)
        m.train(gradient_steps=1, batch_size=args.batch)  # warm-up
    times: dict[str, list[float]] = {k: [] for k in models}
    for r in range(args.rounds):
        order = list(models) if r % 2 == 0 else list(models)[::-1]
        for name in order:
            t0 = time.perf_counter()
            models[name].train(gradient_steps=args.updates, batch_size=args.batch)
            times[name].append(1000.0 * (time.perf_counter() - t0) / args.updates)

    def stats(xs: list[float]) -> dict[str, float]:
        q = np.percentile(xs, [25, 50, 75])
        return {"p25_ms": round(q[0], 1), "median_ms": round(q[1], 1), "p75_ms": round(q[2], 1)}

    sac, sar = stats(times["sac"]), stats(times["sar"])
    return {
        "benchmark": "sb3_update_cost",
        "sac": sac,
        "sac_with_sar": sar,
        "ratio_median": round(statistics.median(times["sar"]) / statistics.median(times["sac"]), 2),
        "settings": {
            "image_size": args.image_size,
            "frame_stack": 3,
            "batch": args.batch,
            "sar_options": {"num_theta": args.num_theta},
            "rounds": args.rounds,
            "updates_per_round": args.updates,
            "policy": "SB3 CnnPolicy defaults (NatureCNN 512 features, net_arch [256, 256])",
        },
        "cpu": cpu_model(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--image-size", type=int, default=84)
    p.add_argument("--action-dim", type=int, default=1)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--num-theta", type=int, default=128)
    p.add_argument("--transitions", type=int, default=1000)
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--updates", type=int, default=3, help="updates per round and model")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    out = measure(p.parse_args(argv))
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
