"""CURL (Laskin, Srinivas & Abbeel 2020): contrastive learning with a bilinear similarity.

Query ``q = phi(aug1(o))`` (the learner's own pass, ``ctx.features``, as CURL's code uses the
critic's crop as the anchor), key ``k = phi_bar(aug2(o))`` from the momentum (EMA) encoder on a
second, independent augmentation, logits ``q W k^T`` (``(B, B)``) minus their row max, and
cross-entropy with labels ``arange(B)``: each observation's positive is its own other view, the
other B-1 keys are its negatives. ``W`` is this objective's parameter.

The key encoder is the learner's ``target_encoder`` (:class:`~sarl.objectives.base.AgentModules`):
its EMA of the online encoder (tau 0.05 every 2 updates, as CURL's ``encoder_tau`` 0.05 and
``critic_target_update_freq`` 2); it gets no gradient.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from sarl.config.methods.curl import CURLConfig
from sarl.objectives.base import Objective, UpdateContext, register
from sarl.objectives.cf import fp32
from sarl.optim import adam
from sarl.replay import Batch


def curl_logits(query: torch.Tensor, key: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Bilinear logits ``q_i^T W k_j`` minus each row's max (numerical stability; CE is unchanged).

    Args:
        query: ``(B, D)`` float.
        key: ``(B, D)`` float.
        w: ``(D, D)`` float.

    Returns:
        ``(B, B)`` float.
    """
    logits = query @ (w @ key.t())  # (B, B)
    return logits - logits.max(dim=1, keepdim=True).values


def curl_loss(
    query: torch.Tensor, key: torch.Tensor, w: torch.Tensor
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """CURL's InfoNCE: ``CE(curl_logits(q, k, W), arange(B))``.

    Args:
        query: ``(B, D)`` float (with gradient to the online encoder).
        key: ``(B, D)`` float (momentum encoder, no gradient).
        w: ``(D, D)`` float.

    Returns:
        ``(loss, parts)``: ``parts["acc"]`` = share of rows whose largest logit is the positive.
    """
    logits = curl_logits(query, key, w)
    labels = torch.arange(query.shape[0], device=query.device)
    loss = F.cross_entropy(logits, labels)
    acc = (logits.argmax(1) == labels).float().mean()
    return loss, {"acc": acc.detach()}


@register
class CURL(Objective):
    """CURL as an objective: owns ``W`` ``(F, F)``, initialised ``U[0, 1)`` as in CURL's code."""

    name = "curl"
    Config = CURLConfig

    def __init__(self, cfg: CURLConfig, obs_shape: tuple[int, ...], action_dim: int, feature_dim: int):
        super().__init__(cfg, obs_shape, action_dim, feature_dim)
        self.weight = float(cfg.weight)
        self.W = nn.Parameter(torch.rand(feature_dim, feature_dim))

    def _optimizer(self, lr: float) -> torch.optim.Optimizer:
        """Adam over ``W`` (``cfg.lr``, default 1e-3, or the learner's ``lr``)."""
        return adam([self.W], lr=self.cfg.lr if self.cfg.lr is not None else lr)

    def loss(self, batch: Batch, ctx: UpdateContext) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Contrastive loss on ``batch.obs`` ``(B, C, H, W)`` uint8: query ``ctx.features``
        ``(B, F)``, key ``target_encoder(ctx.augment(batch.obs))`` without gradient (the learner's EMA
        encoder, :attr:`~sarl.objectives.base.AgentModules.target_encoder`)."""
        query = ctx.features
        with torch.no_grad():
            key = self.agent_modules.need("target_encoder", "CURL")(ctx.augment(batch.obs))
        with fp32(query):
            loss, parts = curl_loss(query.float(), key.float(), self.W)
        return loss, {k: v.detach() for k, v in parts.items()}
