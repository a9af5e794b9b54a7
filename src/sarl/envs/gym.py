"""Gymnasium adapter for any :class:`~sarl.envs.base.PixelEnv`.

``SarlGymEnv`` exposes ``Box(0, 255, (3 * stack, H, W), uint8)`` observations and
``Box(-1, 1, (action_dim,), float32)`` actions, and the gymnasium 5-tuple ``step``. ``reset(seed=s)``
reseeds the wrapped env (a :class:`~sarl.envs.capabilities.Reseedable` one) or rebuilds it through
``env_factory``.

:func:`register_envs` (run by ``import sarl``) registers ``sarl/<domain>-<task>-v0`` for every
dm_control suite task, and ``sarl/<domain>-<task>-<difficulty>-v0`` for the Distracting Control
Suite's levels (easy, medium, hard), so ``gymnasium.make("sarl/cartpole-swingup-v0", split="unseen",
image_size=64)`` builds :func:`make_gym_env` of that config (docs/envs.md, "Gymnasium ids").
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, Literal

import gymnasium
import numpy as np
from gymnasium import spaces

from sarl.config import DMCEnvConfig, EnvConfig
from sarl.config.presets import DIFFICULTIES, check_difficulty
from sarl.envs.base import PixelEnv, check_split
from sarl.envs.capabilities import Reseedable, ResetInfo


class SarlGymEnv(gymnasium.Env):
    """A gymnasium view of a PixelEnv.

    Args:
        env: the wrapped environment.
        env_factory: ``seed -> PixelEnv``, used by ``reset(seed=...)`` when ``env`` is not
            :class:`~sarl.envs.capabilities.Reseedable`.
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
            if isinstance(self.env, Reseedable):
                self.env.reseed(int(seed))
            elif self._factory is not None:
                self.env.close()
                self.env = self._factory(int(seed))
            else:
                raise ValueError(
                    f"{type(self.env).__name__} cannot be reseeded: it has no reseed() method "
                    "and SarlGymEnv got no env_factory"
                )
        self._obs = self.env.reset()
        info = dict(self.env.last_info) if isinstance(self.env, ResetInfo) else {}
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


# --------------------------------------------------------------------------------------------
# Gymnasium ids
# --------------------------------------------------------------------------------------------

#: Namespace of sarl's Gymnasium ids: ``sarl/<domain>-<task>-v0``.
GYM_NAMESPACE = "sarl"

#: Version of every registered id.
GYM_VERSION = 0

#: Every dm_control suite task (dm_control 1.0.52's ``suite.ALL_TASKS``) as ``domain-task``,
#: written out so that registering the ids imports neither dm_control nor MuJoCo;
#: ``tests/envs/test_gym.py`` checks it against the installed suite.
DMC_SUITE_TASKS: tuple[str, ...] = (
    "acrobot-swingup",
    "acrobot-swingup_sparse",
    "ball_in_cup-catch",
    "cartpole-balance",
    "cartpole-balance_sparse",
    "cartpole-swingup",
    "cartpole-swingup_sparse",
    "cartpole-three_poles",
    "cartpole-two_poles",
    "cheetah-run",
    "dog-fetch",
    "dog-run",
    "dog-stand",
    "dog-trot",
    "dog-walk",
    "finger-spin",
    "finger-turn_easy",
    "finger-turn_hard",
    "fish-swim",
    "fish-upright",
    "hopper-hop",
    "hopper-stand",
    "humanoid-run",
    "humanoid-run_pure_state",
    "humanoid-stand",
    "humanoid-walk",
    "humanoid_CMU-run",
    "humanoid_CMU-stand",
    "humanoid_CMU-walk",
    "lqr-lqr_2_1",
    "lqr-lqr_6_2",
    "manipulator-bring_ball",
    "manipulator-bring_peg",
    "manipulator-insert_ball",
    "manipulator-insert_peg",
    "pendulum-swingup",
    "point_mass-easy",
    "point_mass-hard",
    "quadruped-escape",
    "quadruped-fetch",
    "quadruped-run",
    "quadruped-walk",
    "reacher-easy",
    "reacher-hard",
    "stacker-stack_2",
    "stacker-stack_4",
    "swimmer-swimmer15",
    "swimmer-swimmer6",
    "walker-run",
    "walker-stand",
    "walker-walk",
)


