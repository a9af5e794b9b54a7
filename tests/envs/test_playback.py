"""Background playback as the paper's code ran it, read back from the rendered observations.

Index-valued videos: frame ``k`` of video ``v`` is the flat colour ``(k, 255 - k, CODE[v])``, so
every background pixel of an observation says which video and which frame it shows. For each
task preset the test plays episodes and checks the frame of every observation against the
Distracting Control Suite's rule (one frame per physics step, random start and direction,
bouncing at both ends), and that training and evaluation draw from their own videos.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from sarl.config import ACTION_REPEAT, DMCEnvConfig  # noqa: E402
from sarl.envs import make_env  # noqa: E402

pytestmark = pytest.mark.rendering

SIZE = 32
NUM_FRAMES = 7
CODES = (30, 80, 130, 180, 230)  # blue channel per video: 2 training, 3 evaluation
TRAIN, UNSEEN = set(CODES[:2]), set(CODES[2:])


@pytest.fixture(scope="module")
def video_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("indexed")
    for v, code in enumerate(CODES):
        folder = root / f"v{v}"
        folder.mkdir()
        for k in range(NUM_FRAMES):
            frame = np.empty((SIZE, SIZE, 3), np.uint8)
            frame[...] = (k, 255 - k, code)
            Image.fromarray(frame).save(folder / f"{k:03d}.png")  # lossless
    return str(root)


def shown(obs: np.ndarray) -> tuple[int, int]:
    """(video code, frame index) shown by the newest frame of an observation."""
    rgb = obs[-3:].transpose(1, 2, 0).reshape(-1, 3).astype(int)
    bg = rgb[np.isin(rgb[:, 2], CODES) & (rgb[:, 0] + rgb[:, 1] == 255) & (rgb[:, 0] < NUM_FRAMES)]
    assert len(bg) > 0, "no background pixel in the observation"
    codes, frames = np.unique(bg[:, 2]), np.unique(bg[:, 0])
    assert len(codes) == 1 and len(frames) == 1, (codes, frames)
    return int(codes[0]), int(frames[0])


def dcs_frames(start: int, direction: int, physics_steps: int, n: int) -> list[int]:
    """A transcription of the Distracting Control Suite's per-step rule: the frame after each
    physics step."""
    out, i, d = [], start, direction
    for _ in range(physics_steps):
        i += d
        if i <= 0:
            i, d = 0, 1
        if i >= n:
            i, d = n - 1, -1
        out.append(i)
    return out


def play(env, steps: int) -> list[tuple[int, int]]:
    out = [shown(env.reset())]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        out.append(shown(env.step(rng.uniform(-1, 1, env.action_dim).astype(np.float32)).obs))
    return out


@pytest.mark.parametrize("task", list(ACTION_REPEAT))
def test_each_preset_moves_action_repeat_frames_per_step_and_bounces(task, video_dir):
    ar = ACTION_REPEAT[task]
    cfg = DMCEnvConfig(task=task, image_size=SIZE, backgrounds="folder", video_dir=video_dir)
    # (seed 4: its background stream draws both videos, both directions, several starts in 6
    # episodes, so the asserts below see every case)
    env = make_env(cfg, "train", seed=4)
    steps = 2 * NUM_FRAMES // ar + 2  # long enough to bounce off both ends
    directions, starts, videos = set(), set(), set()
    try:
        assert env.video_frames_per_step == ar
        for _ in range(6):
            seen = play(env, steps)
            codes = {c for c, _ in seen}
            assert len(codes) == 1 and codes <= TRAIN  # one training video per episode
            videos |= codes
            start = seen[0][1]
            frames = [f for _, f in seen[1:]]
            fits = [
                d for d in (-1, 1) if frames == dcs_frames(start, d, steps * ar, NUM_FRAMES)[ar - 1 :: ar]
            ]
            assert fits, (task, start, frames)
            directions.update(fits)
            starts.add(start)
        assert directions == {-1, 1} and len(starts) > 1  # random start and direction
        assert videos == TRAIN
    finally:
        env.close()
    unseen = make_env(cfg, "unseen", seed=1)
    try:
        codes = [play(unseen, 1)[0][0] for _ in range(3)]
        assert set(codes) == UNSEEN  # a rotation over the evaluation videos only
    finally:
        unseen.close()


def test_hand_written_bounce_and_options(video_dir):
    base = dict(task="walker-walk", image_size=SIZE, backgrounds="folder", video_dir=video_dir)
    # walker-walk: action repeat 2. Forward from the reset's frame, 2 frames per agent step:
    env = make_env(DMCEnvConfig(**base, video_direction="forward"), "train", seed=3)
    try:
        for _ in range(3):
            seen = [f for _, f in play(env, 6)]
            # Hand-computed for 7 frames: ... 5, 6, 6, 5, 4, ... (the last frame twice at the turn).
            expected = {
                0: [0, 2, 4, 6, 5, 3, 1],
                1: [1, 3, 5, 6, 4, 2, 0],
                2: [2, 4, 6, 5, 3, 1, 1],
                3: [3, 5, 6, 4, 2, 0, 2],
                4: [4, 6, 5, 3, 1, 1, 3],
                5: [5, 6, 4, 2, 0, 2, 4],
                6: [6, 5, 3, 1, 1, 3, 5],
            }
            assert seen == expected[seen[0]]
    finally:
        env.close()
    env = make_env(DMCEnvConfig(**base, video_frames_per_step=1, video_direction="forward"), "train", seed=3)
    try:
        seen = [f for _, f in play(env, 8)]
        assert seen == [seen[0], *dcs_frames(seen[0], 1, 8, NUM_FRAMES)]  # one frame per agent step
    finally:
        env.close()
    env = make_env(DMCEnvConfig(**base, dynamic=False), "train", seed=3)
    try:
        seen = play(env, 4)
        assert len(set(seen)) == 1  # a static background keeps its start frame
    finally:
        env.close()
