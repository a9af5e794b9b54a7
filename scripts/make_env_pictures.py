"""Write docs/images/tasks.png, docs/images/compositing.png and docs/images/difficulty-<level>.png.

tasks.png: the paper's six tasks over a training and an unseen background, with the default
compositing (the video in the skybox). compositing.png: per paper task, the same state under the
same video frame: the frame itself, the skybox compositing (the paper's benchmark) and the pasted
one. Each cell is what the agent sees (one 84x84 frame after a few random steps), upscaled 3x
with nearest-neighbour so single pixels stay visible. Built-in backgrounds (no download needed).
difficulty-<level>.png: per paper task, the camera and colour distraction of the Distracting
Control Suite's level (``DMCEnvConfig.difficulty``) over an unseen built-in background, which
stands in for the level's DAVIS videos; the same seeds at every level.

Usage: .venv/bin/python scripts/make_env_pictures.py [--out docs/images/tasks.png]
    [--compare-out docs/images/compositing.png] [--levels-dir docs/images] [--scale 3]
    [--levels-only]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from sarl.config import PAPER_TASKS, DMCEnvConfig
from sarl.config.presets import DIFFICULTIES, difficulty_fields
from sarl.envs import make_env


def agent_view(
    task: str,
    split: str,
    seed: int,
    steps: int,
    image_size: int,
    episode: int = 0,
    compositing: str = "skybox",
    fields: dict[str, object] | None = None,
) -> tuple[np.ndarray, str]:
    """A frame of episode ``episode`` of ``task`` after ``steps`` random actions: ``(S, S, 3)`` uint8,
    and the background's name. The same arguments give the same state and video frame under
    either ``compositing``; ``fields``: more ``DMCEnvConfig`` fields (training videos in turn
    unless ``fields`` says otherwise)."""
    fields = {"train_video_choice": "alternate", **(fields or {})}
    cfg = DMCEnvConfig(task=task, image_size=image_size, compositing=compositing, **fields)  # type: ignore[arg-type]
    env = make_env(cfg, split, seed)  # type: ignore[arg-type]
    try:
        for _ in range(episode + 1):  # (episode i shows training video i % 2)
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


def video_frame(task: str, split: str, seed: int, steps: int, image_size: int) -> np.ndarray:
    """The background frame shown after ``steps`` random actions of episode 0, as the paste
    shows it (the whole frame at the image size)."""
    cfg = DMCEnvConfig(task=task, image_size=image_size, compositing="paste")
    env = make_env(cfg, split, seed)  # type: ignore[arg-type]
    try:
        env.reset()
        rng = np.random.default_rng(seed)
        for _ in range(steps):
            env.step(rng.uniform(-1, 1, env.action_dim).astype(np.float32))
        info = env.last_info  # type: ignore[attr-defined]
        names = env.video_names  # type: ignore[attr-defined]
        video = env.simulator._videos[names.index(info["background"])]  # type: ignore[attr-defined]
        return np.ascontiguousarray(video.frames[info["video_frame"]])
    finally:
        env.close()


def compositing_sheet(out: Path, scale: int, image_size: int, steps: int) -> None:
    """Per paper task (columns): the video frame, the skybox compositing, the pasted one (rows)."""
    s = image_size * scale
    label_h, pad, top = 30, 6, 20
    rows = (("video frame", None), ("skybox (default)", "skybox"), ("paste", "paste"))
    width = len(PAPER_TASKS) * (s + pad) + pad
    height = top + len(rows) * (s + label_h + pad) + pad
    sheet = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for c, task in enumerate(PAPER_TASKS):
        x = pad + c * (s + pad)
        for r, (label, comp) in enumerate(rows):
            if comp is None:
                frame = video_frame(task, "unseen", 10 + c, steps, image_size)
            else:
                frame, _ = agent_view(task, "unseen", 10 + c, steps, image_size, compositing=comp)
            y = top + pad + r * (s + label_h + pad)
            draw.text((x, y), task, fill=(0, 0, 0))
            draw.text((x, y + 13), label, fill=(90, 90, 90))
            sheet.paste(Image.fromarray(frame).resize((s, s), Image.Resampling.NEAREST), (x, y + label_h - 2))
    draw.text(
        (pad, 4),
        "The same state under the same unseen video frame: the frame, the video in the skybox "
        "(the Distracting Control Suite's, sarl's default) and pasted over the frame",
        fill=(0, 0, 0),
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, optimize=True)
    print(f"wrote {out} ({width}x{height})")


def difficulty_picture(level: str, out: Path, scale: int, image_size: int, steps: int) -> None:
    """The paper's tasks (columns) with the camera and colour distraction of ``level``."""
    fields = difficulty_fields(level)
    distraction = {k: fields[k] for k in ("camera_distraction", "color_distraction")}
    s = image_size * scale
    label_h, pad, top = 30, 6, 20
    width = len(PAPER_TASKS) * (s + pad) + pad
    height = top + s + label_h + 2 * pad
    sheet = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for c, task in enumerate(PAPER_TASKS):
        x = pad + c * (s + pad)
        frame, bg = agent_view(task, "unseen", 10 + c, steps, image_size, fields=distraction)
        y = top + pad
        draw.text((x, y), task, fill=(0, 0, 0))
        draw.text((x, y + 13), f"unseen: {bg}", fill=(90, 90, 90))
        sheet.paste(Image.fromarray(frame).resize((s, s), Image.Resampling.NEAREST), (x, y + label_h - 2))
    draw.text(
        (pad, 4),
        f"difficulty {level}: camera and colour distraction {distraction['camera_distraction']} "
        f"(the Suite's scale); DAVIS videos ({fields['num_train_videos']} to train, "
        f"{fields['num_eval_videos']} to evaluate), here a built-in unseen video in their place",
        fill=(0, 0, 0),
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, optimize=True)
    print(f"wrote {out} ({width}x{height})")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/images/tasks.png")
    p.add_argument("--compare-out", default="docs/images/compositing.png")
    p.add_argument("--scale", type=int, default=3)
    p.add_argument("--image-size", type=int, default=84)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--levels-dir", default="docs/images")
    p.add_argument("--levels-scale", type=int, default=2)
    p.add_argument("--levels-only", action="store_true", help="write only the difficulty pictures")
    args = p.parse_args()
    for level in DIFFICULTIES:
        out = Path(args.levels_dir) / f"difficulty-{level}.png"
        difficulty_picture(level, out, args.levels_scale, args.image_size, args.steps)
    if args.levels_only:
        return
    compositing_sheet(Path(args.compare_out), args.scale, args.image_size, args.steps)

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
        "bottom row an unseen evaluation background (builtin videos in the skybox)",
        fill=(0, 0, 0),
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, optimize=True)
    print(f"wrote {out} ({width}x{height})")


if __name__ == "__main__":
    main()
