"""The one learner: SAC from pixels with DrQ augmentation, plus an optional objective.

Per update (docs/architecture.md, "One update"):

1. ``obs_m = aug(obs)`` for m < M, ``next_k = aug(next_obs)`` for k < K (random shift on uint8).
2. Critic target (no grad), averaged over the K augmentations (DrQ eq. 3):
   ``y = r + gamma * not_done * mean_k[min_i Qtarg_i(h'_k, a'_k) - alpha * log pi(a'_k | h'_k)]``
   with ``h'_k = target_encoder(next_k)`` for the target heads and ``a'_k ~ pi(. | encoder(next_k))``.
3. Critic loss, averaged over the M augmentations: ``mean_m sum_i (Q_i(encoder(obs_m), a) - y)^2``.
4. Objective loss on the SAME features ``encoder(obs_0)``; ``total = critic + weight * aux``;
   one backward; step the critic optimizer (encoder + Q heads) and the objective's optimizer.
   Steps 1-4 are :meth:`SACAgent.update_critic`, which returns its encoder pass
   (:class:`EncoderPass`) for step 5, :meth:`SACAgent.update_actor`.
5. Every ``actor_update_freq`` updates: actor and temperature on the DETACHED ``encoder(obs_0)``
   (``actor_head="shared"``) or the detached conv maps of the same pass through the actor's own
   Linear + LayerNorm (``"own"``, as DrQ); the actor loss reaches neither encoder nor critic:
   its gradient is taken w.r.t. the actor's parameters only. ``obs_0`` is encoded again after the
   critic step for it (``actor_features="after_critic_step"``, DrQ's order), or the critic's
   pass from before the step is reused (``"critic_pass"``).
6. An objective with ``separate_update`` (CRESP's default) adds nothing in step 4; it runs here
   instead, on the updates it asks for: its loss on fresh augmentations of its own batch (the
   second half of what :meth:`SACAgent.sample` draws), its own backward, a step of its own
   optimizer alone.
7. Every ``critic_target_update_freq`` updates: EMA of Q heads (tau 0.01) and encoder (tau 0.05).

Precision: ``fp32`` is exact; ``bf16`` runs the forward passes under bf16 autocast (losses and
optimizer state stay fp32). ``channels_last`` changes only the memory layout.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Iterator, Mapping
from contextlib import nullcontext
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sarl.augment import random_shift
from sarl.config import AgentConfig
from sarl.nets import Actor, Critic, Encoder
from sarl.objectives.base import AgentModules, Objective, UpdateContext
from sarl.optim import adam
from sarl.replay import Batch, ReplayBuffer


class NonFiniteLossError(RuntimeError):
    """A loss became NaN or infinite (:func:`check_finite_losses`)."""


def resolve_device(device: str) -> torch.device:
    """``auto`` -> CUDA when available else CPU; otherwise ``torch.device(device)`` (validated)."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        d = torch.device(device)
    except RuntimeError as e:
        raise ValueError(f"unknown device {device!r}; use auto, cpu, cuda or cuda:N") from e
    if d.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} asked for but CUDA is not available here; use cpu or auto")
    return d


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bf16 in hardware: a CUDA GPU with bf16 support (Ampere and
    newer), or a CPU with AMX tiles or AVX512-BF16. Elsewhere torch emulates bf16 through fp32
    and bf16 autocast is slower than fp32 (2.2x for DrQ's update at batch 128 on an AVX-512 Xeon
    without either; docs/performance.md; a 512^3 bf16 matmul ran at 1/30 of fp32's speed on an
    AVX2-only AMD EPYC)."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type == "cpu":
        cpu = torch.cpu
        probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
        return any(bool(getattr(cpu, name, lambda: False)()) for name in probes)
    return False


def resolve_precision(precision: str, device: torch.device) -> Literal["fp32", "bf16"]:
    """``auto`` -> ``bf16`` where ``device`` has it in hardware (:func:`native_bf16`), else
    ``fp32``; ``fp32`` and ``bf16`` as given."""
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if precision == "fp32":
        return "fp32"
    if precision == "bf16":
        return "bf16"
    raise ValueError(f"unknown precision {precision!r}; use fp32, bf16 or auto")


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """``target <- (1 - tau) * target + tau * source`` for every parameter (buffers copied)."""
    with torch.no_grad():
        tp: list[torch.Tensor] = list(target.parameters())
        sp: list[torch.Tensor] = list(source.parameters())
        torch._foreach_lerp_(tp, sp, tau)
        for tb, sb in zip(target.buffers(), source.buffers(), strict=True):
            tb.copy_(sb)


