"""SAR as a TorchRL ``LossModule`` (the ``torchrl`` extra), to add to ``SACLoss``'s losses.

:class:`SARLoss` reads T-step windows from a TensorDict of batch shape ``(B, T)`` (e.g. a
``TensorDictReplayBuffer`` with ``SliceSampler(slice_len=T, end_key=("next", "done"),
strict_length=True)``, its sample reshaped to ``(B, T)``) and returns ``loss_sar``, SAR's loss
(:class:`sarl.objectives.sar.SAR`) times its weight, with SAR's metrics as ``sar_<name>``
(detached). Its gradient reaches the ``encoder`` you give it and SAR's own heads; the action
sequences come from your actor network, re-run without gradient on the window's observations
(paper eq 5). ``SARLoss.parameters()`` are SAR's own heads only (the encoder and the actor are
referenced, not registered), so one optimizer over ``[*sac_loss.parameters(),
*sar_loss.parameters()]`` steps everything once per update: ``SACLoss`` keeps the actor's
parameters as they are, so an encoder inside the actor network gets SAC's actor gradient and
SAR's gradient summed. docs/own_agent.md shows it with ``SACLoss``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

try:
    from tensordict import TensorDict, TensorDictBase
    from tensordict.nn import TensorDictModule
    from tensordict.utils import NestedKey
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from torchrl.objectives import LossModule
except ImportError as e:  # pragma: no cover - exercised by tests/test_framework_docs.py
    raise ImportError(
        f"sarl.integrations.torchrl needs TorchRL ({e}); install the extra: pip install 'sarl[torchrl]'"
    ) from e

import torch
from torch import nn

from sarl.augment import random_shift
from sarl.objectives.base import AgentModules, UpdateContext, make_objective
from sarl.objectives.sar import SAR
from sarl.replay import Batch

__all__ = ["SARLoss", "TorchRLActorPolicy"]


class TorchRLActorPolicy(nn.Module):
    """A TorchRL actor (``TensorDictModule`` from observations to actions, e.g. a
    ``ProbabilisticActor``) as the policy SAR re-runs: ``sample(obs, deterministic)`` writes
    ``obs`` under ``observation_key``, runs the actor under ``ExplorationType.RANDOM`` (a sample)
    or ``DETERMINISTIC`` and returns its ``action_key`` as action and mean (the log-probability,
    which SAR does not read, is returned as zeros)."""

    def __init__(self, actor: TensorDictModule, observation_key: NestedKey, action_key: NestedKey) -> None:
        super().__init__()
        self.actor = actor
        self.observation_key = observation_key
        self.action_key = action_key

    def sample(
        self, obs: torch.Tensor, deterministic: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The actor's action on each row of ``obs``."""
        kind = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        td = TensorDict({self.observation_key: obs}, batch_size=[obs.shape[0]], device=obs.device)
        with set_exploration_type(kind):
            action = self.actor(td).get(self.action_key)
        return action, torch.zeros(obs.shape[0], 1, device=obs.device), action


