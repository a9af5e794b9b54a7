"""SAR: Sequential Action-induced invariant Representation (the paper's "Algorithm" section).

For each window ``o_t .. o_{t+T-1}`` (inside one episode) the CURRENT policy recomputes the action
sequence ``a^s`` on the stored, un-augmented observations (paper eq 5), ``S`` frequencies
``theta ~ N(mu, sigma^2)`` give samples of its characteristic function
``Y = (cos, sin)(<theta, a^s>)`` (eqs 6-7), and a predictor ``G`` over
``[phi(aug(o_t)), embed(theta), embed(discounted r_t .. r_{t+T-1})]`` (eq 8) is regressed onto it:
``L = MSE(G_cos, Y_cos) + MSE(G_sin, Y_sin) + L_CS`` (eqs 11-12). Its gradient trains the encoder
phi and the predictor.

The paper and the authors' code (DMU-XMU/SAR) differ on several points (the table "Paper vs the
authors' code" in docs/methods/sar.md). Each point is its own option of
:class:`~sarl.config.methods.sar.SARConfig` (a settings module, without torch, which says how
``variant`` chooses their defaults); the objective keeps its resolved options as ``.options``.
"""

from __future__ import annotations

import typing
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from sarl.config.methods.cf import HeadRank, HeadSelect, InfoNCERows
from sarl.config.methods.sar import VARIANTS, SARConfig, SARCosine, SAROptions
from sarl.nets import Projection, weight_init
from sarl.objectives.base import (
    AgentModules,
    Objective,
    UpdateContext,
    augmented_conv_maps,
    augmented_copies,
    register,
    require_windows,
)
from sarl.objectives.cf import (
    CFPredictor,
    cf_loss,
    cf_target,
    discounted,
    fp32,
    sample_theta,
)
from sarl.optim import adam
from sarl.replay import Batch

__all__ = ["SAR", "VARIANTS", "ActionSampler", "SARConfig", "SAROptions", "recompute_actions", "sar_loss"]


