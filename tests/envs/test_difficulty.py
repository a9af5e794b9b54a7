"""The Distracting Control Suite's difficulty levels (``env.difficulty`` and the
``sarl/<task>-<level>-v0`` ids), checked against the Suite's own constants, written out here from
its source (google-research/google-research, distracting_control/suite_utils.py:
``DIFFICULTY_SCALE``, ``DIFFICULTY_NUM_VIDEOS``; background.py: ``DAVIS17_TRAINING_VIDEOS``,
``DAVIS17_VALIDATION_VIDEOS``; docs/envs.md cites the lines)."""

from __future__ import annotations

import dataclasses

import gymnasium
import numpy as np
import pytest
from PIL import Image

import sarl  # noqa: F401  (registers the ids)
from sarl.config import DMCEnvConfig, apply_overrides, default_config
from sarl.envs import backgrounds as B

SUITE_DIFFICULTY_SCALE = dict(easy=0.1, medium=0.2, hard=0.3)
SUITE_DIFFICULTY_NUM_VIDEOS = dict(easy=4, medium=8, hard=None)  # None: every training video
SUITE_DAVIS17_TRAINING_VIDEOS = [
    'bear', 'bmx-bumps', 'boat', 'boxing-fisheye', 'breakdance-flare', 'bus',
    'car-turn', 'cat-girl', 'classic-car', 'color-run', 'crossing',
    'dance-jump', 'dancing', 'disc-jockey', 'dog-agility', 'dog-gooses',
    'dogs-scale', 'drift-turn', 'drone', 'elephant', 'flamingo', 'hike',
    'hockey', 'horsejump-low', 'kid-football', 'kite-walk', 'koala',
    'lady-running', 'lindy-hop', 'longboard', 'lucia', 'mallard-fly',
    'mallard-water', 'miami-surf', 'motocross-bumps', 'motorbike', 'night-race',
    'paragliding', 'planes-water', 'rallye', 'rhino', 'rollerblade',
    'schoolgirls', 'scooter-board', 'scooter-gray', 'sheep', 'skate-park',
    'snowboard', 'soccerball', 'stroller', 'stunt', 'surf', 'swing', 'tennis',
    'tractor-sand', 'train', 'tuk-tuk', 'upside-down', 'varanus-cage', 'walking'
]  # fmt: skip
SUITE_DAVIS17_VALIDATION_VIDEOS = [
    'bike-packing', 'blackswan', 'bmx-trees', 'breakdance', 'camel',
    'car-roundabout', 'car-shadow', 'cows', 'dance-twirl', 'dog', 'dogs-jump',
    'drift-chicane', 'drift-straight', 'goat', 'gold-fish', 'horsejump-high',
    'india', 'judo', 'kite-surf', 'lab-coat', 'libby', 'loading', 'mbike-trick',
    'motocross-jump', 'paragliding-launch', 'parkour', 'pigs', 'scooter-black',
    'shooting', 'soapbox'
]  # fmt: skip
LEVELS = ("easy", "medium", "hard")


def _suite_videos(level: str, split: list[str]) -> list[str]:
    """The Suite's videos at ``level`` from ``split``: ``video_paths[:num_videos]`` of the list
    (background.py), every one for ``None``."""
    n = SUITE_DIFFICULTY_NUM_VIDEOS[level]
    return split if n is None else split[:n]


@pytest.fixture
def davis_root(tmp_path):
    """A DAVIS 2017 layout holding every train and validation video (two 16x24 frames each) and
    one video of neither split."""
    jpeg = tmp_path / "DAVIS" / "JPEGImages" / "480p"
    rng = np.random.default_rng(0)
    for name in [*SUITE_DAVIS17_TRAINING_VIDEOS, *SUITE_DAVIS17_VALIDATION_VIDEOS, "aaa-not-in-a-split"]:
        (jpeg / name).mkdir(parents=True)
        for i in range(2):
            frame = rng.integers(0, 255, (16, 24, 3), dtype=np.uint8)
            Image.fromarray(frame).save(jpeg / name / f"{i:05d}.jpg")
    return tmp_path / "DAVIS"


@pytest.mark.parametrize("level", LEVELS)
def test_each_level_sets_the_suites_values(level):
    cfg = DMCEnvConfig(task="cheetah-run", difficulty=level)
    assert cfg.backgrounds == "davis"
    assert cfg.camera_distraction == SUITE_DIFFICULTY_SCALE[level]
    assert cfg.color_distraction == SUITE_DIFFICULTY_SCALE[level]
    assert cfg.num_train_videos == len(_suite_videos(level, SUITE_DAVIS17_TRAINING_VIDEOS))
    assert cfg.num_eval_videos == len(_suite_videos(level, SUITE_DAVIS17_VALIDATION_VIDEOS))
    assert (cfg.num_train_videos, cfg.num_eval_videos) == {
        "easy": (4, 4),
        "medium": (8, 8),
        "hard": (60, 30),
    }[level]


def test_the_davis_splits_are_the_suites():
    assert list(B.DAVIS_TRAIN_SPLIT) == SUITE_DAVIS17_TRAINING_VIDEOS
    assert list(B.DAVIS_EVAL_VIDEOS) == SUITE_DAVIS17_VALIDATION_VIDEOS
    assert list(B.DAVIS_TRAIN_VIDEOS) == SUITE_DAVIS17_TRAINING_VIDEOS[:2]  # the paper's two


