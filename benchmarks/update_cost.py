"""Cost of one learner update per method: ms per update at batch 256 and 128, fp32 and fast path.

Prints one JSON line per (method, batch, precision) and a ratio to DrQ at the same batch and
precision. The methods of one (batch, precision) are timed interleaved, one update of each per
round. The buffer is a real :class:`~sarl.replay.ReplayBuffer` filled with 125-step episodes
of random 84x84 frames (what the update sees; the frames' content does not change the cost).

    python benchmarks/update_cost.py                         # all methods, both batches, both paths
    python benchmarks/update_cost.py --methods drq sar --batches 256 --precisions fast
    # a variant of a method, NAME@TAG, timed beside it with its own overrides:
    python benchmarks/update_cost.py --methods drq drq@reencode --batches 128 --precisions fast \
        --set drq@reencode:agent.actor_features=after_critic_step
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from sarl.agent import native_bf16
from sarl.allocator import minor_faults, tune_allocator
from sarl.build import build_agent
from sarl.config import AgentConfig, TrainConfig, apply_overrides
from sarl.logger import MetricMeans
from sarl.machine import cpu_model
from sarl.objectives.cf import CFPredictor
from sarl.replay import ReplayBuffer

OBS_SHAPE = (9, 84, 84)


def filled_buffer(
    action_dim: int, transitions: int = 5000, episode: int = 125, seed: int = 0
) -> ReplayBuffer:
    """A buffer holding ``transitions`` random transitions in episodes of ``episode`` steps."""
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(transitions + transitions // episode + 1, OBS_SHAPE, action_dim, 3, seed=seed)
    frames = rng.integers(0, 256, (64, *OBS_SHAPE), dtype=np.uint8)  # reused: cost is content-free
    for i in range(transitions):
        if i % episode == 0:
            buf.add_first(frames[i % 64])
        buf.add(rng.uniform(-1, 1, action_dim), float(rng.random()), frames[(i + 1) % 64], False)
    return buf


def predictor_floor(agent, batch: int) -> Callable[[], float] | None:
    """A timer of the CF predictor's hidden-to-hidden matmuls alone (forward, grad-input and
    grad-weight on ``B x S`` rows) in the run's dtype: what any exact implementation of this
    model pays on top of DrQ at this batch, with everything else free. ``None`` for methods
    without a CF predictor. Each call returns one timing in ms."""
    obj = agent.objective
    pred = getattr(obj, "predictor", None)
    if not isinstance(pred, CFPredictor):
        return None
    s = obj.options.num_theta if hasattr(obj, "options") else obj.cfg.num_theta
    hidden = [m for m in pred.rest if isinstance(m, torch.nn.Linear) and m.in_features == m.out_features]
    h = pred.state_fc.out_features
    dtype = torch.bfloat16 if agent.cfg.precision == "bf16" else torch.float32
    a = torch.randn(batch * s, h, dtype=dtype)
    g = torch.randn(batch * s, h, dtype=dtype)
    w = torch.randn(h, h, dtype=dtype)

    def three() -> float:
        t = time.perf_counter()
        for _ in hidden:
            a @ w.t()  # forward
            g @ w  # grad w.r.t. the layer's input
            g.t() @ a  # grad w.r.t. its weight
        return 1000 * (time.perf_counter() - t)

    three()
    return three


def time_methods(
    methods: list[str],
    batch: int,
    fast: bool,
    action_dim: int,
    reps: int,
    warmup: int,
    sets: list[str],
    collect: bool = False,
) -> dict[str, dict]:
    """Median wall (and CPU) time of ``reps`` updates per method after ``warmup`` ones, the
    methods interleaved: round ``r`` runs one update of every method (the order rotating) and
    times each CF predictor's floor once, so every method sees the same machine (a shared VM
    drifts by up to ~2x over minutes). With ``collect`` each round also times one update whose
    metrics go into the trainer's per-row means (:class:`sarl.logger.MetricMeans`), so the cost
    of collecting them is measured beside the bare update."""
    agents, floors = {}, {}
    buf = filled_buffer(action_dim)  # shared: its content does not change the cost
    for method in methods:
        cfg = TrainConfig(
            method=method.split("@", 1)[0],
            agent=AgentConfig(batch_size=batch, precision="auto" if fast else "fp32", channels_last=fast),
        )
        cfg = apply_overrides(cfg, [s.split(":", 1)[1] for s in sets if s.startswith(method + ":")])
        torch.manual_seed(0)
        agents[method] = build_agent(cfg, OBS_SHAPE, action_dim, torch.device("cpu"))
        floors[method] = predictor_floor(agents[method], batch)
        for _ in range(warmup):
            agents[method].update(agents[method].sample(buf))
    times = {m: [] for m in methods}
    collected = {m: [] for m in methods}
    means = {m: MetricMeans() for m in methods}
    cpu = {m: [] for m in methods}
    floor_ms = {m: [] for m in methods}
    faults = dict.fromkeys(methods, 0)
    for r in range(reps):
        k = r % len(methods)
        for method in methods[k:] + methods[:k]:
            agent = agents[method]
            b = agent.sample(buf)
            f0, t, c = minor_faults(), time.perf_counter(), time.process_time()
            agent.update(b)
            times[method].append(time.perf_counter() - t)
            cpu[method].append(time.process_time() - c)
            faults[method] += minor_faults() - f0
            if collect:
                b = agent.sample(buf)
                t = time.perf_counter()
                means[method].add(agent.update(b))
                collected[method].append(time.perf_counter() - t)
            if floors[method] is not None:
                floor_ms[method].append(floors[method]())
    return {
        m: {
            "ms_per_update": round(1000 * statistics.median(times[m]), 1),
            # CPU time of all threads: not inflated when the VM's host steals cycles
            "cpu_ms_per_update": round(1000 * statistics.median(cpu[m]), 1),
            "minor_faults_per_update": int(faults[m] / reps),
            "updates_per_step": agents[m].cfg.updates_per_step,
            "predictor_matmul_floor_ms": (round(statistics.median(floor_ms[m]), 1) if floor_ms[m] else None),
            **(
                {"ms_per_update_metrics_collected": round(1000 * statistics.median(collected[m]), 1)}
                if collect
                else {}
            ),
        }
        for m in methods
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--methods",
        nargs="+",
        default=["drq", "sar", "cresp", "curl", "dbc"],
        help="methods, or METHOD@TAG for a variant with its own --set overrides",
    )
    p.add_argument("--batches", type=int, nargs="+", default=[256, 128])
    p.add_argument("--precisions", nargs="+", default=["fp32", "fast"], choices=["fp32", "fast"])
    p.add_argument("--action-dim", type=int, default=6, help="6 = cheetah-run / hopper; 1 = cartpole")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        help="METHOD:key=value override for one method, e.g. sar:method_options.variant=reference",
    )
    p.add_argument("--no-malloc-tuning", action="store_true", help="keep glibc's default allocator settings")
    p.add_argument(
        "--collect-metrics",
        action="store_true",
        help="also time updates whose metrics are collected as the trainer does (per-row means)",
    )
    args = p.parse_args()
    tuned = False if args.no_malloc_tuning else tune_allocator()
    machine = {
        "machine": platform.node(),
        "cpu": cpu_model(),
        "threads": torch.get_num_threads(),
        "malloc_tuned": tuned,
        # "fast" is what `sarl train --fast` runs: bf16 + channels_last where the CPU has bf16
        # hardware, fp32 + channels_last where it has not (bf16_hardware false)
        "bf16_hardware": native_bf16(torch.device("cpu")),
    }
    methods = ["drq", *[m for m in args.methods if m != "drq"]] if "drq" in args.methods else args.methods
    for batch in args.batches:
        for prec in args.precisions:
            res = time_methods(
                methods,
                batch,
                prec == "fast",
                args.action_dim,
                args.reps,
                args.warmup,
                args.sets,
                collect=args.collect_metrics,
            )
            base = res["drq"]["ms_per_update"] if "drq" in res else None
            for method, r in res.items():
                ratio = r["ms_per_update"] / base if base else None
                floor = r["predictor_matmul_floor_ms"]
                # The lowest ratio an exact implementation could reach here: DrQ + the predictor's
                # matmuls, everything else of the method free.
                floor_ratio = (base + floor) / base if base and floor else None
                print(
                    json.dumps(
                        {
                            "bench": "update_cost",
                            "method": method,
                            "batch": batch,
                            "precision": prec,
                            **r,
                            "ratio_to_drq": round(ratio, 2) if ratio else None,
                            "floor_ratio_to_drq": round(floor_ratio, 2) if floor_ratio else None,
                            **machine,
                        }
                    ),
                    flush=True,
                )


if __name__ == "__main__":
    main()
