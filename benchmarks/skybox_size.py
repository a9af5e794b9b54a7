"""The skybox face size: upload time, and how far its renders are from the Suite's 800 texels.

Per paper task and face size, one 480-row built-in frame (the shape of DAVIS 480p) is fitted to
the face (``stretch``, the Suite's bilinear, as every video source fits skybox frames), written
into the skybox and uploaded (``SkyboxBackground.show``); the median upload time over ``--repeats``
uploads, the render time, and the per-pixel difference of the 84-px render from the 800-texel
one (mean, 99th percentile, max, on the 0-255 scale). One JSON line per task.

Usage: .venv/bin/python benchmarks/skybox_size.py [--tasks a-b ...] [--sizes 800 400 200 ...]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from PIL import Image

from sarl.config import PAPER_TASKS, DMCEnvConfig
from sarl.envs import builtin_videos as builtin
from sarl.envs.dmc import DMCEnv
from sarl.envs.rendering import ensure_gl_backend
from sarl.envs.video import fit_square
from sarl.machine import cpu_model


def bench(task: str, sizes: list[int], image_size: int, repeats: int) -> dict:
    source = builtin.generate_builtin(builtin.BUILTIN_EVAL[3], 480, 1)[0]
    env = DMCEnv(DMCEnvConfig(task=task, image_size=image_size, backgrounds="none"), "train", 0)
    env.reset()
    sim = env.simulator
    from sarl.envs.skybox import SkyboxBackground

    rows, renders = {}, {}
    for size in sizes:
        sky = SkyboxBackground(sim.physics, sim.ground_alpha, size)
        frame = fit_square(Image.fromarray(source), size, "stretch")
        times = []
        for k in range(repeats):
            t0 = time.perf_counter()
            sky.show(frame, (size, k))  # a new key each time: always uploads
            times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        renders[size] = np.array(sim._camera.render(), dtype=np.int32)
        rows[size] = {"upload_ms": round(1e3 * float(np.median(times)), 2)}
        rows[size]["render_ms"] = round(1e3 * (time.perf_counter() - t0), 2)
        sky.show_original()  # the model's own texture back, for the next size
    ref = renders[max(sizes)]
    for size in sizes:
        diff = np.abs(renders[size] - ref)
        rows[size].update(
            mean_diff=round(float(diff.mean()), 3),
            p99_diff=float(np.percentile(diff, 99)),
            max_diff=int(diff.max()),
        )
    env.close()
    return {"task": task, "image_size": image_size, "reference_size": max(sizes), "sizes": rows}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=[t for t in PAPER_TASKS if t != "cartpole-swingup_sparse"])
    p.add_argument("--sizes", nargs="+", type=int, default=[800, 400, 256, 200, 160, 128])
    p.add_argument("--image-size", type=int, default=84)
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args()
    backend = ensure_gl_backend()
    machine = {"cpus": os.cpu_count(), "cpu": cpu_model(), "gl_backend": backend}
    for task in args.tasks:
        row = bench(task, args.sizes, args.image_size, args.repeats)
        row["machine"] = machine
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
