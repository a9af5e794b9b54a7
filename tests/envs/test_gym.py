"""The Gymnasium ids ``sarl/<domain>-<task>-v0``: cheap registration at ``import sarl``, the
keyword options, gymnasium's env checker, seeding, and the refusal of a forked child (a
2-process spawned AsyncVectorEnv runs in tests/test_docs_commands.py, as docs/envs.md shows it)."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium
import numpy as np
import pytest

import sarl  # noqa: F401  (registers the ids)
from sarl.config import PAPER_TASKS
from sarl.envs.gym import DMC_SUITE_TASKS, gym_id

pytestmark = pytest.mark.rendering

TINY = {"image_size": 32, "render_quality": "draft"}


def test_import_sarl_registers_the_ids_without_importing_mujoco_or_torch():
    code = (
        "import sys, json, gymnasium, sarl\n"
        "from gymnasium.envs.registration import registry\n"
        "ids = sorted(i for i in registry if i.startswith('sarl/'))\n"
        "eps = {registry[i].entry_point for i in ids}\n"
        "heavy = [m for m in ('mujoco', 'dm_control', 'torch') if m in sys.modules]\n"
        "print(json.dumps({'ids': ids, 'entry_points': sorted(eps), 'heavy': heavy}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["heavy"] == []
    assert got["entry_points"] == ["sarl.envs.gym:make_registered"]
    # each task plain and at the Suite's three difficulty levels
    assert len(got["ids"]) == len(set(got["ids"])) == 4 * len(DMC_SUITE_TASKS) == 4 * 51
    for task in PAPER_TASKS:
        assert gym_id(task) == f"sarl/{task}-v0" and gym_id(task) in got["ids"]
        for level in ("easy", "medium", "hard"):
            assert gym_id(task, level) == f"sarl/{task}-{level}-v0" and gym_id(task, level) in got["ids"]


def test_registered_tasks_are_the_installed_suite():
    from sarl.envs.dmc import valid_dmc_tasks

    assert sorted(DMC_SUITE_TASKS) == sorted(valid_dmc_tasks())


def test_keywords_reach_the_env_config():
    env = gymnasium.make(
        "sarl/cartpole-swingup-v0",
        backgrounds="builtin",
        split="unseen",
        seed=3,
        compositing="paste",
        frame_stack=2,
        action_repeat=2,
        camera_distraction=0.25,
        color_distraction=0.5,
        **TINY,
    )
    try:
        inner = env.unwrapped.env
        cfg = inner.cfg
        assert (cfg.task, cfg.compositing, cfg.frame_stack, cfg.action_repeat) == (
            "cartpole-swingup",
            "paste",
            2,
            2,
        )
        assert (cfg.camera_distraction, cfg.color_distraction, cfg.image_size) == (0.25, 0.5, 32)
        assert inner.split == "unseen" and inner.seed == 3
        assert env.observation_space.shape == (6, 32, 32)
        assert env.action_space.shape == (1,)
        obs, _ = env.reset()
        assert obs.shape == (6, 32, 32) and obs.dtype == np.uint8
        step = env.step(env.action_space.sample())
        assert step[0].shape == (6, 32, 32) and not step[2] and not step[3]
    finally:
        env.close()
    default = gymnasium.make("sarl/reacher-easy-v0", **TINY)
    try:
        assert default.unwrapped.env.cfg.compositing == "skybox"
        assert default.unwrapped.env.split == "train"
    finally:
        default.close()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"imagesize": 32}, "unexpected keyword argument 'imagesize'; valid: split, seed, render_mode"),
        ({"compositing": "blend"}, "env.compositing='blend' is not valid; valid: ['skybox', 'paste']"),
        ({"split": "test"}, "split 'test' is not valid; valid: ['train', 'unseen']"),
        ({"frame_stack": "3"}, "env.frame_stack='3' must be an integer"),
        ({"render_mode": "human"}, "render_mode='human' is not valid; valid: [None, 'rgb_array']"),
    ],
)
def test_bad_keywords_name_what_is_valid(kwargs, message):
    with pytest.raises(TypeError if "unexpected" in message else ValueError) as e:
        gymnasium.make("sarl/cartpole-swingup-v0", **kwargs)
    assert message in str(e.value)


def test_env_checker_passes_on_a_registered_id():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("sarl/walker-walk-v0", render_mode="rgb_array", **TINY)
    try:
        check_env(env.unwrapped, skip_render_check=False)
        obs, _ = env.reset(seed=0)
        np.testing.assert_array_equal(env.render(), obs[-3:].transpose(1, 2, 0))
    finally:
        env.close()


def test_reset_with_a_seed_replays_the_same_frames():
    env = gymnasium.make("sarl/cartpole-swingup-v0", color_distraction=0.5, **TINY)
    actions = np.random.default_rng(0).uniform(-1, 1, (4, 1)).astype(np.float32)

    def episode(seed: int) -> np.ndarray:
        frames = [env.reset(seed=seed)[0]]
        frames += [env.step(a)[0] for a in actions]
        return np.stack(frames)

    try:
        first, again, other = episode(7), episode(7), episode(8)
    finally:
        env.close()
    np.testing.assert_array_equal(first, again)
    assert np.abs(first.astype(int) - other.astype(int)).mean() > 1.0


def test_a_forked_child_of_a_process_that_made_an_env_refuses_with_the_fix():
    code = (
        "import os, sys, gymnasium, sarl\n"
        "gymnasium.make('sarl/cartpole-swingup-v0', image_size=32, render_quality='draft').close()\n"
        "pid = os.fork()\n"
        "if pid == 0:\n"
        "    try:\n"
        "        gymnasium.make('sarl/cartpole-swingup-v0', image_size=32, render_quality='draft')\n"
        "    except RuntimeError as e:\n"
        "        print('refused:', e, flush=True)\n"
        "    os._exit(0)\n"
        "os.waitpid(pid, 0)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "refused:" in out.stdout and "vector_kwargs={'context': 'spawn'}" in out.stdout
