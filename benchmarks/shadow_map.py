"""MuJoCo's shadow map: do smaller maps render the same pixels as dm_control's 2048, and what do
they cost?

Per task: ``--states`` states of random-action episodes (every 7th agent step), each rendered at
``--image-size`` over the first frame of the first built-in training video in the skybox, by one
env per shadow-map size (the model's ``vis.quality.shadowsize`` set before the camera makes the
rendering context); per size, how many states render differently from the 2048 map and the
largest difference (0-255). Then the process CPU time per render, one state rendered
``--rounds`` x 10 times per size, the sizes interleaved. One JSON line per task.

Usage: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/shadow_map.py [--tasks a-b ...]
[--sizes 2048 1024 512 256] [--states 30]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from sarl.config import PAPER_TASKS, DMCEnvConfig
from sarl.envs.dmc import DMCEnv
from sarl.envs.rendering import ensure_gl_backend
from sarl.machine import cpu_model

#: dm_control's models' shadow map (``<quality shadowsize="2048"/>``), the reference.
REFERENCE = 2048


def env_with_shadow_map(cfg: DMCEnvConfig, size: int, seed: int = 0) -> DMCEnv:
    """A train env whose renders use a ``size`` x ``size`` shadow map."""
    from dm_control import suite

    load = suite.load

    def load_with(*args, **kwargs):
        task = load(*args, **kwargs)
        task.physics.model.vis.quality.shadowsize = size
        return task

    suite.load = load_with
    try:
        return DMCEnv(cfg, "train", seed)
    finally:
        suite.load = load


def episode_states(task: str, n: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` physics states, every 7th agent step of random-action episodes."""
    env = DMCEnv(DMCEnvConfig(task=task, backgrounds="none", render_quality="draft"), "train", seed)
    rng = np.random.default_rng(seed)
    states: list[np.ndarray] = []
    env.reset()
    k = 0
    while len(states) < n:
        step = env.step(rng.uniform(-1, 1, env.action_dim).astype(np.float32))
        k += 1
        if k % 7 == 0:
            states.append(env.physics_state())
        if step.done:
            env.reset()
    env.close()
    return states


def bench(task: str, sizes: list[int], states: int, image_size: int, rounds: int) -> dict:
    cfg = DMCEnvConfig(task=task, image_size=image_size)
    envs = {size: env_with_shadow_map(cfg, size) for size in sorted({REFERENCE, *sizes}, reverse=True)}
    try:
        renders = {}
        chosen = episode_states(task, states)
        for size, env in envs.items():
            env.reset()
            sim = env.simulator
            images = []
            for state in chosen:
                sim.physics.set_state(state)
                sim.physics.forward()
                images.append(sim._render_frame(0, 0))
            renders[size] = np.stack(images).astype(int)
        ref = renders[REFERENCE]
        cpu = dict.fromkeys(envs, 0.0)
        for _ in range(rounds):
            for size, env in envs.items():
                sim = env.simulator
                c0 = time.process_time()
                for _ in range(10):
                    sim._camera.render()
                cpu[size] += time.process_time() - c0
        rows = {}
        for size in envs:
            diff = np.abs(renders[size] - ref).reshape(states, -1)
            rows[size] = {
                "states_differing": int(np.any(diff > 0, axis=1).sum()),
                "max_diff": int(diff.max()),
                "cpu_ms_per_render": round(1e3 * cpu[size] / (10 * rounds), 2),
            }
    finally:
        for env in envs.values():
            env.close()
    return {"task": task, "image_size": image_size, "states": states, "sizes": rows}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=list(PAPER_TASKS))
    p.add_argument("--sizes", nargs="+", type=int, default=[REFERENCE, 1024, 512, 256])
    p.add_argument("--states", type=int, default=30)
    p.add_argument("--image-size", type=int, default=84)
    p.add_argument("--rounds", type=int, default=6)
    args = p.parse_args()
    machine = {"cpu": cpu_model(), "gl_backend": ensure_gl_backend()}
    for task in args.tasks:
        row = bench(task, args.sizes, args.states, args.image_size, args.rounds)
        row["machine"] = machine
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
