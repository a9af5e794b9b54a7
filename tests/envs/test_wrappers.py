"""The shared action-repeat and frame-stack wrappers on hand-made simulators (no rendering).

DMC, the highway stand-in and CARLA are all ``FrameStack(ActionRepeat(simulator))``; their own
tests (tests/envs/test_dmc.py, tests/envs/test_driving.py) check the real simulators inside them.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import rollout
from sarl.envs.base import PixelEnv, StepResult
from sarl.envs.wrappers import ActionRepeat, FrameStack, SimStep, Simulator, check_wrapper_settings


class CountingSim:
    """A :class:`Simulator` whose state is its simulator-step counter ``t``.

    Step ``t`` (1-based) earns ``command * t``; frames are filled with ``t``; the episode ends at
    step ``end_at`` (terminated or truncated). Counts begin_step/sim_step/render calls.
    """

    action_dim = 1

    def __init__(self, end_at: int | None = None, terminate: bool = False, h: int = 2, w: int = 4) -> None:
        self.frame_shape = (h, w, 3)
        self.end_at, self.terminate = end_at, terminate
        self.t = 0
        self.begun = self.sim_steps = self.renders = 0
        self.closed = False

    def reset(self) -> np.ndarray:
        self.t = 0
        return self._render()

    def begin_step(self, action: np.ndarray) -> float:
        self.begun += 1
        return float(np.asarray(action).reshape(-1)[0])

    def sim_step(self, command: float) -> SimStep:
        self.t += 1
        self.sim_steps += 1
        end = self.end_at is not None and self.t >= self.end_at
        return SimStep(command * self.t, end and self.terminate, end and not self.terminate)

    def end_step(self) -> tuple[np.ndarray, dict]:
        return self._render(), {"t": self.t}

    def _render(self) -> np.ndarray:
        self.renders += 1
        return np.full(self.frame_shape, self.t, np.uint8)

    def close(self) -> None:
        self.closed = True


class ScriptedFrames:
    """An env whose reset and steps return the given ``(3, H, W)`` frames in order."""

    def __init__(self, frames: list[np.ndarray]) -> None:
        self.obs_shape = (3, 2, 4)
        self._frames = iter(frames)

    def reset(self) -> np.ndarray:
        return next(self._frames)

    def step(self, action: np.ndarray) -> StepResult:
        return StepResult(next(self._frames), 0.0, False, False, {})


def test_frame_stack_oldest_first() -> None:
    frames = [np.full((3, 2, 4), v, np.uint8) for v in (1, 2, 3)] + [np.zeros((3, 2, 5), np.uint8)]
    fs = FrameStack(ScriptedFrames(frames), 3)
    assert fs.obs_shape == (9, 2, 4)
    obs = fs.reset()
    assert obs.shape == (9, 2, 4) and np.all(obs == 1)  # the first frame repeated
    fs.step(np.zeros(1))
    obs = fs.step(np.zeros(1)).obs
    assert [int(obs[3 * i, 0, 0]) for i in range(3)] == [1, 2, 3]
    assert obs.flags["C_CONTIGUOUS"]
    with pytest.raises(ValueError):
        fs.step(np.zeros(1))  # a frame of the wrong shape


def test_action_repeat_sums_rewards_and_renders_once_per_agent_step() -> None:
    sim = CountingSim()
    assert isinstance(sim, Simulator)
    env = ActionRepeat(sim, 4)
    assert env.obs_shape == (3, 2, 4) and env.action_repeat == 4
    first = env.reset()
    assert first.shape == (3, 2, 4) and first.flags["C_CONTIGUOUS"] and np.all(first == 0)
    r = env.step(np.array([0.5], np.float32))
    assert r.reward == pytest.approx(0.5 * (1 + 2 + 3 + 4))
    assert not r.done and r.info == {"t": 4}
    assert r.obs.shape == (3, 2, 4) and r.obs.flags["C_CONTIGUOUS"] and np.all(r.obs == 4)
    env.step(np.array([1.0], np.float32))
    # The action is decoded once per agent step; one render per reset and per agent step.
    assert (sim.begun, sim.sim_steps, sim.renders) == (2, 8, 3)


@pytest.mark.parametrize("terminate", [False, True])
def test_action_repeat_stops_at_an_episode_end(terminate: bool) -> None:
    sim = CountingSim(end_at=6, terminate=terminate)
    env = ActionRepeat(sim, 4)
    env.reset()
    assert not env.step(np.ones(1)).done
    r = env.step(np.ones(1))
    assert r.reward == pytest.approx(5 + 6) and r.info == {"t": 6}  # two steps, not four
    assert (r.terminated, r.truncated) == (terminate, not terminate)
    assert sim.sim_steps == 6 and sim.renders == 3


def test_stack_of_repeat_reads_through_and_closes() -> None:
    sim = CountingSim(end_at=5)
    env = FrameStack(ActionRepeat(sim, 2), 3)
    assert isinstance(env, PixelEnv)
    assert env.obs_shape == (9, 2, 4) and env.action_repeat == 2 and env.frame_stack == 3
    assert env.action_dim == 1 and env.frame_shape == (2, 4, 3)  # the simulator's, read through
    assert not hasattr(env, "no_such_hook")
    obs, rewards, infos = rollout(env, [np.ones(1)] * 10)
    assert [int(o[-1, 0, 0]) for o in obs] == [0, 2, 4, 5]  # stops at the end (step 5)
    assert rewards == pytest.approx([1 + 2, 3 + 4, 5]) and infos[-1] == {"t": 5}
    np.testing.assert_array_equal(obs[-1][:3], obs[-2][3:6])  # the stack shifts by one frame
    assert env.latest_frame().shape == (2, 4, 3) and np.all(env.latest_frame() == 5)
    env.close()
    assert sim.closed


def test_wrapper_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="action_repeat must be >= 1, got 0"):
        ActionRepeat(CountingSim(), 0)
    with pytest.raises(ValueError, match="frame_stack must be >= 1, got 0"):
        FrameStack(ActionRepeat(CountingSim(), 1), 0)
    with pytest.raises(ValueError, match="frame_stack"):
        check_wrapper_settings(2, -1)
    check_wrapper_settings(1, 1)
    with pytest.raises(RuntimeError, match="before reset"):
        FrameStack(ActionRepeat(CountingSim(), 1), 2).obs()
