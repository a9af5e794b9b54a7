"""Draw docs/images/driving_obs.png: the driving stand-in's 84x420 observation (five stitched
60-degree cameras), upscaled, once with a training distraction and once with an unseen one.

Usage: .venv/bin/python scripts/make_driving_picture.py [--out PATH] [--steps N] [--scale K]

The car is driven by the scripted lane keeper (it reads the simulator state) for ``--steps``
agent steps so the picture shows traffic and the weather a while into an episode.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from sarl.envs.driving.common import CAMERA_YAWS_DEG
from sarl.envs.driving.highway import HighwayDrivingEnv, lane_keeping_action


def observation_row(split: str, seed: int, steps: int) -> tuple[np.ndarray, str]:
    """The newest frame of the stacked observation after ``steps`` agent steps, and a caption."""
    env = HighwayDrivingEnv(split, seed)
    env.reset()
    info: dict = {}
    for _ in range(steps):
        r = env.step(lane_keeping_action(env))
        info = r.info
        if r.done:
            env.reset()
    frame = r.obs[-3:].transpose(1, 2, 0)  # (84, 420, 3): exactly what the agent sees
    caption = (
        f"{split}: scenery '{info['scenery']}', weather '{info['weather']}' "
        f"({info['sim_steps'] * 0.05:.0f} s into the episode) - highway-env stand-in, not CARLA"
    )
    env.close()
    return frame, caption


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs/images/driving_obs.png"))
    ap.add_argument("--steps", type=int, default=60, help="agent steps driven before the snapshot")
    ap.add_argument("--scale", type=int, default=3, help="nearest-neighbour upscaling factor")
    ap.add_argument("--train-seed", type=int, default=0)
    ap.add_argument("--unseen-seed", type=int, default=3)
    args = ap.parse_args()

    rows = [
        observation_row("train", args.train_seed, args.steps),
        observation_row("unseen", args.unseen_seed, args.steps),
    ]
    k = args.scale
    h, w = rows[0][0].shape[0] * k, rows[0][0].shape[1] * k
    cap, tick = 22, 18
    canvas = Image.new("RGB", (w, len(rows) * (cap + h + tick)), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    y = 0
    for frame, caption in rows:
        draw.text((6, y + 5), caption, fill=(0, 0, 0))
        y += cap
        canvas.paste(Image.fromarray(frame).resize((w, h), Image.NEAREST), (0, y))
        y += h
        view_w = w // len(CAMERA_YAWS_DEG)
        for i, yaw in enumerate(CAMERA_YAWS_DEG):  # which camera is which column block
            draw.line([(i * view_w, y - h), (i * view_w, y + 4)], fill=(255, 255, 255) if i else (0, 0, 0))
            draw.text((i * view_w + view_w // 2 - 24, y + 3), f"yaw {yaw:+.0f} deg", fill=(0, 0, 0))
        y += tick
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(out)
    print(f"wrote {out} ({canvas.size[0]}x{canvas.size[1]})")


if __name__ == "__main__":
    main()
