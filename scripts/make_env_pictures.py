"""Write docs/images/tasks.png: the paper's six tasks over a training and an unseen background.

Each cell is what the agent sees (one 84x84 frame after a few random steps), upscaled 3x with
nearest-neighbour so single pixels stay visible. Built-in backgrounds (no download needed).

Usage: .venv/bin/python scripts/make_env_pictures.py [--out docs/images/tasks.png] [--scale 3]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from sarl.config import PAPER_TASKS, EnvConfig
from sarl.envs import make_env


def agent_view(
    task: str, split: str, seed: int, steps: int, image_size: int, episode: int = 0
) -> tuple[np.ndarray, str]:
    """A frame of episode ``episode`` of ``task`` after ``steps`` random actions: ``(S, S, 3)`` uint8,
    and the background's name."""
    env = make_env(EnvConfig(task=task, image_size=image_size), split, seed)  # type: ignore[arg-type]
    try:
        for _ in range(episode + 1):  # training alternates videos by episode
            env.reset()
        rng = np.random.default_rng(seed)
        obs = None
        for _ in range(steps):
            obs = env.step(rng.uniform(-1, 1, env.action_dim).astype(np.float32)).obs
        info = env.last_info  # type: ignore[attr-defined]
        frame = (obs if obs is not None else env.reset())[-3:].transpose(1, 2, 0)
        return np.ascontiguousarray(frame), str(info["background"]).removeprefix("builtin/")
    finally:
        env.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/images/tasks.png")
    p.add_argument("--scale", type=int, default=3)
    p.add_argument("--image-size", type=int, default=84)
    p.add_argument("--steps", type=int, default=10)
    args = p.parse_args()

    s = args.image_size * args.scale
    label_h, pad = 30, 6
    cols = len(PAPER_TASKS)
    width = cols * (s + pad) + pad
    height = 2 * (s + label_h + pad) + pad + 20
    sheet = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for c, task in enumerate(PAPER_TASKS):
        x = pad + c * (s + pad)
        for r, (split, seed) in enumerate((("train", 1), ("unseen", 10 + c))):
            episode = c % 2 if split == "train" else 0  # show both training videos
            frame, bg = agent_view(task, split, seed, args.steps, args.image_size, episode=episode)
            y = 20 + pad + r * (s + label_h + pad)
            draw.text((x, y), task, fill=(0, 0, 0))
            draw.text((x, y + 13), f"{'train' if split == 'train' else 'unseen'}: {bg}", fill=(90, 90, 90))
            big = Image.fromarray(frame).resize((s, s), Image.Resampling.NEAREST)
            sheet.paste(big, (x, y + label_h - 2))
    draw.text(
        (pad, 4),
        "sarl DMC tasks, 84x84 agent view (upscaled): top row a training background, "
        "bottom row an unseen evaluation background (builtin videos)",
        fill=(0, 0, 0),
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, optimize=True)
    print(f"wrote {out} ({width}x{height})")


if __name__ == "__main__":
    main()
