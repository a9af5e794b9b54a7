"""sarl's skybox renders against the Distracting Control Suite's own, per paper task and face size.

:class:`SuiteBackground` ports the Suite's background (``distracting_control/background.py``:
``_reset_background`` and ``_apply``) onto a plain ``dm_control.suite`` task, on MuJoCo 3's
``tex_data``: the ``grid`` material at the domain's ``ground_plane_alpha``
(``suite_utils.get_background_kwargs``), texture 0's height set to 800, the frame read with PIL,
resized to 800x800 (``cv2.resize(..., interpolation=cv2.INTER_LINEAR)``), written flat from the
texture's address and uploaded; then dm_control's ``physics.render`` at the image size from
camera 0, as the Suite's pixel wrapper renders. ``tests/envs/test_skybox.py`` holds sarl at
``skybox_size=800`` to it bit for bit.

The measurement: four photographs that scikit-image and matplotlib ship (``chelsea``,
``coffee``, ``astronaut``, ``grace_hopper``), each stretched to 854x480 as DAVIS frames are, in
``--states`` states of an episode of random actions (5 agent steps apart, the reset's first),
rendered by sarl (a ``folder`` source of those frames) and by the port; per face size the
per-pixel difference on the 0-255 scale (mean, 99th percentile, max, share of values that
differ). One JSON line per task.

Usage: .venv/bin/python benchmarks/suite_fidelity.py [--tasks a-b ...] [--sizes 800 200] [--states 4]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from sarl.config import PAPER_TASKS, DMCEnvConfig
from sarl.envs import builtin_videos as builtin
from sarl.envs.dmc import DMCEnv
from sarl.envs.rendering import ensure_gl_backend
from sarl.envs.video import resize_bilinear

#: The Suite's skybox face, in texels (``tex_height`` set to 800 on an 800-wide texture).
SUITE_FACE = 800

PHOTOS = ("chelsea", "coffee", "astronaut", "grace_hopper")


def suite_resize(image: np.ndarray, size: int) -> np.ndarray:
    """The Suite's ``size_and_flatten`` resize, ``cv2.resize(image, (size, size),
    interpolation=cv2.INTER_LINEAR)``; where OpenCV is not installed (sarl does not need it),
    :func:`~sarl.envs.video.resize_bilinear`, which tests/envs/test_backgrounds.py finds equal to
    OpenCV's output bit for bit."""
    try:
        import cv2
    except ImportError:
        return resize_bilinear(image, size, size)
    return cv2.resize(image, (size, size), interpolation=cv2.INTER_LINEAR)


class SuiteBackground:
    """The Suite's background on a plain dm_control task, seeded and reset as sarl's first
    episode with the same physics seed (reacher's target lies in the model, not the state).

    Args:
        task: ``domain-task``.
        seed: the task's ``random`` (sarl's ``DMCSimulator.physics_seed``).
        image_size: side of the rendered image.
    """

    def __init__(self, task: str, seed: int, image_size: int = 84) -> None:
        ensure_gl_backend()
        from dm_control import suite

        domain, name = task.split("-", 1)
        env = suite.load(domain, name, task_kwargs={"random": seed})
        env.reset()
        self.physics = env.physics
        self.image_size = image_size
        alpha = 0.0 if domain == "reacher" else 1.0 if domain in ("walker", "cheetah") else 0.3
        self.physics.named.model.mat_rgba["grid", "a"] = alpha
        self.physics.model.tex_height[0] = SUITE_FACE

    def render(self, frame_file: str | Path, state: np.ndarray) -> np.ndarray:
        """The Suite's image of ``state`` over the frame in ``frame_file``: ``(S, S, 3)`` int."""
        import mujoco

        model = self.physics.model
        height, width, address = int(model.tex_height[0]), int(model.tex_width[0]), int(model.tex_adr[0])
        image = np.asarray(Image.open(frame_file))
        texture = suite_resize(image, height).astype(np.uint8).flatten()
        model.tex_data[address : address + height * width * 3] = texture
        with self.physics.contexts.gl.make_current() as ctx:
            ctx.call(mujoco.mjr_uploadTexture, model.ptr, self.physics.contexts.mujoco.ptr, 0)
        self.physics.set_state(state)
        self.physics.forward()
        size = self.image_size
        return self.physics.render(size, size, camera_id=0).astype(int)

    def close(self) -> None:
        self.physics.free()


def episode_states(env: DMCEnv, n: int, seed: int = 3) -> list[np.ndarray]:
    """``n`` states of the env's current episode under random actions, 5 agent steps apart, the
    current one first."""
    rng = np.random.default_rng(seed)
    states = [env.physics_state()]
    while len(states) < n:
        for _ in range(5):
            env.step(rng.uniform(-1, 1, env.action_dim).astype(np.float32))
        states.append(env.physics_state())
    return states


def photo_folder(root: Path) -> list[Path]:
    """A ``folder`` source under ``root``: one one-frame video per photograph (854x480 PNG) and
    one more to evaluate on; returns the training frames' files."""
    files = []
    for k, name in enumerate(PHOTOS):
        with Image.open(builtin.still_path(name)) as img:
            frame = img.convert("RGB").resize((854, 480), Image.Resampling.LANCZOS)
        (root / f"{k}_{name}").mkdir(parents=True)
        files.append(root / f"{k}_{name}" / "000.png")
        frame.save(files[-1])
        if k == 0:
            (root / "9_unseen").mkdir()
            frame.transpose(Image.Transpose.FLIP_TOP_BOTTOM).save(root / "9_unseen" / "000.png")
    return files


def bench(task: str, sizes: list[int], states: int, image_size: int) -> dict:
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        files = photo_folder(Path(tmp))
        for size in sizes:
            cfg = DMCEnvConfig(
                task=task,
                image_size=image_size,
                backgrounds="folder",
                video_dir=tmp,
                num_train_videos=len(files),
                skybox_size=size,
            )
            env = DMCEnv(cfg, "train", seed=0)
            env.reset()
            suite = SuiteBackground(task, env.simulator.physics_seed, image_size)
            try:
                diffs = []
                for state in episode_states(env, states):
                    for video, file in enumerate(files):
                        ours = env.render_stack([state] * env.frame_stack, video, 0)[-3:]
                        diffs.append(np.abs(ours.transpose(1, 2, 0).astype(int) - suite.render(file, state)))
            finally:
                env.close()
                suite.close()
            d = np.stack(diffs)
            rows[size] = {
                "mean_diff": round(float(d.mean()), 3),
                "p99_diff": float(np.percentile(d, 99)),
                "max_diff": int(d.max()),
                "share_differing": round(float((d > 0).mean()), 4),
            }
    return {"task": task, "image_size": image_size, "states": states, "photos": len(PHOTOS), "sizes": rows}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=list(PAPER_TASKS))
    p.add_argument("--sizes", nargs="+", type=int, default=[SUITE_FACE, 200])
    p.add_argument("--states", type=int, default=4)
    p.add_argument("--image-size", type=int, default=84)
    args = p.parse_args()
    for task in args.tasks:
        print(json.dumps(bench(task, args.sizes, args.states, args.image_size)), flush=True)


if __name__ == "__main__":
    main()
