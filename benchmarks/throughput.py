"""Training throughput: updates/s, end-to-end frames/s, peak RSS and achieved FLOP/s per path.

One JSON line per (method, batch, path, device), where ``path`` is

* ``naive``: fp32, NCHW, every network pass done separately (``share_encoder_passes=False``), as
  the authors' code does -- the baseline of the same run;
* ``fp32``: exact fp32 with shared encoder passes;
* ``fast``: bf16 autocast + channels_last + shared passes (CPUs with AMX, GPUs).

plus one ``peak`` line: a large bf16 and fp32 matmul timed in the same process, the machine's
measured peak that the updates' achieved FLOP/s are set against. End-to-end frames/s runs the
real training step (act, update(s), environment step with rendering) on a real distracted task,
after filling the buffer with ``--prefill`` random steps.

    python benchmarks/throughput.py --methods drq sar --batch 256 --paths naive fast
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from sarl.allocator import minor_faults, tune_allocator
from sarl.config import AgentConfig, EnvConfig, TrainConfig, apply_overrides
from sarl.envs import make_env
from sarl.replay import ReplayBuffer
from sarl.train import build_agent

PATHS = {
    "naive": dict(precision="fp32", channels_last=False, share_encoder_passes=False),
    "fp32": dict(precision="fp32", channels_last=False, share_encoder_passes=True),
    "fast": dict(precision="bf16", channels_last=True, share_encoder_passes=True),
}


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


def run_one(method: str, batch: int, path: str, device: torch.device, task: str, steps: int,
            prefill: int, sets: list[str]) -> dict:
    env_cfg = EnvConfig(task=task)
    cfg = TrainConfig(env=env_cfg, method=method, agent=AgentConfig(batch_size=batch, **PATHS[path]))
    cfg = apply_overrides(cfg, [s.split(":", 1)[1] for s in sets if s.startswith(method + ":")])
    env = make_env(env_cfg, "train", seed=0)
    torch.manual_seed(0)
    agent = build_agent(cfg, tuple(env.obs_shape), env.action_dim, device)
    buf = ReplayBuffer(prefill + steps + 100, tuple(env.obs_shape), env.action_dim, 3, seed=0)
    rng = np.random.default_rng(0)
    obs = env.reset()
    buf.add_first(obs)
    for _ in range(prefill):  # random steps, as the seed phase of a run
        obs = env_step(env, buf, rng.uniform(-1, 1, env.action_dim).astype(np.float32))
    ups = agent.cfg.updates_per_step

    def sample():
        return agent.sample(buf).to(device)

    # -- update cost alone, and its FLOPs
    for _ in range(2):
        agent.update(sample())
    sync(device)
    flops = FlopCounterMode(display=False)
    with flops:
        agent.update(sample())
    update_flops = flops.get_total_flops()
    times, f0 = [], minor_faults()
    for _ in range(3):
        b = sample()
        sync(device)
        t = time.perf_counter()
        agent.update(b)
        sync(device)
        times.append(time.perf_counter() - t)
    t_update = statistics.median(times)
    faults = (minor_faults() - f0) / 3

    # -- end to end: act, update(s), environment step, as the training loop does
    t = time.perf_counter()
    for _ in range(steps):
        a = agent.act(obs)
        for _ in range(ups):
            agent.update(sample())
        obs = env_step(env, buf, a)
    sync(device)
    t_e2e = time.perf_counter() - t
    env.close()
    return {
        "update_ms": round(1000 * t_update, 1), "updates_per_s": round(1 / t_update, 3),
        "updates_per_step": ups, "frames_per_s": round(steps * env.action_repeat / t_e2e, 2),
        "step_s": round(t_e2e / steps, 3), "update_gflop": round(update_flops / 1e9, 1),
        "achieved_tflops": round(update_flops / t_update / 1e12, 3), "minor_faults_per_update": int(faults),
        "peak_rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", nargs="+", default=["drq", "sar", "cresp", "curl", "dbc"])
    p.add_argument("--batches", type=int, nargs="+", default=[256])
    p.add_argument("--paths", nargs="+", default=["naive", "fp32", "fast"], choices=list(PATHS))
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--task", default="cheetah-run")
    p.add_argument("--steps", type=int, default=5, help="end-to-end training steps timed")
    p.add_argument("--prefill", type=int, default=300)
    p.add_argument("--set", dest="sets", action="append", default=[],
                   help="METHOD:key=value, e.g. sar:method_options.variant=reference")
    p.add_argument("--no-malloc-tuning", action="store_true")
    args = p.parse_args()
    tuned = False if args.no_malloc_tuning else tune_allocator()
    device = torch.device(args.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu"
    machine = {"device": str(device), "device_name": name, "threads": torch.get_num_threads(),
               "malloc_tuned": tuned}
    peak = {"bf16": matmul_peak(device, torch.bfloat16), "fp32": matmul_peak(device, torch.float32)}
    print(json.dumps({"bench": "throughput", "peak_tflops_bf16": round(peak["bf16"] / 1e12, 3),
                      "peak_tflops_fp32": round(peak["fp32"] / 1e12, 3), **machine}), flush=True)
    for method in args.methods:
        for batch in args.batches:
            base = None
            for path in args.paths:
                r = run_one(method, batch, path, device, args.task, args.steps, args.prefill, args.sets)
                pk = peak["bf16" if PATHS[path]["precision"] == "bf16" else "fp32"]
                r["share_of_peak"] = round(r["achieved_tflops"] * 1e12 / pk, 3)
                if path == "naive":
                    base = r
                if base is not None:
                    r["speedup_frames_vs_naive"] = round(r["frames_per_s"] / base["frames_per_s"], 2)
                    r["speedup_update_vs_naive"] = round(base["update_ms"] / r["update_ms"], 2)
                print(json.dumps({"bench": "throughput", "method": method, "batch": batch, "path": path,
                                  "task": args.task, **r, **machine}), flush=True)


if __name__ == "__main__":
    main()