class SARLoss(LossModule):
    """SAR's loss on T-step windows of a TensorDict (module docstring).

    Args:
        encoder: ``(N, C, H, W)`` uint8 observations -> ``(N, feature_dim)`` features, trained by
            SAR (e.g. the encoder inside your actor network).
        actor_network: the TorchRL actor whose actions SAR predicts (reads the observation key,
            writes the action key).
        action_dim: size of the action.
        feature_dim: size of the encoder's output.
        sar_options: SAR's options (:class:`sarl.objectives.sar.SARConfig` fields; ``{}``: the
            paper's; ``weight`` scales ``loss_sar``).
        aug_pad: DrQ random-shift padding of the encoder's pass over ``o_t`` (0: none).

    Keys (``set_keys``): ``observation`` (``"observation"``), ``reward`` (``("next",
    "reward")``), ``done`` (``("next", "done")``: windows must not end an episode before their
    last step), ``action`` (``"action"``: what the actor writes).
    """

    @dataclass
    class _AcceptedKeys:
        """The TensorDict keys SARLoss reads (``set_keys(observation=..., ...)``)."""

        observation: NestedKey = "observation"
        reward: NestedKey = ("next", "reward")
        done: NestedKey = ("next", "done")
        action: NestedKey = "action"

    default_keys = _AcceptedKeys
    out_keys = ["loss_sar"]

    def __init__(
        self,
        encoder: nn.Module,
        actor_network: TensorDictModule,
        action_dim: int,
        feature_dim: int,
        *,
        sar_options: dict[str, Any] | None = None,
        aug_pad: int = 4,
    ) -> None:
        super().__init__()
        if isinstance(aug_pad, bool) or not isinstance(aug_pad, int) or aug_pad < 0:
            raise ValueError(f"aug_pad={aug_pad!r} must be an integer >= 0")
        self.aug_pad = aug_pad
        sar = make_objective("sar", dict(sar_options or {}), (), int(action_dim), int(feature_dim))
        assert isinstance(sar, SAR)  # make_objective("sar", ...) builds one
        self.sar = sar
        # referenced in a plain dict, not registered: their parameters belong to the caller's
        # other losses (and optimizer)
        keys = self.tensor_keys
        policy = TorchRLActorPolicy(actor_network, keys.observation, keys.action)
        self._refs: dict[str, Any] = {"encoder": encoder, "policy": policy}
        self.sar.bind(AgentModules(encoder=encoder, actor=policy))
        self._step = 0

    @property
    def seq_len(self) -> int:
        """T, the window length ``forward`` expects."""
        return self.sar.seq_len

    def _actor_policy(self) -> TorchRLActorPolicy:
        """The policy SAR is bound to, reading the keys set now (``set_keys``)."""
        keys = self.tensor_keys
        policy: TorchRLActorPolicy = self._refs["policy"]
        policy.observation_key, policy.action_key = keys.observation, keys.action
        return policy

    def _forward_value_estimator_keys(self, **kwargs: Any) -> None:
        """No value estimator: nothing to pass on when keys change."""

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """``loss_sar`` (scalar, with gradient) and ``sar_<metric>`` (detached) of the windows in
        ``tensordict`` (batch shape ``(B, T)``, ``T = seq_len``).

        Raises:
            ValueError: wrong batch shape, or a window whose episode ends before its last step.
        """
        keys = self.tensor_keys
        t = self.seq_len
        if tensordict.batch_dims != 2 or tensordict.batch_size[1] != t:
            raise ValueError(
                f"SARLoss needs windows of batch shape (B, {t}); got {tuple(tensordict.batch_size)}. "
                f"Sample with SliceSampler(slice_len={t}, strict_length=True) and reshape(-1, {t})"
            )
        seq_obs = tensordict.get(keys.observation)
        reward = tensordict.get(keys.reward)
        reward = reward.reshape(*tensordict.batch_size, -1)[..., 0].float()
        done = tensordict.get(keys.done, None)
        if done is not None and bool(done.reshape(*tensordict.batch_size, -1)[:, : t - 1].any()):
            raise ValueError(
                f"a window crosses an episode end ({keys.done} is set before its last step); sample "
                f"windows inside one episode: SliceSampler(slice_len={t}, end_key={keys.done!r}, "
                "strict_length=True)"
            )
        obs = seq_obs[:, 0]
        b = obs.shape[0]
        zeros = torch.zeros(b, device=obs.device)
        batch = Batch(
            obs=obs,
            action=torch.zeros(b, self.sar.action_dim, device=obs.device),
            reward=reward[:, 0],
            not_done=zeros + 1.0,
            next_obs=obs,
            index=torch.arange(b, device=obs.device),
            seq_obs=seq_obs,
            seq_reward=reward,
        )
        encoder = self._refs["encoder"]

        def augment(x: torch.Tensor) -> torch.Tensor:
            return random_shift(x, self.aug_pad)

        obs_aug = augment(obs)
        self._actor_policy()  # SAR's policy reads the keys set now
        ctx = UpdateContext(
            augment=augment,
            features=encoder(obs_aug),
            obs_aug=obs_aug,
            step=self._step,
            discount=self.sar.options.reward_discount,
            policy_input=lambda x: x,  # the TorchRL actor reads observations itself
        )
        loss, metrics = self.sar.loss(batch, ctx)
        self._step += 1
        out = {"loss_sar": self.sar.weight * loss}
        out.update({f"sar_{k}": v.detach() for k, v in metrics.items()})
        return TensorDict(out, batch_size=[])
