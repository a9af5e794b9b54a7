"""The environment interface every sarl environment implements (DMC, driving).

A :class:`PixelEnv` returns stacked uint8 frames, channels first: ``(3 * frame_stack, H, W)``.
Actions are float32 in ``[-1, 1]^action_dim``. One ``step`` = ``action_repeat`` simulator steps
with ONE render (at the end) and the rewards summed. Every sarl environment is a simulator inside
the same two wrappers, ``FrameStack(ActionRepeat(simulator))`` (:mod:`sarl.envs.wrappers`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

#: The two splits: the training distractions and the held-out (unseen) ones.
Split = Literal["train", "unseen"]
SPLITS: tuple[str, ...] = ("train", "unseen")


def check_split(split: str) -> str:
    """Return ``split`` if it is ``train`` or ``unseen``, else raise ``ValueError``."""
    if split not in SPLITS:
        raise ValueError(f"split {split!r} is not valid; valid: {list(SPLITS)}")
    return split


@dataclass
class StepResult:
    """What :meth:`PixelEnv.step` returns.

    Attributes:
        obs: ``(3 * frame_stack, H, W)`` uint8, the stacked frames after the step.
        reward: reward summed over the action repeat.
        terminated: the MDP ended (bootstrap with 0). DMC tasks never terminate.
        truncated: the episode was cut by a time limit (bootstrap as usual).
        info: extra per-step data (e.g. driving metrics, ``background`` name).
    """

    obs: np.ndarray
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def done(self) -> bool:
        """Episode over (terminated or truncated)."""
        return self.terminated or self.truncated


@runtime_checkable
class PixelEnv(Protocol):
    """Pixel environment protocol.

    Attributes:
        obs_shape: ``(3 * frame_stack, H, W)``.
        action_dim: size of the action vector.
        action_repeat: simulator steps per agent step.
    """

    obs_shape: tuple[int, int, int]
    action_dim: int
    action_repeat: int

    def reset(self) -> np.ndarray:
        """Start a new episode; returns the stacked first observation (first frame repeated)."""
        ...

    def step(self, action: np.ndarray) -> StepResult:
        """Apply ``action`` (float32 ``(action_dim,)`` in [-1, 1]) for ``action_repeat`` steps."""
        ...

    def close(self) -> None:
        """Free rendering contexts and file handles."""
        ...
