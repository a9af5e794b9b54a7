"""SAR as an auxiliary loss of Stable-Baselines3's SAC (the ``sb3`` extra).

:class:`SARSAC` is SB3's ``SAC`` with one addition: just before the optimizer that holds the
features extractor steps (in SAC's own ``train``), SAR's loss (:class:`sarl.objectives.sar.SAR`)
is computed on T-step windows from SB3's replay buffer and back-propagated, so its gradient is
added to the gradient of SAC's loss on the extractor's weights and that one Adam step applies
both (the sum ``L_SAC + weight * L_SAR`` of docs/methods/sar.md); SAR's own heads step their own
optimizer. SAC's losses, buffer, logging and ``save``/``load`` are SB3's; ``save`` also writes
SAR's parameters and optimizer state.

Which extractor: ``sar_extractor="critic"`` (default, as SAR's paper: the encoder the critic
loss trains) or ``"actor"``. SB3's SAC gives actor and critic separate extractors unless
``policy_kwargs={"share_features_extractor": True}``, where both names are the one shared
extractor (which SB3 trains by the actor loss only; SAR then joins the actor's step). SAR's
action sequences are always the current actor's (paper eq 5): its own extractor, ``latent_pi``,
``mu``, ``log_std`` and squashed-Gaussian sample, without gradient.

Windows: SB3's ``ReplayBuffer`` stores single transitions in ``(buffer_size, n_envs)`` ring
arrays. :func:`sample_windows` draws ``(slot, env)`` starts uniformly among those whose next
``T - 1`` transitions lie in the same episode and were all written after it: no ``dones`` (SB3
sets it at every episode end, terminal or time-out) in steps ``0 .. T-2`` of the window, and no
crossing of the ring's write position. :func:`windows_batch` gathers them into a
:class:`sarl.replay.Batch`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

try:
    from stable_baselines3 import SAC
    from stable_baselines3.common.buffers import ReplayBuffer
except ImportError as e:  # pragma: no cover - exercised by tests/test_framework_docs.py
    raise ImportError(
        f"sarl.integrations.sb3 needs Stable-Baselines3 ({e}); install the extra: pip install 'sarl[sb3]'"
    ) from e

import numpy as np
import torch
from torch import nn

from sarl.augment import random_shift
from sarl.objectives.base import AgentModules, UpdateContext, make_objective
from sarl.objectives.sar import SAR
from sarl.replay import Batch

if TYPE_CHECKING:
    from stable_baselines3.common.policies import BaseModel
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.sac.policies import Actor

__all__ = ["SARSAC", "SB3ActorPolicy", "sample_windows", "windows_batch"]


def valid_window_starts(buffer: ReplayBuffer, seq_len: int) -> tuple[np.ndarray, np.ndarray]:
    """Every ``(slot, env)`` of ``buffer`` that starts a ``seq_len``-step window inside one episode.

    Returns:
        ``(slots, envs)``, int64 arrays of equal length (empty when there is none).
    """
    size = buffer.buffer_size
    n = size if buffer.full else buffer.pos
    if n < seq_len:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    oldest = buffer.pos if buffer.full else 0
    order = (oldest + np.arange(n)) % size  # slots from the oldest to the newest
    ends = buffer.dones[order] > 0  # (n, n_envs): an episode ends after this step
    # ends inside steps 0 .. T-2 of a window starting at j: cumsum differences
    c = np.concatenate([np.zeros((1, ends.shape[1]), np.int64), np.cumsum(ends, 0)])
    starts = np.arange(n - seq_len + 1)
    crossing = c[starts + seq_len - 1] - c[starts]  # (n - T + 1, n_envs)
    j, e = np.nonzero(crossing == 0)
    return order[j].astype(np.int64), e.astype(np.int64)


def sample_windows(
    buffer: ReplayBuffer, batch_size: int, seq_len: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``batch_size`` window starts drawn uniformly, with replacement, from
    :func:`valid_window_starts`.

    Raises:
        ValueError: the buffer holds no ``seq_len``-step window inside one episode.
    """
    slots, envs = valid_window_starts(buffer, seq_len)
    if slots.size == 0:
        stored = (buffer.buffer_size if buffer.full else buffer.pos) * buffer.n_envs
        raise ValueError(
            f"SAR needs windows of {seq_len} steps inside one episode; the replay buffer's "
            f"{stored} transitions hold none. Collect more steps before updates start "
            f"(SAC's learning_starts > {seq_len}) or use episodes of at least {seq_len} steps"
        )
    pick = rng.integers(0, slots.size, size=batch_size)
    return slots[pick], envs[pick]


