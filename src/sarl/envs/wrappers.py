"""The two wrappers every sarl environment is made of: action repeat and frame stacking.

Each environment is a *simulator* (:class:`Simulator`: one simulator step at a time, rendering only
when asked) inside ``FrameStack(ActionRepeat(simulator, action_repeat), frame_stack)``, as in
drqv2's ``ActionRepeatWrapper``/``FrameStackWrapper``. The split keeps the one thing that makes
pixel environments fast: an agent step runs ``action_repeat`` simulator steps and renders ONCE,
at the end (dm_control's ``pixels.Wrapper`` under an action repeat renders on every physics step).

* :class:`ActionRepeat`: ``begin_step(action)`` once (the action is checked and decoded once), up
  to ``action_repeat`` ``sim_step(command)`` calls with the rewards summed (stopping at an episode
  end), then ``end_step()`` once: the one render and the step's info. Its observations are single
  frames, channels first (``(3, H, W)``: simulators render ``(H, W, 3)`` images).
* :class:`FrameStack`: the last ``k`` frames, oldest first: ``(3k, H, W)`` uint8; ``reset`` repeats
  the first frame ``k`` times.

The simulators: :class:`sarl.envs.dmc.DMCSimulator`,
:class:`sarl.envs.driving.highway.HighwaySimulator`, :class:`sarl.envs.driving.carla_env.CarlaSimulator`
(docs/envs.md, docs/driving.md). Like drqv2's wrappers, a wrapper reads the attributes it does not
have itself from the environment it wraps (a DMC env's ``env.physics`` is its simulator's);
assigning an attribute on a wrapper sets it on the wrapper only. Reading through is no
declaration: an environment's capabilities (:mod:`sarl.envs.capabilities`: resumable streams,
re-rendering, ...) are declared and defined by its own class.

:class:`EnvThread` runs a whole environment on a thread of its own, so the training loop can step
it while an update runs.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sarl.envs.base import StepResult


@dataclass(frozen=True)
class SimStep:
    """What :meth:`Simulator.sim_step` returns for one simulator step.

    Attributes:
        reward: this simulator step's reward.
        terminated: the MDP ended at this step (bootstrap with 0).
        truncated: the episode was cut at this step (time limit, stuck, ...).
    """

    reward: float
    terminated: bool
    truncated: bool

    @property
    def done(self) -> bool:
        """Episode over (terminated or truncated)."""
        return self.terminated or self.truncated


@runtime_checkable
class Simulator(Protocol):
    """What :class:`ActionRepeat` drives: simulator steps that do not render, and one render per
    agent step.

    Attributes:
        action_dim: size of the agent's action vector.
        frame_shape: ``(H, W, 3)``, the shape of every frame (uint8 RGB).
    """

    action_dim: int
    frame_shape: tuple[int, int, int]

    def reset(self) -> np.ndarray:
        """Start a new episode; returns its first frame, ``frame_shape`` uint8."""
        ...

    def begin_step(self, action: np.ndarray) -> Any:
        """Start an agent step: check and decode ``action`` (once per agent step) and return the
        command that each of its simulator steps applies. Raises if no episode is running."""
        ...

    def sim_step(self, command: Any) -> SimStep:
        """One simulator step with ``command``, WITHOUT rendering."""
        ...

    def end_step(self) -> tuple[np.ndarray, dict[str, Any]]:
        """Finish the agent step: whatever happens once per agent step, the ONE render, and the
        step's info. Returns ``(frame, info)``, the frame ``frame_shape`` uint8."""
        ...

    def close(self) -> None:
        """Free the simulator's resources."""
        ...


def check_wrapper_settings(action_repeat: int, frame_stack: int) -> None:
    """Raise ``ValueError`` unless ``action_repeat >= 1`` and ``frame_stack >= 1``.

    The wrappers call it; an environment whose simulator is expensive to start (a CARLA connection)
    calls it before starting one.
    """
    if action_repeat < 1:
        raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")
    if frame_stack < 1:
        raise ValueError(f"frame_stack must be >= 1, got {frame_stack}")


def _channels_first(frame: np.ndarray) -> np.ndarray:
    # One contiguous copy per frame: concatenating C-contiguous frames gives a C-contiguous stack
    # (numpy keeps the inputs' layout, so stacking transposed views would not).
    return np.ascontiguousarray(frame.transpose(2, 0, 1))


class _Wrapper:
    """Holds ``env`` and reads the attributes it lacks from it (drqv2's ``__getattr__``)."""

    env: Any

    def __getattr__(self, name: str) -> Any:
        # Called only for names not found on the wrapper itself.
        if name == "env" or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.env, name)

    def close(self) -> None:
        """Close the wrapped environment."""
        self.env.close()


