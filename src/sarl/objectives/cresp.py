"""CRESP (Yang et al. 2022): characteristic functions of reward sequence distributions.

For each window the predictor ``G`` sees ``[phi(aug(o_t)), a_t .. a_{t+T-1}, theta]`` (the STORED
actions, not recomputed) and predicts the characteristic function of the discounted REWARD
sequence ``r^s = (gamma_r^k r_{t+k})_k`` at frequencies ``theta ~ N(0, I_T)``:
``Y = (cos, sin)(<theta, r^s>)``; the loss is the MSE on the cos and sin parts (CRESP's paper).
Shares the CF target, predictor and losses with SAR (:mod:`sarl.objectives.cf`); its options are
:class:`~sarl.config.methods.cresp.CRESPConfig` (a settings module, without torch).

``variant`` (``paper`` | ``reference``) chooses the defaults of the *variant* options, as SAR's:
``paper`` (the default) is the paper's loss; ``reference`` is what the authors' code
(MIRALab-USTC/RL-CRESP ``VRL/cresp.py``, with its ``run.sh`` values) trains: 7 heads, the best 5,
the InfoNCE term at temperature 0.01, two augmented copies, S = 32 frequencies, a learned mean of
theta, targets scaled by pi/2, the predictor reading ``embed_state`` (a Linear tied to the actor's
projection Linear, a LayerNorm of its own, tanh) and two updates per environment step (their
``critic_update_times=2``: two CF updates per step). Any option given explicitly wins
(docs/methods/cresp.md lists them). ``head_rank`` qualifies only that code's InfoNCE term and so
defaults to that code's ranking. How the loss is optimized follows that code in both variants: an
update of its own after the actor step, on a batch of its own with fresh augmentations and its own
backward (``cf_update``), every ``cf_update_freq`` learner updates, Adam with betas (0.9,
``adam_beta2`` = 0.95) over the encoder and the predictor, and the loss's ``std_weight * std``
term.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

from sarl.config.methods.cf import HeadRank, HeadSelect
from sarl.config.methods.cresp import VARIANTS, CRESPConfig
from sarl.nets import project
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
    select_heads,
)
from sarl.optim import adam
from sarl.replay import Batch

__all__ = ["CRESP", "VARIANTS", "CRESPConfig", "cresp_loss", "error_std"]


def cresp_loss(
    pred_cos: torch.Tensor,
    pred_sin: torch.Tensor,
    target_cos: torch.Tensor,
    target_sin: torch.Tensor,
    *,
    cosine_loss: Literal["none", "infonce"] = "none",
    temperature: float = 0.1,
    top_k: int | None = None,
    head_select: HeadSelect = "min",
    head_rank: HeadRank = "surrogate",
    copies: int = 1,
    std_weight: float = 0.0,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """CRESP's loss: ``MSE(G_cos, Y_cos) + MSE(G_sin, Y_sin)`` (its paper), optionally with the
    best-``top_k``-heads selection, InfoNCE term, two copies and ``std_weight`` times the spread
    term (:func:`error_std`) of its code.

    Args:
        pred_cos, pred_sin: ``(C*B, S, H)`` (or ``(C*B, S)``) float, ``C`` copies copy-major.
        target_cos, target_sin: ``(B, S)`` float, CF samples of the discounted reward sequence.
        cosine_loss, temperature, top_k, head_select, head_rank: as :class:`CRESPConfig`.
        copies: C. As the CRESP code: each copy ranks and selects its own heads, every term is
            summed over the copies.
        std_weight: weight of :func:`error_std` (0: not computed).

    Returns:
        ``(loss, parts)`` as :func:`sarl.objectives.cf.cf_loss`, with ``std`` (the spread term,
        unweighted) when ``std_weight > 0``.
    """
    loss, parts = cf_loss(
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
        copy_heads="per_copy",
        infonce_copies="sum",
    )
    if std_weight > 0:
        std = error_std(
            pred_cos, pred_sin, target_cos, target_sin, top_k=top_k, head_select=head_select, copies=copies
        )
        parts["std"] = std.detach()
        loss = loss + std_weight * std
    return loss, parts


def error_std(
    pred_cos: torch.Tensor,
    pred_sin: torch.Tensor,
    target_cos: torch.Tensor,
    target_sin: torch.Tensor,
    *,
    top_k: int | None = None,
    head_select: HeadSelect = "min",
    copies: int = 1,
) -> torch.Tensor:
    """The CRESP code's spread term: for each copy, the squared errors of the ``top_k`` heads the
    MSE keeps (ranked on each copy's per-head MSE, as :func:`cresp_loss`), their standard
    deviation (unbiased) over the S frequencies, averaged over heads, states and (cos, sin);
    summed over the copies.

    Args:
        pred_cos, pred_sin: ``(C*B, S, H)`` (or ``(C*B, S)``) float, ``C`` copies copy-major.
        target_cos, target_sin: ``(B, S)`` float.
        top_k, head_select: as :class:`CRESPConfig` (``None`` = all heads).
        copies: C.

    Returns:
        Scalar float.
    """
    pc = pred_cos[..., None] if pred_cos.ndim == 2 else pred_cos
    ps = pred_sin[..., None] if pred_sin.ndim == 2 else pred_sin
    k = pc.shape[-1] if top_k is None else top_k
    total = pc.new_zeros(())
    for c, s in zip(pc.chunk(copies), ps.chunk(copies), strict=True):
        err_cos = (c - target_cos[..., None]).pow(2)  # (B, S, H)
        err_sin = (s - target_sin[..., None]).pow(2)
        _, idx = select_heads(err_cos.mean((0, 1)) + err_sin.mean((0, 1)), k, head_select)
        total = total + torch.stack([err_cos[..., idx].std(1), err_sin[..., idx].std(1)]).mean()
    return total


@register
class CRESP(Objective):
    """CRESP as an objective: owns the predictor ``G`` over ``[z, flattened stored actions]``
    (per state) and raw ``theta`` (per frequency), as in the CRESP code (no embeddings), and the
    mean ``theta_mu`` of theta (trainable only with ``learn_mu``). With an update of its own
    (``cf_update`` other than ``critic_loss``) its optimizer also holds the bound encoder."""

    name = "cresp"
    window_obs = ()  # reads the stored actions and rewards, no window frames
    Config = CRESPConfig

    def __init__(self, cfg: CRESPConfig, obs_shape: tuple[int, ...], action_dim: int, feature_dim: int):
        cfg = cfg.resolved()
        super().__init__(cfg, obs_shape, action_dim, feature_dim)
        self.seq_len = t = cfg.window_length()
        self.weight = float(cfg.weight)
        self.theta_mu = nn.Parameter(torch.zeros(t), requires_grad=bool(cfg.learn_mu))  # theta ~ N(mu, I_T)
        self.predictor = self._make_predictor(feature_dim + t * action_dim, t)
        self.separate_update = cfg.cf_update != "critic_loss"
        self.fresh_batch = cfg.cf_update == "fresh_batch"
        # embed_state: the LayerNorm of CRESP's own (its Linear is the actor's, bound)
        self.embed_ln = nn.LayerNorm(feature_dim) if cfg.predictor_input == "embed_state" else None

    def bind(self, modules: AgentModules) -> None:
        """Take the learner's modules: the encoder (with an update of its own the CF optimizer
        steps it) and, for ``predictor_input="embed_state"``, the actor's projection Linear it
        reads (checked here)."""
        super().bind(modules)
        if self.embed_ln is not None:
            self._embed_linear()

    def _embed_linear(self) -> nn.Linear:
        """The actor's own projection Linear (``Actor.head.fc``) that ``embed_state`` ties to."""
        head = getattr(self.agent_modules.actor, "head", None)
        if head is None:
            raise ValueError(
                "method_options.predictor_input='embed_state' reads the actor's own projection of the "
                "conv maps (the CRESP code's embed_state, tied to actor.trunk[0]): set "
                "agent.actor_head='own', or predictor_input='encoder'"
            )
        return head.fc

    def update_due(self, step: int) -> bool:
        """Every ``cf_update_freq``-th update, the first (``step`` 0) included."""
        return step % self.cfg.cf_update_freq == 0

    def _make_predictor(self, state_dim: int, theta_dim: int) -> CFPredictor:
        """The CF predictor ``G`` over ``(state_dim,)`` state and ``(theta_dim,)`` theta inputs."""
        c = self.cfg
        return CFPredictor(state_dim, theta_dim, c.hidden_dim, c.depth, c.num_heads, c.activation)

    def _optimizer(self, lr: float) -> torch.optim.Optimizer:
        """Adam, betas (0.9, ``adam_beta2``), over the predictor, ``theta_mu`` with ``learn_mu``
        and, with an update of its own, the bound encoder (``cfg.lr`` or the learner's ``lr``)."""
        c = self.cfg
        lr = c.lr if c.lr is not None else lr
        mu = [self.theta_mu] if c.learn_mu else []
        if self.embed_ln is not None:  # the tied Linear, moments of the CF optimizer's own
            mu += [*self._embed_linear().parameters(), *self.embed_ln.parameters()]
        enc = list(self.agent_modules.encoder.parameters()) if self.separate_update else []
        return adam([*enc, *self.predictor.parameters(), *mu], lr=lr, betas=(0.9, c.adam_beta2))

    def loss(self, batch: Batch, ctx: UpdateContext) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """CRESP's loss on ``batch`` (windows: ``seq_action`` ``(B, T, A)``, ``seq_reward`` ``(B, T)``,
        optional ``seq_mask`` ``(B, T)``) and ``ctx.features`` ``(B, F)`` (with ``aux_copies > 1``
        also the further copies, :func:`~sarl.objectives.base.augmented_copies`). Masked steps are
        zeroed."""
        c = self.cfg
        require_windows(batch, self.seq_len, "CRESP", "seq_action", "seq_reward")
        assert batch.seq_action is not None and batch.seq_reward is not None  # require_windows
        if self.embed_ln is not None:  # embed_state: tanh(LN(W h + b)), W the actor's Linear
            maps = augmented_conv_maps(ctx, self.agent_modules.encoder, batch.obs, c.aux_copies)
            z = project(maps, self._embed_linear(), self.embed_ln).to(ctx.features.dtype)
        else:
            encoder = self.agent_modules.encoder
            z = augmented_copies(ctx, encoder, batch.obs, c.aux_copies)  # (C*B, F), copy-major
        actions, rewards = batch.seq_action.float(), batch.seq_reward.float()
        if batch.seq_mask is not None:
            m = batch.seq_mask.to(actions.dtype)
            actions, rewards = actions * m[..., None], rewards * m
        with fp32(z):
            theta = sample_theta(c.num_theta, self.theta_mu, c.theta_std)  # (S, T)
            t_cos, t_sin = cf_target(theta, discounted(rewards, c.reward_discount), c.target_scale)
        acts = actions.flatten(1).repeat(c.aux_copies, 1).to(z.dtype)
        p_cos, p_sin = self.predictor(torch.cat([z, acts], -1), theta)  # (C*B, S, H)
        with fp32(z):
            loss, parts = cresp_loss(
                p_cos.float(),
                p_sin.float(),
                t_cos,
                t_sin,
                cosine_loss=c.cosine_loss,
                temperature=c.temperature,
                top_k=c.top_k,
                head_select=c.head_select,
                head_rank=c.head_rank,
                copies=c.aux_copies,
                std_weight=c.std_weight,
            )
        return loss, {k: v.detach() for k, v in parts.items()}