@pytest.mark.parametrize("level", LEVELS)
def test_each_level_trains_and_evaluates_on_the_suites_videos(level, davis_root):
    cfg = DMCEnvConfig(task="cheetah-run", difficulty=level, video_dir=str(davis_root))

    def names(split):
        return [
            v.name
            for v in B.load_videos(
                cfg.backgrounds,
                split,
                16,
                video_dir=cfg.video_dir,
                num_train_videos=cfg.num_train_videos,
                num_eval_videos=cfg.num_eval_videos,
            )
        ]

    assert names("train") == _suite_videos(level, SUITE_DAVIS17_TRAINING_VIDEOS)
    assert names("unseen") == _suite_videos(level, SUITE_DAVIS17_VALIDATION_VIDEOS)


def test_a_field_the_level_sets_may_hold_its_default_or_the_levels_value_only():
    assert DMCEnvConfig(difficulty="medium", num_train_videos=8, camera_distraction=0.2).num_train_videos == 8
    with pytest.raises(ValueError, match=r"env.num_train_videos=5 contradicts env.difficulty='hard'.*=60"):
        DMCEnvConfig(difficulty="hard", num_train_videos=5)
    with pytest.raises(ValueError, match=r"env.color_distraction=0.5 contradicts env.difficulty='easy'.*0.1"):
        DMCEnvConfig(difficulty="easy", color_distraction=0.5)
    with pytest.raises(ValueError, match=r"env.num_eval_videos=30 contradicts env.difficulty='medium'.*=8"):
        DMCEnvConfig(difficulty="medium", num_eval_videos=30)
    with pytest.raises(ValueError, match=r"env.backgrounds='folder' contradicts .*'davis'"):
        DMCEnvConfig(difficulty="easy", backgrounds="folder", video_dir="/videos")
    valid = r"valid: \['easy', 'medium', 'hard'\]"
    with pytest.raises(ValueError, match=r"env.difficulty='extreme' is not valid; " + valid):
        DMCEnvConfig(difficulty="extreme")  # type: ignore[arg-type]
    # fields the level leaves alone stay as set; a copy keeps the level's values
    cfg = DMCEnvConfig(difficulty="hard", image_size=64)
    assert cfg.image_size == 64
    assert dataclasses.replace(cfg, frame_stack=2).num_train_videos == 60
    # without a level, each field as set
    assert DMCEnvConfig().num_train_videos == 2 and DMCEnvConfig().camera_distraction == 0.0


def test_an_unknown_level_is_refused_alike_by_the_config_fill_and_the_gym_id():
    from sarl.config.presets import difficulty_fields
    from sarl.envs.gym import gym_id

    said = r"difficulty 'extreme' is not valid; valid: \['easy', 'medium', 'hard'\]"
    for refuse in (lambda: difficulty_fields("extreme"), lambda: gym_id("cartpole-swingup", "extreme")):
        with pytest.raises(ValueError, match=said):
            refuse()
    assert difficulty_fields("medium")["num_train_videos"] == 8
    assert gym_id("cartpole-swingup", "medium") == "sarl/cartpole-swingup-medium-v0"


def test_dynamic_left_unset_is_the_suites_static_default_at_a_level():
    # the Suite's load(..., difficulty, dynamic=False): a still frame per episode
    assert DMCEnvConfig(difficulty="easy").resolved_dynamic is False
    assert DMCEnvConfig(difficulty="easy").resolved().dynamic is False
    # set, it is kept: the Suite's dynamic variant of a level
    assert DMCEnvConfig(difficulty="easy", dynamic=True).resolved().dynamic is True
    # without a level the video plays (the SAR paper's), unless set otherwise
    assert DMCEnvConfig().resolved_dynamic is True and DMCEnvConfig().resolved().dynamic is True
    assert DMCEnvConfig(dynamic=False).resolved_dynamic is False


def test_set_env_difficulty_and_its_contradictions():
    cfg = apply_overrides(default_config("cheetah-run"), ["env.difficulty=medium"])
    assert (cfg.env.difficulty, cfg.env.num_train_videos, cfg.env.camera_distraction) == ("medium", 8, 0.2)
    with pytest.raises(ValueError, match="env.num_train_videos=3 contradicts env.difficulty='medium'"):
        apply_overrides(default_config("cheetah-run"), ["env.difficulty=medium", "env.num_train_videos=3"])


@pytest.mark.rendering
def test_a_level_id_builds_the_level_over_davis(davis_root):
    kw = {"video_dir": str(davis_root), "image_size": 16, "render_quality": "draft"}
    env = gymnasium.make("sarl/cartpole-swingup-easy-v0", **kw)
    unseen = gymnasium.make("sarl/cartpole-swingup-easy-v0", split="unseen", **kw)
    try:
        cfg = env.unwrapped.env.cfg
        assert (cfg.task, cfg.difficulty, cfg.num_train_videos, cfg.camera_distraction) == (
            "cartpole-swingup",
            "easy",
            4,
            0.1,
        )
        assert env.unwrapped.env.video_names == SUITE_DAVIS17_TRAINING_VIDEOS[:4]
        assert unseen.unwrapped.env.video_names == SUITE_DAVIS17_VALIDATION_VIDEOS[:4]
        obs, info = env.reset(seed=0)
        assert obs.shape == (9, 16, 16) and info["background"] in SUITE_DAVIS17_TRAINING_VIDEOS[:4]
    finally:
        env.close()
        unseen.close()


def test_a_level_id_without_davis_says_where_to_put_it(monkeypatch):
    monkeypatch.delenv(B.DAVIS_ENV_VAR, raising=False)
    with pytest.raises(FileNotFoundError, match="SARL_DAVIS_DIR"):
        gymnasium.make("sarl/cheetah-run-hard-v0", image_size=16, render_quality="draft")
