"""Training throughput: updates/s, end-to-end frames/s, peak RSS and achieved FLOP/s per path.

One JSON line per (method, batch, path, device), where ``path`` is

* ``naive``: fp32, NCHW, every network pass done separately, as the authors' code does
  (``benchmarks/naive.py``: same losses and gradients, the authors' passes) -- the baseline of
  the same run;
* ``fp32``: exact fp32 with shared encoder passes;
* ``fast``: bf16 autocast + channels_last + shared passes (CPUs with AMX, GPUs).

Each line also has ``peak_tflops``: a 2048^3 matmul in the path's precision, timed once per round
between the same updates (median), the machine's measured peak that the update's achieved FLOP/s
are set against (``share_of_peak``). End-to-end frames/s runs the
real training step (act, update(s), environment step with rendering) on a real distracted task,
after filling the buffer with ``--prefill`` random steps.

    python benchmarks/throughput.py --methods drq sar --batch 256 --paths naive fast
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode, conv_flop_count, register_flop_formula

from naive import build_naive_agent  # benchmarks/naive.py, beside this script
from sarl.agent import native_bf16
from sarl.allocator import minor_faults, tune_allocator
from sarl.build import build_agent
from sarl.config import AgentConfig, DMCEnvConfig, TrainConfig, apply_overrides
from sarl.envs import make_env
from sarl.machine import cpu_model
from sarl.replay import ReplayBuffer

#: The AgentConfig settings of each path. ``fast`` is what ``sarl train --fast`` runs: bf16 where
#: the hardware has it, fp32 elsewhere (each line's ``bf16_hardware`` says which); ``bf16`` forces
#: bf16 autocast, to see what it costs where the hardware only emulates it.
PATHS = {
    "naive": dict(precision="fp32", channels_last=False),
    "fp32": dict(precision="fp32", channels_last=False),
    "fast": dict(precision="auto", channels_last=True),
    "bf16": dict(precision="bf16", channels_last=True),
}
#: The agent builder of each path: the library's learner (shared passes), or the naive baseline.
BUILDERS = {"naive": build_naive_agent, "fp32": build_agent, "fast": build_agent, "bf16": build_agent}


if hasattr(torch.ops.mkldnn, "_convolution_pointwise"):
    # The fast path's no-grad conv+ReLU (sarl.nets) is one oneDNN op that the FLOP counter does
    # not know: count it as the convolution it is.
    @register_flop_formula(torch.ops.mkldnn._convolution_pointwise)
    def _conv_pointwise_flop(x_shape, w_shape, *args, out_shape=None, **kwargs) -> int:
        return conv_flop_count(list(x_shape), list(w_shape), list(out_shape))


def matmul_peak(device: torch.device, dtype: torch.dtype, n: int = 4096, reps: int = 5) -> float:
    """Best FLOP/s of an ``n x n`` matmul in ``dtype`` on ``device``."""
    a = torch.randn(n, n, device=device, dtype=dtype)
    b = torch.randn(n, n, device=device, dtype=dtype)
    a @ b
    best = 0.0
    for _ in range(reps):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        a @ b
        if device.type == "cuda":
            torch.cuda.synchronize()
        best = max(best, 2 * n**3 / (time.perf_counter() - t))
    return best


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def env_step(env, buf: ReplayBuffer, action: np.ndarray) -> np.ndarray:
    """Step ``env``, store the transition, reset at an episode end; returns the next observation."""
    res = env.step(action)
    buf.add(action, res.reward, res.obs, res.terminated)
    if not res.done:
        return res.obs
    obs = env.reset()
    buf.add_first(obs)
    return obs


def run_paths(
    method: str,
    batch: int,
    paths: list[str],
    device: torch.device,
    task: str,
    steps: int,
    prefill: int,
    rounds: int,
    sets: list[str],
) -> dict[str, dict]:
    """Measure every path of ``paths`` for one (method, batch), interleaved.

    One agent and one environment per path, one replay buffer filled with ``prefill`` random steps
    and shared (its content does not change the cost). The timed updates and the end-to-end steps
    go round-robin over the paths (the order rotating each round), so every path sees the same
    machine: on a shared VM the speed drifts by up to ~2x over minutes, and paths timed one after
    another would carry that drift into their ratios."""
    env_cfg = DMCEnvConfig(task=task)
    agents, envs, obs = {}, {}, {}
    for path in paths:
        cfg = TrainConfig(env=env_cfg, method=method, agent=AgentConfig(batch_size=batch, **PATHS[path]))
        cfg = apply_overrides(cfg, [s.split(":", 1)[1] for s in sets if s.startswith(method + ":")])
        envs[path] = make_env(env_cfg, "train", seed=0)
        torch.manual_seed(0)
        agents[path] = BUILDERS[path](cfg, tuple(envs[path].obs_shape), envs[path].action_dim, device)
    first = envs[paths[0]]
    buf = ReplayBuffer(
        prefill + len(paths) * (steps + 10) + 100, tuple(first.obs_shape), first.action_dim, 3, seed=0
    )
    rng = np.random.default_rng(0)
    o = first.reset()
    buf.add_first(o)
    for _ in range(prefill):  # random steps, as the seed phase of a run
        o = env_step(first, buf, rng.uniform(-1, 1, first.action_dim).astype(np.float32))
    for path in paths:
        obs[path] = envs[path].reset() if path != paths[0] else o

    def order(r: int) -> list[str]:
        k = r % len(paths)
        return paths[k:] + paths[:k]

    gflops: dict[str, float] = {}
    # -- update cost alone, and its FLOPs
    for path in paths:
        agent = agents[path]
        for _ in range(2):
            agent.update(agent.sample(buf).to(device))
        flops = FlopCounterMode(display=False)
        with flops:
            agent.update(agent.sample(buf).to(device))
        gflops[path] = flops.get_total_flops() / 1e9
    times: dict[str, list[float]] = {path: [] for path in paths}
    faults: dict[str, int] = dict.fromkeys(paths, 0)
    # the machine's peak in each precision the paths compute in (only those: a bf16 matmul on a
    # CPU without bf16 hardware runs at ~1 GFLOP/s, and one of 2048^3 would take ~15 s)
    peaks: dict[str, list[float]] = {agents[path].cfg.precision: [] for path in paths}
    dtypes = {"bf16": torch.bfloat16, "fp32": torch.float32}
    for r in range(rounds):
        # measured between the same updates (the machine's speed drifts as theirs does)
        for precision, values in peaks.items():
            values.append(matmul_peak(device, dtypes[precision], n=2048, reps=2))
        for path in order(r):
            agent = agents[path]
            b = agent.sample(buf).to(device)
            sync(device)
            f0, t = minor_faults(), time.perf_counter()
            agent.update(b)
            sync(device)
            times[path].append(time.perf_counter() - t)
            faults[path] += minor_faults() - f0

    # -- end to end: act, update(s), environment step, as the training loop does
    e2e: dict[str, float] = dict.fromkeys(paths, 0.0)
    for r in range(steps):
        for path in order(r):
            agent, env = agents[path], envs[path]
            sync(device)
            t = time.perf_counter()
            a = agent.act(obs[path])
            for _ in range(agent.cfg.updates_per_step):
                agent.update(agent.sample(buf).to(device))
            obs[path] = env_step(env, buf, a)
            sync(device)
            e2e[path] += time.perf_counter() - t
    out: dict[str, dict] = {}
    for path in paths:
        envs[path].close()
        t_update = statistics.median(times[path])
        gflop = gflops[path]
        peak = statistics.median(peaks[agents[path].cfg.precision])  # the precision it computed in
        out[path] = {
            "update_ms": round(1000 * t_update, 1),
            "updates_per_s": round(1 / t_update, 3),
            "updates_per_step": agents[path].cfg.updates_per_step,
            "frames_per_s": round(steps * envs[path].action_repeat / e2e[path], 2),
            "step_s": round(e2e[path] / steps, 3),
            "update_gflop": round(gflop, 1),
            "achieved_tflops": round(gflop / 1e3 / t_update, 3),
            "peak_tflops": round(peak / 1e12, 3),
            "share_of_peak": round(gflop * 1e9 / t_update / peak, 3),
            "minor_faults_per_update": int(faults[path] / rounds),
        }
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", nargs="+", default=["drq", "sar", "cresp", "curl", "dbc"])
    p.add_argument("--batches", type=int, nargs="+", default=[256])
    p.add_argument("--paths", nargs="+", default=["naive", "fp32", "fast"], choices=list(PATHS))
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--task", default="cheetah-run")
    p.add_argument("--steps", type=int, default=5, help="end-to-end training steps timed per path")
    p.add_argument("--rounds", type=int, default=5, help="timed updates per path (interleaved)")
    p.add_argument("--prefill", type=int, default=300)
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        help="METHOD:key=value, e.g. sar:method_options.variant=reference",
    )
    p.add_argument("--no-malloc-tuning", action="store_true")
    args = p.parse_args()
    tuned = False if args.no_malloc_tuning else tune_allocator()
    device = torch.device(args.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_model()
    machine = {
        "device": str(device),
        "device_name": name,
        "threads": torch.get_num_threads(),
        "malloc_tuned": tuned,
        "bf16_hardware": native_bf16(device),
    }
    for method in args.methods:
        for batch in args.batches:
            res = run_paths(
                method, batch, args.paths, device, args.task, args.steps, args.prefill, args.rounds, args.sets
            )
            rss = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2)
            base = res.get("naive")
            for path in args.paths:
                r = res[path]
                if base is not None:
                    r["speedup_frames_vs_naive"] = round(r["frames_per_s"] / base["frames_per_s"], 2)
                    r["speedup_update_vs_naive"] = round(base["update_ms"] / r["update_ms"], 2)
                print(
                    json.dumps(
                        {
                            "bench": "throughput",
                            "method": method,
                            "batch": batch,
                            "path": path,
                            "task": args.task,
                            **r,
                            "process_peak_rss_gb": rss,
                            **machine,
                        }
                    ),
                    flush=True,
                )


if __name__ == "__main__":
    main()