class ActionRepeat(_Wrapper):
    """Repeat each action for ``action_repeat`` simulator steps, summing the rewards, with one
    render at the end; an episode end stops the repeat early.

    Observations are single frames, channels first: ``(3, H, W)`` uint8 (C-contiguous).

    Args:
        sim: the :class:`Simulator`.
        action_repeat: simulator steps per agent step (>= 1).

    Attributes:
        obs_shape: ``(3, H, W)``.
        action_repeat: as given.
    """

    def __init__(self, sim: Simulator, action_repeat: int) -> None:
        check_wrapper_settings(action_repeat, 1)
        self.env = sim
        self.action_repeat = int(action_repeat)
        h, w, c = sim.frame_shape
        self.obs_shape: tuple[int, int, int] = (c, h, w)

    def reset(self) -> np.ndarray:
        """Start an episode; returns its first frame, ``(3, H, W)`` uint8."""
        return _channels_first(self.env.reset())

    def step(self, action: np.ndarray) -> StepResult:
        """One agent step: ``begin_step``, up to ``action_repeat`` ``sim_step`` calls (rewards summed,
        stopping at an episode end), ``end_step`` (the one render)."""
        command = self.env.begin_step(action)
        reward = 0.0
        for _ in range(self.action_repeat):
            sub = self.env.sim_step(command)
            reward += sub.reward
            if sub.done:
                break
        frame, info = self.env.end_step()
        return StepResult(_channels_first(frame), reward, sub.terminated, sub.truncated, info)


class FrameStack(_Wrapper):
    """The last ``frame_stack`` observations of ``env`` (single frames, ``(3, H, W)`` uint8, e.g. an
    :class:`ActionRepeat`), stacked: ``(3 * frame_stack, H, W)`` uint8, oldest first. After ``reset``
    the first frame fills the stack.

    Args:
        env: the environment whose frames are stacked.
        frame_stack: frames per observation (>= 1).

    Attributes:
        obs_shape: ``(3 * frame_stack, H, W)``.
        frame_stack: as given.
    """

    def __init__(self, env: ActionRepeat, frame_stack: int) -> None:
        check_wrapper_settings(1, frame_stack)
        self.env = env
        self.frame_stack = int(frame_stack)
        self._one_frame = tuple(env.obs_shape)
        c, h, w = self._one_frame
        self.obs_shape: tuple[int, int, int] = (c * self.frame_stack, h, w)
        self._frames: deque[np.ndarray] = deque(maxlen=self.frame_stack)

    def _check(self, frame: np.ndarray) -> np.ndarray:
        if frame.shape != self._one_frame or frame.dtype != np.uint8:
            raise ValueError(f"frame must be {self._one_frame} uint8, got {frame.shape} {frame.dtype}")
        return frame

    def reset(self) -> np.ndarray:
        """Start an episode; returns the first frame repeated ``frame_stack`` times."""
        first = self._check(self.env.reset())
        self._frames.clear()
        self._frames.extend([first] * self.frame_stack)
        return self.obs()

    def step(self, action: np.ndarray) -> StepResult:
        """One agent step of ``env``; its frame enters the stack, the oldest leaves."""
        r = self.env.step(action)
        self._frames.append(self._check(r.obs))
        return StepResult(self.obs(), r.reward, r.terminated, r.truncated, r.info)

    def obs(self) -> np.ndarray:
        """The current observation, ``(3 * frame_stack, H, W)`` uint8 (a new C-contiguous array)."""
        if not self._frames:
            raise RuntimeError("FrameStack.obs() before reset()")
        return np.concatenate(list(self._frames), axis=0)

    def latest_frame(self) -> np.ndarray:
        """The newest frame as an image, ``(H, W, 3)`` uint8 (a copy)."""
        if not self._frames:
            raise RuntimeError("FrameStack.latest_frame() before reset()")
        return self._frames[-1].transpose(1, 2, 0).copy()


class EnvThread:
    """Runs every call of one environment on a dedicated thread (its GL context lives there), so
    the training loop can step it while an update runs: ``step_async(a)`` returns a future.

    Safe because the update samples the buffer before the new transition is added, exactly as in
    the sequential order (act -> update -> step -> add).
    """

    def __init__(self, factory: Any):
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sarl-env")
        self.env = self._pool.submit(factory).result()
        self.obs_shape, self.action_dim = self.env.obs_shape, self.env.action_dim
        self.action_repeat = self.env.action_repeat

    def reset(self) -> np.ndarray:
        return self._pool.submit(self.env.reset).result()

    def step_async(self, action: np.ndarray) -> Any:
        return self._pool.submit(self.env.step, action)

    def step(self, action: np.ndarray) -> Any:
        return self.step_async(action).result()

    def close(self) -> None:
        try:
            self._pool.submit(self.env.close).result()
        finally:
            self._pool.shutdown(wait=True)
