"""Gymnasium adapter for any :class:`~sarl.envs.base.PixelEnv`.

``SarlGymEnv`` exposes ``Box(0, 255, (3 * stack, H, W), uint8)`` observations and
``Box(-1, 1, (action_dim,), float32)`` actions, and the gymnasium 5-tuple ``step``. ``reset(seed=s)``
reseeds the wrapped env (its ``reseed`` method) or rebuilds it through ``env_factory``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import gymnasium
import numpy as np
from gymnasium import spaces

from sarl.config import EnvConfig
from sarl.envs.base import PixelEnv


class SarlGymEnv(gymnasium.Env):
    """A gymnasium view of a PixelEnv.

    Args:
        env: the wrapped environment.
        env_factory: ``seed -> PixelEnv``, used by ``reset(seed=...)`` when ``env`` has no
            ``reseed`` method.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, env: PixelEnv, env_factory: Callable[[int], PixelEnv] | None = None) -> None:
        super().__init__()
        self.env = env
        self._factory = env_factory
        self.render_mode = "rgb_array"
        self.observation_space = spaces.Box(0, 255, shape=tuple(env.obs_shape), dtype=np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(int(env.action_dim),), dtype=np.float32)
        self._obs: np.ndarray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``seed`` restarts the env's random streams. Returns ``(obs, info)``."""
        super().reset(seed=seed)
        if seed is not None:
            reseed = getattr(self.env, "reseed", None)
            if callable(reseed):
                reseed(int(seed))
            elif self._factory is not None:
                self.env.close()
                self.env = self._factory(int(seed))
            else:
                raise ValueError(
                    f"{type(self.env).__name__} cannot be reseeded: it has no reseed() method "
                    "and SarlGymEnv got no env_factory"
                )
        self._obs = self.env.reset()
        info = dict(getattr(self.env, "last_info", {}) or {})
        return self._obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One agent step: ``(obs, reward, terminated, truncated, info)``."""
        r = self.env.step(np.asarray(action, dtype=np.float32))
        self._obs = r.obs
        return r.obs, float(r.reward), bool(r.terminated), bool(r.truncated), dict(r.info)

    def render(self) -> np.ndarray:
        """The latest frame as ``(H, W, 3)`` uint8 RGB."""
        if self._obs is None:
            raise RuntimeError("render() before reset()")
        return np.ascontiguousarray(self._obs[-3:].transpose(1, 2, 0))

    def close(self) -> None:
        """Close the wrapped env."""
        self.env.close()


def make_gym_env(cfg: EnvConfig, split: Literal["train", "unseen"] = "train", seed: int = 0) -> SarlGymEnv:
    """``make_env(cfg, split, seed)`` wrapped as a gymnasium environment."""
    from sarl.envs import make_env

    return SarlGymEnv(make_env(cfg, split, seed), env_factory=lambda s: make_env(cfg, split, s))