@dataclasses.dataclass(frozen=True)
class EncoderPass:
    """One pass of the online encoder over an update's augmented observations: the value the
    critic step hands the objective's context and the actor step.

    Attributes:
        obs_aug: the augmented ``(B, C, H, W)`` uint8 batches encoded, copy 0 first.
        features: ``(B, feature_dim)`` float features of copy 0, with grad.
        features_all: ``(M*B, feature_dim)`` float features of all the copies, copy-major
            (copy 0 first), with grad; ``None`` when the pass encoded copy 0 alone.
        maps_all: the conv maps ``features_all`` (or ``features``) came from, with grad; ``None``
            when the pass kept none.
        actor_in: the detached conv maps of copy 0 when the actor reads maps, else ``None``.
    """

    obs_aug: tuple[torch.Tensor, ...]
    features: torch.Tensor
    features_all: torch.Tensor | None
    maps_all: torch.Tensor | None = None
    actor_in: torch.Tensor | None = None


class SACAgent(nn.Module):
    """SAC + DrQ learner holding an encoder shared by actor and critic and at most one objective.

    Args:
        obs_shape: ``(C, H, W)`` of stacked uint8 observations.
        action_dim: size of the action vector (actions in [-1, 1]).
        cfg: the learner's hyperparameters; a field left to the method (``updates_per_step=None``)
            takes the objective's value (:meth:`sarl.config.AgentConfig.with_method_defaults`),
            which a run's resolved config (:meth:`sarl.config.TrainConfig.resolved`) holds already.
        objective: a representation objective (``None`` = DrQ).
        device: where the networks live.
    """

    def __init__(
        self,
        obs_shape: tuple[int, int, int],
        action_dim: int,
        cfg: AgentConfig,
        objective: Objective | None = None,
        device: torch.device | str = "cpu",
    ):
        super().__init__()
        self.device = torch.device(device)
        # precision "auto" becomes this device's faster one, fixed for the agent's life; the fields
        # left to the method (updates_per_step: None in an AgentConfig built directly, concrete in
        # a run's resolved config) take the objective's values
        cfg = cfg.with_method_defaults(objective.agent_overrides() if objective is not None else {})
        self.cfg = dataclasses.replace(cfg, precision=resolve_precision(cfg.precision, self.device))
        c, h, w = obs_shape
        self.obs_shape = (c, h, w)
        self.action_dim = action_dim
        self.encoder = Encoder(self.obs_shape, cfg.feature_dim, cfg.num_filters)
        own = self.encoder.repr_dim if cfg.actor_head == "own" else None
        self.actor = Actor(
            cfg.feature_dim, action_dim, cfg.hidden_dim, cfg.log_std_min, cfg.log_std_max, repr_dim=own
        )
        self.critic = Critic(cfg.feature_dim, action_dim, cfg.hidden_dim)
        self.target_encoder = copy.deepcopy(self.encoder)
        self.critic_target = copy.deepcopy(self.critic)
        for p in [*self.target_encoder.parameters(), *self.critic_target.parameters()]:
            p.requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(cfg.init_temperature)))
        self.target_entropy = -float(action_dim)
        self.objective = objective
        self.to(self.device)
        if cfg.channels_last:
            for enc in (self.encoder, self.target_encoder):
                # torch's overloads of Module.to omit memory_format, which it takes
                enc.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
                enc.channels_last = True
        if objective is not None:
            objective.bind(
                AgentModules(
                    encoder=self.encoder,
                    actor=self.actor,
                    target_encoder=self.target_encoder,
                    critic=self.critic,
                    critic_target=self.critic_target,
                )
            )
        self.critic_opt = adam([*self.encoder.parameters(), *self.critic.parameters()], lr=cfg.lr)
        self.actor_opt = adam(self.actor.parameters(), lr=cfg.lr)
        self.alpha_opt = adam([self.log_alpha], lr=cfg.alpha_lr, betas=(cfg.alpha_beta1, 0.999))
        self.objective_opt = objective.make_optimizer(cfg.lr) if objective is not None else None
        self.num_updates = 0

    # ------------------------------------------------------------------ helpers
    @property
    def alpha(self) -> torch.Tensor:
        """Current temperature ``exp(log_alpha)``."""
        return self.log_alpha.exp()

    @property
    def seq_len(self) -> int:
        """Window length the objective needs from the buffer (1 without objective)."""
        return self.objective.seq_len if self.objective is not None else 1

    @property
    def window_obs(self) -> tuple[str, ...]:
        """The window observation stacks the objective reads (what to ask the buffer for; none
        without windows)."""
        obj = self.objective
        return obj.window_obs if obj is not None and self.seq_len > 1 else ()

    def _the_objective(self) -> Objective:
        """The objective, on the paths that run only with one."""
        if self.objective is None:
            raise RuntimeError("this SACAgent has no objective")
        return self.objective

    @property
    def _fresh_objective_batch(self) -> bool:
        obj = self.objective
        return obj is not None and obj.separate_update and obj.fresh_batch

    def sample(self, replay: ReplayBuffer) -> Batch:
        """One update's batch from ``replay`` (CPU tensors): transitions, or the objective's
        windows with only the observation stacks it reads. ``2 * batch_size`` rows when the
        objective runs its own update on a batch of its own (:meth:`update` splits them)."""
        n = self.cfg.batch_size * (2 if self._fresh_objective_batch else self._batches_per_update)
        return replay.sample_for(n, self.seq_len, self.window_obs)

    @property
    def _batches_per_update(self) -> int:
        """Batches one update draws: the objective's ``aux_step_batches``, else 1."""
        return max(1, self.objective.aux_step_batches) if self.objective is not None else 1

    def _split_batch(self, batch: Batch, aux_batch: Batch | None) -> tuple[Batch, Batch]:
        """``(critic's batch, objective's own batch)``: ``aux_batch`` when given; else the two
        halves of a ``2 * batch_size``-row ``batch`` (what :meth:`sample` draws) when the
        objective wants a batch of its own; else ``batch`` for both."""
        if aux_batch is not None:
            return batch, aux_batch
        n = self.cfg.batch_size
        if self._fresh_objective_batch and batch.obs.shape[0] == 2 * n:
            return _rows(batch, 0, n), _rows(batch, n, 2 * n)
        return batch, batch

    def _autocast(self):
        if self.cfg.precision == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return nullcontext()

    def input_layout(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs`` in the encoder's memory format (channels_last on the fast path; same values)."""
        return obs.contiguous(memory_format=torch.channels_last) if self.cfg.channels_last else obs

    def augment(self, obs: torch.Tensor) -> torch.Tensor:
        """Random shift of ``(N, C, H, W)`` uint8 by up to ``aug_pad`` pixels (in the encoder's
        memory format: pass :meth:`input_layout` ``(obs)`` to transpose once for several shifts)."""
        return random_shift(self.input_layout(obs), self.cfg.aug_pad)

    def policy_input(self, obs: torch.Tensor) -> torch.Tensor:
        """What the actor reads from ``(N, C, H, W)`` uint8 observations: the online encoder's
        features (``actor_head="shared"``) or its conv maps (``"own"``). Call under no_grad or
        detach: the actor loss never trains the encoder."""
        return self.encoder.conv_maps(obs) if self.actor.reads_maps else self.encoder(obs).float()

    @torch.no_grad()
    def encode(self, obs: torch.Tensor, target: bool = False) -> torch.Tensor:
        """``(N, C, H, W)`` uint8 -> ``(N, feature_dim)`` float32 with the online/target encoder
        (no gradient: for acting and analysis)."""
        enc = self.target_encoder if target else self.encoder
        with self._autocast():
            h = enc(obs)
        return h.float()

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Action for one observation ``(C, H, W)`` uint8 -> ``(A,)`` float32 in [-1, 1]."""
        o = torch.as_tensor(obs, device=self.device).unsqueeze(0)
        with self._autocast():
            action, _, mean = self.actor.sample(self.policy_input(o), deterministic)
        return (mean if deterministic else action)[0].float().cpu().numpy()

    # ------------------------------------------------------------------ updating
    def update(self, batch: Batch, aux_batch: Batch | None = None) -> dict[str, torch.Tensor]:
        """One gradient update on ``batch`` (on this agent's device). An objective with
        ``separate_update`` and ``fresh_batch`` runs its own update on ``aux_batch``, or, when
        that is ``None``, on the second half of a ``2 * batch_size``-row ``batch`` (what
        :meth:`sample` draws; the first half feeds the critic and actor); a batch of another size
        feeds both. Returns namespaced metrics as
        detached 0-d float32 tensors (``float(m[k])`` reads one; on a GPU that waits for the
        update, so loggers accumulate them on the device: :class:`sarl.logger.MetricMeans`).
        Actor and temperature metrics (``train/actor_loss``, ``train/alpha_loss``,
        ``train/alpha``, ``train/entropy``) are present only on actor updates. A NaN or inf loss
        is not looked for here, which would wait on the device at every update: pass the metrics,
        or their means, to :func:`check_finite_losses` when you read them.
        """
        if self.objective is not None and self.objective.aux_step_batches:
            return self._update_then_aux_steps(batch)
        cfg = self.cfg
        separate = self.objective is not None and self.objective.separate_update
        if separate:
            batch, aux_batch = self._split_batch(batch, aux_batch)
        enc, metrics = self.update_critic(batch, with_objective=self.objective is not None and not separate)

        # --- actor and temperature on detached features
        if self.num_updates % cfg.actor_update_freq == 0:
            metrics.update(self.update_actor(enc))

        # --- an objective's own update: fresh augmentations, its own backward and optimizer
        if separate and self._the_objective().update_due(self.num_updates):
            assert aux_batch is not None  # _split_batch gave it
            self._separate_objective_update(aux_batch, metrics)

        self._update_targets()
        self.num_updates += 1
        return {k: torch.as_tensor(v).detach().float() for k, v in metrics.items()}

    def update_critic(
        self, batch: Batch, with_objective: bool = False
    ) -> tuple[EncoderPass, dict[str, torch.Tensor]]:
        """The critic step on ``batch``: ``aug_m`` augmentations of ``batch.obs`` and ``aug_k``
        of ``batch.next_obs``, the DrQ target over the K, the critic loss over the M on one
        online-encoder pass (:meth:`_critic_features`), one backward, a step of the critic's
        optimizer (encoder + Q heads). ``with_objective``: the objective's loss on the same pass
        (its context built from it) is added before the backward and its optimizer steps too.
        Returns the pass, for :meth:`update_actor`, and the step's metrics."""
        cfg = self.cfg
        metrics: dict[str, torch.Tensor] = {}
        obs = self.input_layout(batch.obs)
        obs_aug = [self.augment(obs) for _ in range(cfg.aug_m)]

        # --- critic target, averaged over K augmentations of the next observation (DrQ)
        next_obs = self.input_layout(batch.next_obs)
        nxt = torch.cat([self.augment(next_obs) for _ in range(cfg.aug_k)])
        target_q = self.target_q(batch.reward, batch.not_done, nxt)

        # --- critic loss over M augmentations; one encoder pass for all of them
        enc = self._critic_features(tuple(obs_aug))
        h_all = enc.features_all
        assert h_all is not None  # the critic's pass encodes all M copies
        with self._autocast():
            q1, q2 = self.critic(h_all, batch.action.repeat(cfg.aug_m, 1))
        q1, q2 = q1.float().view(cfg.aug_m, -1), q2.float().view(cfg.aug_m, -1)
        critic_loss = F.mse_loss(q1, target_q.expand_as(q1)) + F.mse_loss(q2, target_q.expand_as(q2))
        total = critic_loss
        metrics["train/critic_loss"] = critic_loss
        metrics["train/q"] = q1.mean()

        ctx = None
        if with_objective:
            ctx = self._context(enc)
            total = total + self._the_objective().weight * self._objective_loss(batch, ctx, metrics)
        self._step_critic_and_objective(total, with_objective=ctx is not None)
        if ctx is not None:
            self._the_objective().after_update(ctx)
        return enc, metrics

    def update_actor(self, enc: EncoderPass) -> dict[str, torch.Tensor]:
        """The actor and temperature step after the critic step on its pass ``enc``: on what
        :meth:`_actor_features` reads (``actor_features``), detached. Returns its metrics."""
        h, actor_in = self._actor_features(enc)
        return self._actor_step(h, actor_in)

    def _update_targets(self) -> None:
        """The soft target update of Q heads and encoder, on the updates
        ``critic_target_update_freq`` asks for."""
        cfg = self.cfg
        if self.num_updates % cfg.critic_target_update_freq == 0:
            soft_update(self.critic_target, self.critic, cfg.critic_tau)
            soft_update(self.target_encoder, self.encoder, cfg.encoder_tau)

    def _context(self, enc: EncoderPass, prepared: Any = None) -> UpdateContext:
        """The objective's context on the encoder pass ``enc`` (``prepared``: what
        :meth:`Objective.prepare` gave for its batch)."""
        return UpdateContext(
            augment=self.augment,
            features=enc.features,
            obs_aug=enc.obs_aug[0],
            step=self.num_updates,
            discount=self.cfg.discount,
            policy_input=self.policy_input,
            features_all=enc.features_all,
            maps_all=enc.maps_all,
            prepared=prepared,
        )

    def _update_then_aux_steps(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The update of an objective with ``aux_step_batches = n`` (SAR's
        ``update_order="authors"``, the authors' ``update``): ``batch`` holds ``n`` batches of
        ``batch_size`` rows (what :meth:`sample` draws). (1) The objective prepares every batch
        (SAR: the policy's action sequences, with the weights from before this update); (2) for
        each batch in turn: critic step, actor and temperature step when due, soft target update
        when due (one update counter for all of them, so every batch of an update does the same
        steps); (3) for each batch in turn: the auxiliary step (:meth:`_aux_step`). Returns the
        metrics averaged over the batches."""
        objective = self._the_objective()
        n, b = objective.aux_step_batches, self.cfg.batch_size
        if batch.obs.shape[0] != n * b:
            raise ValueError(
                f"{objective.name} with {n} batches per update needs {n} * batch_size = {n * b} "
                f"rows (SACAgent.sample draws them), got {batch.obs.shape[0]}"
            )
        parts = [_rows(batch, i * b, (i + 1) * b) for i in range(n)]
        with self._autocast():
            prepared = [objective.prepare(p, self.policy_input) for p in parts]
        steps = [self._learner_steps(p) for p in parts]
        per = [m for _, m in steps]
        for p, (obs_aug, m), prep in zip(parts, steps, prepared, strict=True):
            self._aux_step(p, obs_aug, prep, m)
        self.num_updates += 1
        keys = list(dict.fromkeys(k for m in per for k in m))
        return {
            k: torch.stack([torch.as_tensor(m[k]).detach().float() for m in per if k in m]).mean()
            for k in keys
        }

    def _learner_steps(self, batch: Batch) -> tuple[tuple[torch.Tensor, ...], dict[str, torch.Tensor]]:
        """Critic step (no objective loss), then the actor and temperature step and the soft
        target update where the update counter asks for them, on ``batch``; returns the critic's
        ``aug_m`` augmented observation batches and the steps' metrics."""
        enc, metrics = self.update_critic(batch)
        if self.num_updates % self.cfg.actor_update_freq == 0:
            metrics.update(self.update_actor(enc))
        self._update_targets()
        return enc.obs_aug, metrics

    def _aux_step(
        self,
        batch: Batch,
        obs_aug: tuple[torch.Tensor, ...],
        prepared: Any,
        metrics: dict[str, torch.Tensor],
    ) -> None:
        """The auxiliary step of :meth:`_update_then_aux_steps` on one batch: the critic's
        augmentations ``obs_aug`` of it encoded again by the current encoder (one pass, all
        copies), the objective's loss times its weight with ``ctx.prepared = prepared``, one
        backward, then the critic's optimizer (only the encoder parameters the loss reaches have a
        gradient, and only they move), the actor's and the objective's stepped. With the
        objective's ``aux_zero_grads`` the actor parameters without a gradient that the actor
        optimizer has stepped before get a zero one first (Adam moves them by momentum)."""
        ctx = self._context(self._encode(obs_aug), prepared)
        objective = self._the_objective()
        loss = objective.weight * self._objective_loss(batch, ctx, metrics)
        opts: list[torch.optim.Optimizer] = [self.critic_opt, self.actor_opt]
        if self.objective_opt is not None:
            opts.append(self.objective_opt)
        for opt in opts:
            opt.zero_grad(set_to_none=True)
        loss.backward()
        if objective.aux_zero_grads:
            for group in self.actor_opt.param_groups:
                for p in group["params"]:
                    if p.grad is None and p in self.actor_opt.state:
                        p.grad = torch.zeros_like(p)
        for opt in opts:
            opt.step()
        self.actor_opt.zero_grad(set_to_none=True)
        objective.after_update(ctx)

    def _objective_loss(
        self, batch: Batch, ctx: UpdateContext, metrics: dict[str, torch.Tensor]
    ) -> torch.Tensor:
        """The objective's loss on the update's features; its metrics go into ``metrics`` as
        ``aux/<name>/...``."""
        objective = self._the_objective()
        with self._autocast():
            aux_loss, aux_metrics = objective.loss(batch, ctx)
        aux_loss = aux_loss.float()
        name = objective.name
        metrics[f"aux/{name}/loss"] = aux_loss
        for k, v in aux_metrics.items():
            metrics[f"aux/{name}/{k}"] = v
        return aux_loss

    def _step_critic_and_objective(self, total: torch.Tensor, with_objective: bool = True) -> None:
        """One backward and the critic's and (when ``total`` holds its loss, ``with_objective``)
        the objective's steps."""
        with_objective = with_objective and self.objective is not None
        self.critic_opt.zero_grad(set_to_none=True)
        objective_opt = self.objective_opt if with_objective else None
        if objective_opt is not None:
            objective_opt.zero_grad(set_to_none=True)
        total.backward()
        self.critic_opt.step()
        if objective_opt is not None:
            objective_opt.step()

    def _separate_objective_update(self, batch: Batch, metrics: dict[str, torch.Tensor]) -> None:
        """The objective's own update on ``batch``: one fresh augmentation encoded by the current
        encoder (``ctx.features``; further copies the objective encodes itself, fresh too), its
        loss times its weight, its own backward and a step of its optimizer alone."""
        obs_aug = self.augment(self.input_layout(batch.obs))
        with self._autocast():
            maps = self.encoder.conv_maps(obs_aug)
            features = self.encoder.head(maps).float()
        enc = EncoderPass(obs_aug=(obs_aug,), features=features, features_all=None, maps_all=maps)
        ctx = self._context(enc)
        objective = self._the_objective()
        loss = objective.weight * self._objective_loss(batch, ctx, metrics)
        if self.objective_opt is not None:
            self.objective_opt.zero_grad(set_to_none=True)
            loss.backward()
            self.objective_opt.step()
        objective.after_update(ctx)

    @torch.no_grad()
    def target_q(self, reward: torch.Tensor, not_done: torch.Tensor, next_aug: torch.Tensor) -> torch.Tensor:
        """DrQ target ``(B,)`` from K augmentations of the next observation stacked as ``(K*B, C, H, W)``:
        ``r + gamma * not_done * mean_k[min_i Qtarg_i(h'_k, a'_k) - alpha * log pi(a'_k | .)]``."""
        k = next_aug.shape[0] // reward.shape[0]
        with self._autocast():
            h_next_t = self.target_encoder(next_aug).float()
            a_next, logp_next, _ = self.actor.sample(self.policy_input(next_aug))
            tq1, tq2 = self.critic_target(h_next_t, a_next.float())
        tv = torch.min(tq1, tq2).float() - self.alpha.detach() * logp_next.float()
        tv = tv.view(k, -1).mean(0)
        return reward + self.cfg.discount * not_done * tv

    def _encode(self, obs_aug: tuple[torch.Tensor, ...]) -> EncoderPass:
        """ONE online-encoder pass over the augmented batches ``obs_aug`` (each ``(B, C, H, W)``
        uint8), stacked copy-major: features and conv maps with grad, and the detached maps of
        copy 0 when the actor reads maps."""
        b = obs_aug[0].shape[0]
        with self._autocast():
            maps = self.encoder.conv_maps(torch.cat(obs_aug))
            h_all = self.encoder.head(maps).float()
            actor_in = maps[:b].detach() if self.actor.reads_maps else None
        return EncoderPass(obs_aug, features=h_all[:b], features_all=h_all, maps_all=maps, actor_in=actor_in)

    def _critic_features(self, obs_aug: tuple[torch.Tensor, ...]) -> EncoderPass:
        """The update's online-encoder pass: ONE pass over the M augmented batches ``obs_aug``
        (:meth:`_encode`) feeds the critic, the objective and (detached) the actor. (The
        benchmarks' naive baseline, ``NaiveSACAgent`` in benchmarks/naive.py, overrides this and
        :meth:`_actor_features` with the authors' separate passes.)"""
        return self._encode(obs_aug)

    def _actor_features(self, enc: EncoderPass) -> tuple[torch.Tensor, torch.Tensor | None]:
        """What the actor step reads, after the critic step on the pass ``enc``: ``(h, actor_in)``
        for :meth:`_actor_step`. ``actor_features="critic_pass"``: the features of the critic's
        own pass, detached, from before the critic step (its first augmented batch is not encoded
        again). ``"after_critic_step"``: that batch encoded again by the stepped encoder, one pass
        whose maps feed the actor's own head and whose features feed the critic (DrQ's order)."""
        if self.cfg.actor_features == "critic_pass":
            return enc.features.detach(), enc.actor_in
        with torch.no_grad(), self._autocast():
            maps = self.encoder.conv_maps(enc.obs_aug[0])
            h = self.encoder.head(maps).float()
        return h, (maps if self.actor.reads_maps else None)

    def _actor_step(self, h: torch.Tensor, actor_in: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Actor and temperature step. ``h``: detached encoder features (the critic's input);
        ``actor_in``: what the actor reads when it differs from ``h`` (detached conv maps for
        ``actor_head="own"``)."""
        with self._autocast():
            action, logp, _ = self.actor.sample(h if actor_in is None else actor_in)
            q1, q2 = self.critic(h, action.float())
        logp = logp.float()
        q = torch.min(q1, q2).float()
        actor_loss = (self.alpha.detach() * logp - q).mean()
        alpha_loss = (self.alpha * (-logp - self.target_entropy).detach()).mean()
        # Gradient w.r.t. the actor's parameters ONLY: encoder and critic get nothing from this loss.
        actor_params = [p for p in self.actor.parameters() if p.requires_grad]
        grads = torch.autograd.grad(actor_loss, actor_params)
        for p, g in zip(actor_params, grads, strict=True):
            p.grad = g
        self.actor_opt.step()
        self.actor_opt.zero_grad(set_to_none=True)
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        return {
            "train/actor_loss": actor_loss.detach(),
            "train/alpha_loss": alpha_loss.detach(),
            "train/alpha": self.alpha.detach(),
            "train/entropy": -logp.mean().detach(),
        }

    # ------------------------------------------------------------------ state
    def optimizers(self) -> Iterator[tuple[str, torch.optim.Optimizer]]:
        """``(name, optimizer)`` pairs, in a fixed order (for checkpoints)."""
        yield "critic_opt", self.critic_opt
        yield "actor_opt", self.actor_opt
        yield "alpha_opt", self.alpha_opt
        if self.objective_opt is not None:
            yield "objective_opt", self.objective_opt

    def full_state_dict(self) -> dict[str, Any]:
        """Modules, optimizers and the update counter (tensors and plain Python only)."""
        return {
            "model": self.state_dict(),
            "optimizers": {name: opt.state_dict() for name, opt in self.optimizers()},
            "num_updates": self.num_updates,
        }

    def load_full_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`full_state_dict`."""
        self.load_state_dict(state["model"])
        opts = dict(self.optimizers())
        missing = set(opts) ^ set(state["optimizers"])
        if missing:
            raise ValueError(
                f"checkpoint optimizers {sorted(state['optimizers'])} do not match "
                f"this agent's {sorted(opts)} (different method?)"
            )
        for name, opt in opts.items():
            opt.load_state_dict(state["optimizers"][name])
        self.num_updates = int(state["num_updates"])


def _rows(batch: Batch, start: int, stop: int) -> Batch:
    """Rows ``start:stop`` of every field of ``batch``."""
    values = {f.name: getattr(batch, f.name) for f in dataclasses.fields(batch)}
    rows: dict[str, Any] = {k: None if v is None else v[start:stop] for k, v in values.items()}
    return Batch(**rows)


def check_finite_losses(metrics: Mapping[str, Any], where: str = "") -> None:
    """Raise :class:`NonFiniteLossError` if a loss of ``metrics`` (a key ending in ``loss``; one
    update's metrics, or their means over many, in which a NaN or inf stays one) is not finite.
    :meth:`SACAgent.update` leaves this to its caller, so that an update never waits on the
    device: the trainer checks the means of each log row before writing it, and before each
    evaluation and checkpoint (``where`` says which updates they cover)."""
    bad = {k: float(v) for k, v in metrics.items() if k.endswith("loss") and not math.isfinite(float(v))}
    if bad:
        raise NonFiniteLossError(
            f"non-finite loss {bad}{where}. Try a lower learning rate (agent.lr), fp32 precision, "
            "or check the rewards/observations."
        )
