"""The environments' capabilities (sarl.envs.capabilities): which real environments declare
which, and the callers that read them by type (the gymnasium adapter, the training loop's
checkpoint of the env streams)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from conftest import tiny_env
from sarl.envs.base import StepResult
from sarl.envs.capabilities import Rerenderable, Reseedable, ResetInfo, Resumable, VideoCounting

ALL = (Resumable, Reseedable, ResetInfo, VideoCounting, Rerenderable)

pytestmark = pytest.mark.rendering


def _declared(env: object) -> set[str]:
    return {c.__name__ for c in ALL if isinstance(env, c)}


def test_a_dmc_env_declares_every_capability_and_its_simulator_has_them():
    from sarl.envs import make_env
    from sarl.envs.dmc import DMCEnv

    env = make_env(tiny_env(backgrounds="builtin"), "unseen", seed=0)
    try:
        assert isinstance(env, DMCEnv)
        assert all(c in DMCEnv.__mro__ for c in ALL)  # declared by the class, not read through
        assert _declared(env) == _declared(env.simulator) == {c.__name__ for c in ALL}
        # each is the simulator's
        assert env.num_videos == env.simulator.num_videos > 1
        assert env.video_names == env.simulator.video_names
        assert env.video_frames_per_step == env.simulator.video_frames_per_step == 8  # cartpole's repeat
        env.reset()
        assert env.last_info == env.simulator.last_info and "background" in env.last_info
        state = env.rng_state()
        assert state == env.simulator.rng_state()
        np.testing.assert_array_equal(env.physics_state(), env.simulator.physics_state())
        np.testing.assert_array_equal(env.true_state(), env.simulator.true_state())
        stack = [env.physics_state()] * env.frame_stack
        np.testing.assert_array_equal(env.render_stack(stack, 1, 0), env.simulator.render_stack(stack, 1, 0))
        assert env.background_masks(stack[:1]).shape == (1, *env.obs_shape[1:])
    finally:
        env.close()


def test_the_driving_stand_in_and_an_env_thread_declare_none():
    """A highway env is a FrameStack of its simulator, which has none of the capabilities, so
    the wrappers' reading through finds none; an EnvThread holds its env without reading
    through (the training loop unwraps it for the streams)."""
    from sarl.envs import make_env
    from sarl.envs.driving.highway import HighwayDrivingEnv
    from sarl.envs.wrappers import EnvThread

    env = HighwayDrivingEnv("train", 0)
    try:
        assert _declared(env) == set()
    finally:
        env.close()
    thread = EnvThread(lambda: make_env(tiny_env(), "train", 0))
    try:
        assert _declared(thread) == set() and _declared(thread.env) == {c.__name__ for c in ALL}
    finally:
        thread.close()


class _Plain:
    """A PixelEnv with no capability: each instance counts its episodes from its seed."""

    obs_shape = (3, 2, 2)
    action_dim = 1
    action_repeat = 1

    def __init__(self, seed: int) -> None:
        self.seed = seed
        self.closed = False

    def reset(self) -> np.ndarray:
        return np.full(self.obs_shape, self.seed, np.uint8)

    def step(self, action: np.ndarray) -> StepResult:
        return StepResult(self.reset(), 0.0, False, True)

    def close(self) -> None:
        self.closed = True


class _Seeded(_Plain):
    """A PixelEnv that is Reseedable and ResetInfo."""

    def reseed(self, seed: int) -> None:
        self.seed = seed

    @property
    def last_info(self) -> dict[str, Any]:
        return {"seed": self.seed}


def test_the_gym_adapter_reseeds_a_reseedable_env_and_rebuilds_any_other():
    from sarl.envs.gym import SarlGymEnv

    assert _declared(_Plain(0)) == set() and _declared(_Seeded(0)) == {"Reseedable", "ResetInfo"}
    seeded = _Seeded(1)
    g = SarlGymEnv(seeded, env_factory=lambda s: pytest.fail("a Reseedable env is reseeded, not rebuilt"))
    obs, info = g.reset(seed=7)
    assert g.env is seeded and obs[0, 0, 0] == 7 and info == {"seed": 7}
    plain = _Plain(1)
    g = SarlGymEnv(plain, env_factory=_Plain)
    obs, info = g.reset(seed=5)
    assert plain.closed and g.env is not plain and obs[0, 0, 0] == 5 and info == {}
    with pytest.raises(ValueError, match="cannot be reseeded"):
        SarlGymEnv(_Plain(1)).reset(seed=2)