# ------------------------------------------------------------------------------------ pure pieces
def sar_loss(
    pred_cos: torch.Tensor,
    pred_sin: torch.Tensor,
    target_cos: torch.Tensor,
    target_sin: torch.Tensor,
    *,
    cosine_loss: SARCosine = "cosine",
    temperature: float = 0.1,
    top_k: int | None = None,
    head_select: HeadSelect = "min",
    head_rank: HeadRank = "loss",
    copies: int = 1,
    infonce_rows: InfoNCERows = "per_copy",
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """SAR's loss: ``MSE(G_cos, Y_cos) + MSE(G_sin, Y_sin) + L_CS`` (paper eqs 11-12), or the
    authors' form (best ``top_k`` of H heads, InfoNCE instead of the cosine term, two copies).

    Args:
        pred_cos, pred_sin: ``(C*B, S, H)`` (or ``(C*B, S)``) float, ``G``'s outputs on ``C``
            augmented copies of the ``B`` states (copy-major rows).
        target_cos, target_sin: ``(B, S)`` float, ``Y`` (detach them for the paper variant).
        cosine_loss: ``cosine`` (paper eq 12) or ``infonce`` (authors' code).
        temperature: InfoNCE temperature.
        top_k: heads that count (``None`` = all).
        head_select: ``min`` or ``max``.
        head_rank: what ranks the InfoNCE heads: ``loss`` or the authors' ``surrogate``.
        copies: C. As the authors' code: MSE (and cosine) summed over the copies, one InfoNCE term,
            the heads ranked once on the combined values.
        infonce_rows: ``per_copy`` (each copy's InfoNCE, averaged) or ``authors`` (their rows).

    Returns:
        ``(loss, parts)`` as :func:`sarl.objectives.cf.cf_loss`.
    """
    return cf_loss(
        pred_cos,
        pred_sin,
        target_cos,
        target_sin,
        cosine_loss=cosine_loss,
        temperature=temperature,
        top_k=top_k,
        head_select=head_select,
        head_rank=head_rank,
        copies=copies,
        copy_heads="joint",
        infonce_copies="mean",
        infonce_rows=infonce_rows,
    )


@typing.runtime_checkable
class ActionSampler(typing.Protocol):
    """What :func:`recompute_actions` runs the policy with: an actor's ``sample`` method
    (:class:`sarl.nets.Actor`)."""

    def sample(
        self, h: torch.Tensor, deterministic: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]: ...


@torch.no_grad()
def recompute_actions(
    encoder: Callable[[torch.Tensor], torch.Tensor],
    actor: ActionSampler,
    seq_obs: torch.Tensor,
    seq_index: torch.Tensor | None = None,
    deterministic: bool = False,
) -> torch.Tensor:
    """The current policy's actions on stored observations (paper eq 5), without gradient.

    Overlapping windows share buffer slots. When at least a quarter of the ``B*T`` slots are
    repeats (small buffers, early in a run), each UNIQUE slot of ``seq_index`` is encoded once
    (``torch.unique`` with inverse) and its action broadcast back to every place it occurs, so a
    slot gets one action however many windows hold it. Below that the windows are encoded as they
    are: gathering the unique frames (a copy of ~64 KB per frame) costs more than encoding the
    few repeats saves (measured on CPU: a 640-frame gather ~25 ms vs ~0.13 ms per frame encoded),
    and the encoder keeps one input shape. Either way every action is a draw of the current
    policy at its step; with ``deterministic`` the two are the same numbers.

    Args:
        encoder: ``(N, C, H, W)`` uint8 -> what ``actor`` reads (the online encoder, or the
            agent's ``policy_input`` when the actor has its own projection).
        actor: has ``sample(h, deterministic) -> (action, log_prob, mean)`` (:class:`sarl.nets.Actor`).
        seq_obs: ``(B, T, C, H, W)`` uint8, un-augmented stored observations.
        seq_index: ``(B, T)`` int64 buffer slots (equal slots = equal observations); ``None``
            encodes all ``B*T``.
        deterministic: use the mean action ``tanh(mu)`` instead of a sample.

    Returns:
        ``(B, T, A)`` float32.
    """
    b, t = seq_obs.shape[:2]
    flat_obs = seq_obs.reshape(b * t, *seq_obs.shape[2:])

    def policy(obs: torch.Tensor) -> torch.Tensor:
        act, _, mean = actor.sample(encoder(obs), deterministic)
        return (mean if deterministic else act).float()

    if seq_index is None:
        return policy(flat_obs).view(b, t, -1)
    flat = seq_index.reshape(-1).to(flat_obs.device)
    uniq, inverse = torch.unique(flat, return_inverse=True)
    if 4 * uniq.numel() > 3 * flat.numel():  # under a quarter repeats: sharing does not pay
        return policy(flat_obs).view(b, t, -1)
    pos = torch.arange(flat.numel(), device=flat.device)
    first = torch.full((uniq.numel(),), flat.numel(), dtype=torch.long, device=flat.device)
    first.scatter_reduce_(0, inverse, pos, reduce="amin")  # first occurrence of each slot
    return policy(flat_obs[first])[inverse].view(b, t, -1)


# ------------------------------------------------------------------------------------------ module
@register
class SAR(Objective):
    """SAR as an objective of the one SAC learner (see the module docstring for the options).

    Parameters it owns: the predictor ``G`` (:class:`~sarl.objectives.cf.CFPredictor`), the
    theta and reward embeddings (square Linears, as the authors' ``omeg_fc`` / ``rseq_fc``), the
    mean ``theta_mu`` of theta (trainable only with ``learn_mu``) and, with
    ``theta_mode="projected"``, the action projection. With ``aux_trains_actor_trunk`` its
    optimizer also holds the actor trunk's first Linear (bound, not owned: not in its state_dict).
    """

    name = "sar"
    window_obs = ("seq_obs",)  # the policy is re-run on o_t .. o_{t+T-1} only
    Config = SARConfig

    def __init__(self, cfg: SARConfig, obs_shape: tuple[int, ...], action_dim: int, feature_dim: int):
        super().__init__(cfg, obs_shape, action_dim, feature_dim)
        o = cfg.resolved()
        self.options = o
        self.seq_len = t = cfg.window_length()
        self.weight = float(cfg.weight)
        if o.theta_mode == "projected":
            assert o.projection_dim is not None  # resolved() sets it with theta_mode="projected"
            self.action_proj: nn.Linear | None = nn.Linear(t * action_dim, o.projection_dim)
            weight_init(self.action_proj)
            theta_dim = o.projection_dim
        else:
            self.action_proj = None
            theta_dim = t * action_dim
        self.theta_dim = theta_dim
        self.theta_mu = nn.Parameter(torch.zeros(theta_dim), requires_grad=o.learn_mu)
        self.theta_embed = nn.Linear(theta_dim, theta_dim)
        self.reward_embed = nn.Linear(t, t)
        weight_init(self.theta_embed)
        weight_init(self.reward_embed)
        self.predictor = self._make_predictor(feature_dim + t)
        if o.update_order == "authors":  # their update: two batches, then an aux step on each
            self.aux_step_batches = 2
            self.aux_zero_grads = o.aux_policy_step == "momentum"

    def _make_predictor(self, state_dim: int) -> CFPredictor:
        o = self.options
        return CFPredictor(state_dim, self.theta_dim, o.hidden_dim, o.depth, o.num_heads, o.activation)

    # ---------------------------------------------------------------------------- agent hooks
    def bind(self, modules: AgentModules) -> None:
        """Take the learner's modules (SAR reads its encoder and actor). With
        ``aux_trains_actor_trunk`` the predictor's state input is the actor layer
        ``aux_actor_layer`` names, so the predictor is rebuilt to its width."""
        super().bind(modules)
        if self.options.aux_trains_actor_trunk:
            layer = self._actor_layer()
            if layer is None:  # an actor without its own projection reads the encoder's features
                return
            lin = layer.fc if isinstance(layer, Projection) else layer
            want = lin.out_features + self.seq_len
            if self.predictor.state_dim != want:
                self.predictor = self._make_predictor(want).to(lin.weight.device)

    def _actor(self) -> nn.Module:
        return self.agent_modules.need("actor", "SAR")

    def _actor_layer(self) -> Projection | nn.Linear | None:
        """The actor layer the aux loss trains: its projection (``None`` when it has none) or
        its trunk's first Linear (``aux_actor_layer``)."""
        if self.options.aux_actor_layer == "projection":
            head = getattr(self._actor(), "head", None)
            return head if isinstance(head, Projection) else None
        return self._actor_first_layer()

    def _actor_first_layer(self) -> nn.Linear:
        trunk = self._actor().trunk
        if not isinstance(trunk, nn.Sequential):
            raise TypeError(f"actor.trunk must be an nn.Sequential, got {type(trunk).__name__}")
        first = trunk[0]
        if not isinstance(first, nn.Linear):
            raise TypeError(f"actor.trunk[0] must be an nn.Linear, got {type(first).__name__}")
        return first

    def _optimizer(self, lr: float) -> torch.optim.Optimizer:
        """Adam over the owned trainable parameters, plus the actor layer the aux loss reads with
        ``aux_trains_actor_trunk`` and ``update_order="one_backward"`` (with ``"authors"`` the
        actor's own optimizer steps that layer in the aux step, as the authors' code does)."""
        params = [p for p in self.parameters() if p.requires_grad]
        o = self.options
        layer = self._actor_layer() if o.aux_trains_actor_trunk and o.update_order != "authors" else None
        if layer is not None:
            params += list(layer.parameters())
        return adam(params, lr=self.cfg.lr if self.cfg.lr is not None else lr)

    # ---------------------------------------------------------------------------- the loss
    def action_features(self, actions: torch.Tensor) -> torch.Tensor:
        """``(B, T, A)`` actions -> ``(B, D)`` the vector theta pairs with: flattened (paper) or
        projected by the learned Linear (authors' code)."""
        x = actions.flatten(1)
        return self.action_proj(x) if self.action_proj is not None else x

    def state_input(
        self, features: torch.Tensor | None, rewards: torch.Tensor, maps: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The predictor's per-state input ``[z, embed(r)]``: ``(N, F)``, ``(N, T)`` -> ``(N, F' + T)``.

        ``z = features`` (the encoder's), except with ``aux_trains_actor_trunk``:
        ``z = actor.head(maps)`` for ``aux_actor_layer="projection"`` when the actor has its own
        projection (``maps``: the ``(N, filters, h, w)`` conv maps; ``features`` unused), or
        ``z = relu(actor.trunk[0](features))`` for ``"first_layer"``."""
        z = features
        if self._reads_actor_projection():
            if maps is None:
                raise ValueError("SAR aux_actor_layer='projection' needs the conv maps of the copies")
            layer = self._actor_layer()
            assert layer is not None  # _reads_actor_projection(): the actor's Projection
            z = layer(maps)
        elif self.options.aux_trains_actor_trunk and self.options.aux_actor_layer == "first_layer":
            if features is None:
                raise ValueError("SAR aux_actor_layer='first_layer' needs the encoder's features")
            z = F.relu(self._actor_first_layer()(features))
        if z is None:
            raise ValueError("SAR's state input needs the encoder's features")
        return torch.cat([z, self.reward_embed(rewards)], dim=-1)

    def _reads_actor_projection(self) -> bool:
        """Whether the predictor reads the actor's own projection of the conv maps."""
        o = self.options
        return bool(o.aux_trains_actor_trunk) and isinstance(self._actor_layer(), Projection)

    def prepare(self, batch: Batch, policy_input: Callable[[torch.Tensor], torch.Tensor]) -> torch.Tensor:
        """The current policy's action sequences on ``batch.seq_obs`` (paper eq 5;
        :func:`recompute_actions`), ``(B, T, A)``, without gradient. With
        ``update_order="authors"`` the agent calls this when the update's batches are drawn, before
        any step (the authors compute them in ``sample_batch_with_rs1``); else :meth:`loss` does."""
        require_windows(batch, self.seq_len, "SAR", "seq_obs", "seq_reward")
        assert batch.seq_obs is not None  # require_windows
        actor = self._actor()
        if not isinstance(actor, ActionSampler):
            raise TypeError(f"SAR needs an actor with sample(h, deterministic), got {type(actor).__name__}")
        return recompute_actions(
            policy_input,
            actor,
            batch.seq_obs,
            batch.seq_index,
            deterministic=(self.options.action_mode == "mean"),
        )

    def loss(self, batch: Batch, ctx: UpdateContext) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """SAR's loss on ``batch`` (T-step windows; ``seq_obs`` ``(B, T, C, H, W)`` uint8,
        ``seq_reward`` ``(B, T)``, optional ``seq_mask``) and ``ctx.features`` ``(B, F)`` (with
        ``aux_copies > 1`` also the further copies, :func:`~sarl.objectives.base.augmented_copies`).

        Steps past a window's end (``seq_mask`` False, partial windows) are zeroed in both the
        action and the reward sequence, so they add nothing to ``<theta, a^s>``.
        """
        o = self.options
        require_windows(batch, self.seq_len, "SAR", "seq_obs", "seq_reward")
        assert batch.seq_obs is not None and batch.seq_reward is not None  # require_windows
        if ctx.features.shape[0] != batch.seq_obs.shape[0]:
            raise ValueError(
                f"ctx.features has {ctx.features.shape[0]} rows for a batch of {batch.seq_obs.shape[0]}"
            )
        if self._reads_actor_projection():  # the actor's projection reads the copies' conv maps
            maps = augmented_conv_maps(ctx, self.agent_modules.encoder, batch.obs, o.aux_copies)
            z = None
        else:
            maps = None
            encoder = self.agent_modules.encoder
            z = augmented_copies(ctx, encoder, batch.obs, o.aux_copies)  # (C*B, F), copy-major
        ref = ctx.features  # where fp32 turns autocast off

        # Paper eq 5 / authors' code: current policy on the stored, un-augmented observations
        # (computed here, or when the batch was drawn: ctx.prepared, update_order="authors").
        if ctx.prepared is not None:
            actions = ctx.prepared
        else:
            actions = self.prepare(batch, ctx.policy_input or self.agent_modules.encoder)
        rewards = batch.seq_reward.float()
        if batch.seq_mask is not None:
            m = batch.seq_mask.to(actions.dtype)
            actions, rewards = actions * m[..., None], rewards * m
        rewards = discounted(rewards, o.reward_discount)

        with fp32(ref):  # theta and the target in fp32 even under bf16 autocast
            theta = sample_theta(o.num_theta, self.theta_mu, o.theta_std)  # (S, D)
            t_cos, t_sin = cf_target(theta, self.action_features(actions), o.target_scale)  # (B, S)
        if o.target_detach:
            t_cos, t_sin = t_cos.detach(), t_sin.detach()

        state_in = self.state_input(z, rewards.repeat(o.aux_copies, 1), maps)
        p_cos, p_sin = self.predictor(state_in, self.theta_embed(theta))  # (C*B, S, H)
        with fp32(ref):
            loss, parts = sar_loss(
                p_cos.float(),
                p_sin.float(),
                t_cos,
                t_sin,
                cosine_loss=o.cosine_loss,
                temperature=o.temperature,
                top_k=o.top_k,
                head_select=o.head_select,
                head_rank=o.head_rank,
                copies=o.aux_copies,
                infonce_rows=o.infonce_rows,
            )
        metrics = {k: v.detach() for k, v in parts.items()}
        metrics["target_cos_mean"] = t_cos.detach().mean()
        if o.learn_mu:
            metrics["theta_mu_norm"] = self.theta_mu.detach().norm()
        return loss, metrics
