"""Agent steps per second: distracted sarl env vs plain dm_control rendering.

For each task, five loops run interleaved in short chunks (so load from other processes hits
all of them alike), each with the task's action repeat and ONE render per agent step, same image
size and camera:

* ``plain``: ``dm_control.suite`` env, ``physics.render(S, S, camera_id)`` after the repeat (what
  a DrQ-style wrapper does when it renders once per agent step);
* ``none``: ``sarl`` DMCEnv with ``backgrounds="none"`` (persistent camera, frame stacking);
* ``skybox`` (the default, reported as ``distracted``): built-in video backgrounds in the skybox
  texture, one upload per agent step;
* ``paste``: the same videos pasted by segmentation (one segmentation pass per agent step);
* ``draft``: ``skybox`` at ``render_quality="draft"`` (no shadows, no reflections).

Episode resets are excluded from the timings. Prints one JSON line per task with wall-clock
steps/s and ``overhead = skybox_time / plain_time - 1`` (``overhead_paste`` for the paste; also
against ``none``), and the same ratios on process CPU time (``overhead_cpu``), which other
processes on a shared machine disturb far less than wall time. ``draft_speedup_cpu`` is the CPU
time of ``skybox`` over ``draft``. ``texture_mb_per_video`` is what one 80-frame built-in video
takes in the skybox's texture format (``skybox_size`` squared, RGB), ``paste_mb_per_video`` at
the image size.

Usage: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/env_fps.py [--tasks a-b c-d] [--steps 200]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from sarl.config import ACTION_REPEAT, DMCEnvConfig, EnvConfig
from sarl.envs.dmc import DMCEnv, camera_id_for
from sarl.envs.rendering import ensure_gl_backend
from sarl.machine import cpu_model

DEFAULT_TASKS = list(ACTION_REPEAT)  # the paper's six + walker-walk, finger-spin


class _Plain:
    """dm_control env rendering once per agent step via ``physics.render``."""

    def __init__(self, task: str, size: int, repeat: int, seed: int) -> None:
        from dm_control import suite

        domain, name = task.split("-", 1)
        self.env = suite.load(domain, name, task_kwargs={"random": seed})
        self.size, self.repeat, self.cam = size, repeat, camera_id_for(domain)
        self.action_dim = self.env.action_spec().shape[0]

    def reset(self) -> None:
        self.env.reset()
        self.env.physics.render(self.size, self.size, camera_id=self.cam)

    def step(self, a: np.ndarray) -> bool:
        for _ in range(self.repeat):
            ts = self.env.step(a)
            if ts.last():
                break
        self.env.physics.render(self.size, self.size, camera_id=self.cam)
        return ts.last()


class _Sarl:
    def __init__(self, cfg: EnvConfig, seed: int) -> None:
        self.env = DMCEnv(cfg, "train", seed)
        self.action_dim = self.env.action_dim

    def reset(self) -> None:
        self.env.reset()

    def step(self, a: np.ndarray) -> bool:
        return self.env.step(a).done


def _gl_renderer() -> str:
    """The OpenGL renderer string (e.g. 'llvmpipe (LLVM 15.0.6, 256 bits)'), best effort."""
    try:
        from dm_control import suite
        from OpenGL import GL

        env = suite.load("cartpole", "swingup")
        env.physics.render(8, 8)
        with env.physics.contexts.gl.make_current() as ctx:
            name = ctx.call(GL.glGetString, GL.GL_RENDERER)
        return name.decode() if isinstance(name, bytes) else str(name)
    except Exception as exc:  # informational only
        return f"unknown ({type(exc).__name__})"


def bench(task: str, steps: int, size: int, chunk: int, seed: int) -> dict:
    repeat = ACTION_REPEAT.get(task, 4)
    cfg = DMCEnvConfig(task=task, image_size=size)
    loops = {
        "plain": _Plain(task, size, repeat, seed),
        "none": _Sarl(DMCEnvConfig(task=task, image_size=size, backgrounds="none"), seed),
        "skybox": _Sarl(cfg, seed),
        "paste": _Sarl(DMCEnvConfig(task=task, image_size=size, compositing="paste"), seed),
        "draft": _Sarl(DMCEnvConfig(task=task, image_size=size, render_quality="draft"), seed),
    }
    texture_mb = loops["skybox"].env.simulator._videos[0].frames.nbytes / 1e6
    paste_mb = loops["paste"].env.simulator._videos[0].frames.nbytes / 1e6
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, loops["plain"].action_dim))
    spent = dict.fromkeys(loops, 0.0)
    cpu = dict.fromkeys(loops, 0.0)  # process CPU time (all threads): robust to other load
    for loop in loops.values():  # warm-up: contexts, video generation, caches
        loop.reset()
        for a in actions[:5]:
            loop.step(a)
        loop.reset()
    for start in range(0, steps, chunk):
        for name, loop in loops.items():
            t0, c0 = time.perf_counter(), time.process_time()
            for a in actions[start : start + chunk]:
                if loop.step(a):
                    spent[name] += time.perf_counter() - t0
                    cpu[name] += time.process_time() - c0
                    loop.reset()
                    t0, c0 = time.perf_counter(), time.process_time()
            spent[name] += time.perf_counter() - t0
            cpu[name] += time.process_time() - c0
    sps = {k: steps / v for k, v in spent.items()}
    return {
        "task": task,
        "image_size": size,
        "action_repeat": repeat,
        "steps": steps,
        "skybox_size": cfg.resolved_skybox_size,
        "plain_steps_per_s": round(sps["plain"], 2),
        "none_steps_per_s": round(sps["none"], 2),
        "distracted_steps_per_s": round(sps["skybox"], 2),
        "paste_steps_per_s": round(sps["paste"], 2),
        "draft_steps_per_s": round(sps["draft"], 2),
        "overhead": round(spent["skybox"] / spent["plain"] - 1.0, 4),
        "overhead_paste": round(spent["paste"] / spent["plain"] - 1.0, 4),
        "overhead_vs_none": round(spent["skybox"] / spent["none"] - 1.0, 4),
        "cpu_ms_per_step": {k: round(1e3 * v / steps, 2) for k, v in cpu.items()},
        "overhead_cpu": round(cpu["skybox"] / cpu["plain"] - 1.0, 4),
        "overhead_cpu_paste": round(cpu["paste"] / cpu["plain"] - 1.0, 4),
        "overhead_cpu_vs_none": round(cpu["skybox"] / cpu["none"] - 1.0, 4),
        "draft_speedup_cpu": round(cpu["skybox"] / cpu["draft"], 2),
        "texture_mb_per_video": round(texture_mb, 2),
        "paste_mb_per_video": round(paste_mb, 2),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }


def main() -> None:
    p = argparse.ArgumentParser(description="Distracted env vs plain dm_control: agent steps/s.")
    p.add_argument("--tasks", nargs="+", default=DEFAULT_TASKS)
    p.add_argument("--steps", type=int, default=200, help="agent steps per loop and task")
    p.add_argument("--image-size", type=int, default=84)
    p.add_argument("--chunk", type=int, default=20, help="steps per interleaved chunk")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    backend = ensure_gl_backend()
    machine = {
        "cpus": os.cpu_count(),
        "cpu": cpu_model(),
        "gl_backend": backend,
        "gl_renderer": _gl_renderer(),
        "omp_threads": os.environ.get("OMP_NUM_THREADS"),
    }
    for task in args.tasks:
        row = bench(task, args.steps, args.image_size, args.chunk, args.seed)
        row["machine"] = machine
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