def windows_batch(
    buffer: ReplayBuffer, slots: np.ndarray, envs: np.ndarray, seq_len: int, device: torch.device | str
) -> Batch:
    """The windows starting at ``(slots, envs)`` as a :class:`sarl.replay.Batch` on ``device``:
    ``seq_obs`` ``(B, T, C, H, W)``, ``seq_action``, ``seq_reward``, ``seq_not_done`` and
    ``seq_index`` (``slot * n_envs + env``: equal for equal stored observations), plus the first
    transition of each window (``next_obs`` from SB3's ``next_observations``, or the next slot's
    observation when the buffer was built with ``optimize_memory_usage``)."""
    size = buffer.buffer_size
    seq = (slots[:, None] + np.arange(seq_len)[None, :]) % size  # (B, T)
    env = np.broadcast_to(envs[:, None], seq.shape)
    not_done = 1.0 - buffer.dones[seq, env] * (1.0 - buffer.timeouts[seq, env])
    if buffer.optimize_memory_usage:
        next_obs = buffer.observations[(slots + 1) % size, envs]
    else:
        next_obs = buffer.next_observations[slots, envs]

    def t(x: np.ndarray, dtype: torch.dtype | None = None) -> torch.Tensor:
        out = torch.as_tensor(np.ascontiguousarray(x))
        return (out if dtype is None else out.to(dtype)).to(device)

    seq_obs = t(buffer.observations[seq, env])
    seq_action = t(buffer.actions[seq, env].reshape(*seq.shape, -1), torch.float32)
    seq_reward = t(buffer.rewards[seq, env], torch.float32)
    seq_not_done = t(not_done, torch.float32)
    return Batch(
        obs=seq_obs[:, 0],
        action=seq_action[:, 0],
        reward=seq_reward[:, 0],
        not_done=seq_not_done[:, 0],
        next_obs=t(next_obs),
        index=t(seq[:, 0] * buffer.n_envs + envs, torch.int64),
        seq_obs=seq_obs,
        seq_action=seq_action,
        seq_reward=seq_reward,
        seq_not_done=seq_not_done,
        seq_index=t(seq * buffer.n_envs + env, torch.int64),
    )