def gym_id(task: str, difficulty: str | None = None) -> str:
    """The Gymnasium id of ``task`` (``domain-task``): ``sarl/<task>-v0``, or with one of the
    Distracting Control Suite's difficulty levels (:data:`~sarl.config.presets.DIFFICULTIES`)
    ``sarl/<task>-<difficulty>-v0``."""
    if difficulty is None:
        return f"{GYM_NAMESPACE}/{task}-v{GYM_VERSION}"
    check_difficulty(difficulty)
    return f"{GYM_NAMESPACE}/{task}-{difficulty}-v{GYM_VERSION}"


def make_registered(
    task: str,
    split: Literal["train", "unseen"] = "train",
    seed: int = 0,
    render_mode: str | None = None,
    **env_fields: Any,
) -> SarlGymEnv:
    """The entry point of every ``sarl/<task>-v0`` id: ``gymnasium.make(id, **kwargs)`` calls it
    with the id's ``task`` and the caller's keywords.

    Args:
        task: ``domain-task``, fixed by the id.
        split: ``train`` (training backgrounds) or ``unseen`` (held-out backgrounds).
        seed: seed of physics, backgrounds and distractions until ``reset(seed=...)``.
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns the latest frame).
        **env_fields: any :class:`~sarl.config.DMCEnvConfig` field except ``task`` (``compositing``,
            ``backgrounds``, ``video_dir``, ``image_size``, ``frame_stack``, ``action_repeat``,
            ``camera_distraction``, ``color_distraction``, ``render_quality``...), type- and
            range-checked as a config file's.

    Raises:
        TypeError: an unknown keyword (the message lists the valid ones; TorchRL's ``GymEnv``
            reads this error to drop its ``frameskip`` keyword).
        ValueError: a bad value, split or render mode.
    """
    import dataclasses

    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode={render_mode!r} is not valid; valid: [None, 'rgb_array']")
    check_split(split)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed={seed!r} must be an integer")
    names = [f.name for f in dataclasses.fields(DMCEnvConfig) if f.name != "task"]
    unknown = sorted(set(env_fields) - set(names))
    if unknown:
        what = f"keyword argument {unknown[0]!r}" if len(unknown) == 1 else f"keyword arguments {unknown}"
        raise TypeError(
            f"{gym_id(task)} got an unexpected {what}; valid: split, seed, render_mode and the "
            f"DMCEnvConfig fields {names}"
        )
    cfg = DMCEnvConfig(task=task, **env_fields)  # (checks every value)
    global _MADE_IN_PID
    if _MADE_IN_PID is not None and _MADE_IN_PID != os.getpid():
        raise RuntimeError(
            f"{gym_id(task)}: this process was forked from one (pid {_MADE_IN_PID}) that had already "
            "made a sarl env, and MuJoCo's renderer hangs in such a child (its GL state does not "
            "survive fork). Start the workers with spawn or forkserver instead: "
            "gymnasium.make_vec(id, n, vectorization_mode='async', vector_kwargs={'context': 'spawn'}) "
            "or AsyncVectorEnv(env_fns, context='spawn')"
        )
    env = make_gym_env(cfg, split, int(seed))
    _MADE_IN_PID = os.getpid()
    return env


#: The process that made a sarl env through :func:`make_registered` (``None``: none yet); a
#: forked child sees its parent's value and refuses to render (see :func:`make_registered`).
_MADE_IN_PID: int | None = None


def register_envs() -> list[str]:
    """Register ``sarl/<task>-v0`` with Gymnasium for every task of :data:`DMC_SUITE_TASKS` (the
    paper's six among them), and beside each ``sarl/<task>-<difficulty>-v0`` for the Distracting
    Control Suite's levels ``easy``, ``medium`` and ``hard`` (``DMCEnvConfig.difficulty``: DAVIS
    2017 backgrounds, so ``video_dir=`` or ``SARL_DAVIS_DIR``); ids already registered are left as
    they are. Each id's entry point
    is the string ``"sarl.envs.gym:make_registered"``: nothing of MuJoCo or dm_control is imported
    until ``gymnasium.make``. Episodes end by truncation after the task's 1000 physics steps (the
    env's own limit; no ``TimeLimit`` wrapper is added). Returns the ids."""
    from gymnasium.envs.registration import register, registry

    ids = []
    for task in DMC_SUITE_TASKS:
        for difficulty in (None, *DIFFICULTIES):
            env_id = gym_id(task, difficulty)
            kwargs: dict[str, Any] = {"task": task}
            if difficulty is not None:
                kwargs["difficulty"] = difficulty
            if env_id not in registry:
                register(id=env_id, entry_point="sarl.envs.gym:make_registered", kwargs=kwargs)
            ids.append(env_id)
    return ids