class SB3ActorPolicy(nn.Module):
    """SB3's SAC actor as the policy SAR re-runs: ``sample(h, deterministic)`` on the actor
    extractor's features ``h`` -> ``(action, log_prob, tanh(mean))``, through the actor's
    ``latent_pi``, ``mu``, ``log_std`` and squashed-Gaussian distribution. ``trunk`` is the actor's
    ``latent_pi`` (its first layer is what SAR's ``aux_trains_actor_trunk`` option trains)."""

    def __init__(self, actor: Actor) -> None:
        super().__init__()
        self.actor = actor
        self.trunk = actor.latent_pi

    def sample(
        self, h: torch.Tensor, deterministic: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One action per row of ``h``: sampled (or the mean), its log-probability, the mean."""
        from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
        from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN

        # SB3 types these for gSDE (use_sde=True), which SARSAC refuses
        dist, log_std_net = self.actor.action_dist, self.actor.log_std
        if not isinstance(dist, SquashedDiagGaussianDistribution) or not isinstance(log_std_net, nn.Linear):
            raise TypeError("SB3ActorPolicy needs an SB3 SAC actor without gSDE (use_sde=False)")
        latent = self.actor.latent_pi(h)
        mean = self.actor.mu(latent)
        log_std = torch.clamp(log_std_net(latent), LOG_STD_MIN, LOG_STD_MAX)
        action, log_prob = dist.log_prob_from_params(mean, log_std)
        mean_action = torch.tanh(mean)
        return (mean_action if deterministic else action), log_prob.reshape(-1, 1), mean_action


class _Features(nn.Module):
    """``obs -> model.extract_features(obs, extractor)``: SB3's preprocessing (uint8 images / 255)
    then the extractor, with gradient."""

    def __init__(self, model: BaseModel, extractor: BaseFeaturesExtractor) -> None:
        super().__init__()
        self.model = model
        self.extractor = extractor

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.model.extract_features(obs, self.extractor)


class SARSAC(SAC):
    """SB3's SAC with SAR's loss added to the features extractor's gradient (module docstring).

    Args:
        policy, env: as ``SAC`` (e.g. ``"CnnPolicy"`` and a ``sarl/<task>-v0`` env).
        sar_options: SAR's options (:class:`sarl.objectives.sar.SARConfig` fields; ``{}``: the
            paper's). ``weight`` scales SAR's loss, ``lr`` its heads' learning rate.
        sar_extractor: ``critic`` or ``actor``: whose features extractor SAR trains.
        sar_aug_pad: DrQ random-shift padding of SAR's pass over ``o_t`` (0: no augmentation;
            SB3's SAC itself does not augment).
        sar_batch_size: windows per SAR loss; ``None``: SAC's ``batch_size``.
        **sac_kwargs: every other ``SAC`` argument.

    Attributes:
        sar: the :class:`~sarl.objectives.sar.SAR` module (saved with the model as ``sar``).
        sar_optimizer: Adam over SAR's own parameters (saved as ``sar_optimizer``).
        sar_updates: SAR steps taken (one per SAC gradient step).
        sar_metrics: the last SAR step's metrics (floats), also logged as ``train/sar_<name>``.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        *,
        sar_options: dict[str, Any] | None = None,
        sar_extractor: Literal["critic", "actor"] = "critic",
        sar_aug_pad: int = 4,
        sar_batch_size: int | None = None,
        _init_setup_model: bool = True,
        **sac_kwargs: Any,
    ) -> None:
        if sar_extractor not in ("critic", "actor"):
            raise ValueError(f"sar_extractor={sar_extractor!r} is not valid; valid: ['critic', 'actor']")
        if isinstance(sar_aug_pad, bool) or not isinstance(sar_aug_pad, int) or sar_aug_pad < 0:
            raise ValueError(f"sar_aug_pad={sar_aug_pad!r} must be an integer >= 0")
        if sar_batch_size is not None and (not isinstance(sar_batch_size, int) or sar_batch_size < 2):
            raise ValueError(f"sar_batch_size={sar_batch_size!r} must be an integer >= 2 or None")
        self.sar_options = dict(sar_options or {})
        self.sar_extractor = sar_extractor
        self.sar_aug_pad = sar_aug_pad
        self.sar_batch_size = sar_batch_size
        super().__init__(policy, env, _init_setup_model=False, **sac_kwargs)
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ set-up (also on load)
    def _setup_model(self) -> None:
        super()._setup_model()
        if self.use_sde:
            raise ValueError("SARSAC does not support use_sde=True: SAR re-samples the actor's Gaussian")
        shape = getattr(self.observation_space, "shape", None)
        if shape is None or len(shape) != 3:
            raise ValueError(
                f"SARSAC needs image observations (C, H, W); got observation space {self.observation_space}"
            )
        owner = self.critic if self.sar_extractor == "critic" else self.actor
        extractor = owner.features_extractor
        self._sar_encoder = _Features(owner, extractor)
        self._sar_policy = SB3ActorPolicy(self.actor)
        action_shape = self.action_space.shape
        if action_shape is None:
            raise ValueError(f"SARSAC needs a Box action space; got {self.action_space}")
        action_dim = int(np.prod(action_shape))
        sar = make_objective("sar", self.sar_options, tuple(shape), action_dim, int(extractor.features_dim))
        assert isinstance(sar, SAR)  # make_objective("sar", ...) builds one
        self.sar = sar.to(self.device)
        self.sar.bind(AgentModules(encoder=self._sar_encoder, actor=self._sar_policy))
        sar_optimizer = self.sar.make_optimizer(lr=float(self.lr_schedule(1)))
        assert sar_optimizer is not None  # SAR has heads of its own
        self.sar_optimizer = sar_optimizer
        first = next(extractor.parameters())
        holders = [o for o in (self.critic.optimizer, self.actor.optimizer) if _holds(o, first)]
        if not holders:
            raise RuntimeError(f"no SAC optimizer holds the {self.sar_extractor}'s features extractor")
        self._sar_step_owner = holders[0]
        self._sar_hook = holders[0].register_step_pre_hook(self._sar_pre_step)
        self._sar_rng = np.random.default_rng(self.seed)
        self.sar_updates = getattr(self, "sar_updates", 0)
        self.sar_metrics: dict[str, float] = {}

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "_sar_encoder",
            "_sar_policy",
            "_sar_step_owner",
            "_sar_hook",
            "_sar_rng",
            "sar_metrics",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "sar", "sar_optimizer"], variables

    # ------------------------------------------------------------------ the loss
    def sar_loss(self) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """SAR's loss on a fresh sample of windows (graph to the chosen extractor and SAR's
        heads) and its metrics."""
        b = self.sar_batch_size or self.batch_size
        if self.replay_buffer is None:
            raise RuntimeError("SARSAC.sar_loss needs the replay buffer (set up by SAC's _setup_model)")
        slots, envs = sample_windows(self.replay_buffer, b, self.sar.seq_len, self._sar_rng)
        batch = windows_batch(self.replay_buffer, slots, envs, self.sar.seq_len, self.device)

        def augment(x: torch.Tensor) -> torch.Tensor:
            return random_shift(x, self.sar_aug_pad)

        obs_aug = augment(batch.obs)
        ctx = UpdateContext(
            augment=augment,
            features=self._sar_encoder(obs_aug),
            obs_aug=obs_aug,
            step=self.sar_updates,
            discount=self.gamma,
            policy_input=lambda obs: self.actor.extract_features(obs, self.actor.features_extractor),
        )
        return self.sar.loss(batch, ctx)

    def _sar_pre_step(self, optimizer: torch.optim.Optimizer, args: Any, kwargs: Any) -> None:
        """Runs before the extractor's optimizer steps: adds SAR's gradient, steps SAR's heads."""
        loss, metrics = self.sar_loss()
        self.sar_optimizer.zero_grad(set_to_none=True)
        (self.sar.weight * loss).backward()
        self.sar_optimizer.step()
        self.sar_updates += 1
        self.sar_metrics = {k: float(v) for k, v in metrics.items()}
        self.sar_metrics["loss"] = float(loss.detach())
        if getattr(self, "_logger", None) is not None:
            for k, v in self.sar_metrics.items():
                self.logger.record(f"train/sar_{k}", v)


def _holds(optimizer: torch.optim.Optimizer, param: torch.Tensor) -> bool:
    return any(p is param for group in optimizer.param_groups for p in group["params"])
