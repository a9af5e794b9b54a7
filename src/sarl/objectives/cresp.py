"""CRESP (Yang et al. 2022): characteristic functions of reward sequence distributions.

For each window the predictor ``G`` sees ``[phi(aug(o_t)), a_t .. a_{t+T-1}, theta]`` (the STORED
actions, not recomputed) and predicts the characteristic function of the discounted REWARD
sequence ``r^s = (gamma_r^k r_{t+k})_k`` at frequencies ``theta ~ N(0, I_T)``:
``Y = (cos, sin)(<theta, r^s>)``; the loss is the MSE on the cos and sin parts (CRESP's paper).
Shares the CF target, predictor and losses with SAR (:mod:`sarl.objectives.cf`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from sarl.objectives.base import Objective, UpdateContext, register, require_windows
from sarl.objectives.cf import CFPredictor, HeadSelect, cf_loss, cf_target, discounted, fp32, sample_theta
from sarl.optim import adam
from sarl.replay import Batch


@dataclass(frozen=True)
class CRESPConfig:
    """CRESP's hyperparameters (its paper and its authors' code, MIRALab-USTC/RL-CRESP)."""

    seq_len: int = 5
    """T, length of the reward (and action) sequence (CRESP: 5)."""
    num_theta: int = 256
    """S, frequency vectors per update (CRESP code: ``omega_num_sample`` 256)."""
    reward_discount: float = 0.9
    """gamma_r, the reward sequence is weighted gamma_r^k (CRESP code: ``rsd_discount`` 0.9)."""
    hidden_dim: int = 1024
    """Width of the predictor's hidden layers (CRESP code: 1024)."""
    depth: int = 2
    """Hidden layers of the predictor (CRESP code: 2)."""
    activation: Literal["swish", "relu"] = "swish"
    """Predictor non-linearity (CRESP code: Swish)."""
    theta_std: float = 1.0
    """sigma of theta ~ N(0, sigma^2 I)."""
    target_scale: float = 1.0
    """Multiplier of both target parts (paper: 1; CRESP code: pi/2)."""
    num_heads: int = 1
    """(cos, sin) output pairs (paper: 1; CRESP code: 7)."""
    top_k: int | None = None
    """Heads whose losses count (``None`` = all; CRESP code: 5 best of 7)."""
    head_select: Literal["min", "max"] = "min"
    """Which ``top_k`` heads count: best (``min``) or worst (``max``)."""
    cosine_loss: Literal["none", "infonce"] = "none"
    """Extra term: ``none`` (the paper's MSE only) or the CRESP code's InfoNCE over the batch."""
    temperature: float = 0.1
    """InfoNCE temperature (CRESP code: ``cf_temp`` 0.1)."""
    weight: float = 1.0
    """Multiplier of this loss in the encoder's total loss (CRESP: ``cf_weight`` 1)."""
    lr: float | None = None
    """Adam learning rate of the predictor; ``None`` = the learner's."""

    def __post_init__(self) -> None:
        if self.seq_len < 1 or self.num_theta < 1 or self.num_heads < 1:
            raise ValueError("CRESP options seq_len, num_theta and num_heads must be >= 1")
        if self.top_k is not None and not 1 <= self.top_k <= self.num_heads:
            raise ValueError(f"CRESP option top_k={self.top_k} must be in [1, num_heads={self.num_heads}]")
        if self.cosine_loss not in ("none", "infonce"):
            raise ValueError(
                f"CRESP option cosine_loss must be 'none' or 'infonce', got {self.cosine_loss!r}")
        if self.activation not in ("swish", "relu") or self.head_select not in ("min", "max"):
            raise ValueError("CRESP options: activation is 'swish'|'relu', head_select is 'min'|'max'")


def cresp_loss(pred_cos: torch.Tensor, pred_sin: torch.Tensor, target_cos: torch.Tensor,
               target_sin: torch.Tensor, *, cosine_loss: Literal["none", "infonce"] = "none",
               temperature: float = 0.1, top_k: int | None = None, head_select: HeadSelect = "min"
               ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """CRESP's loss: ``MSE(G_cos, Y_cos) + MSE(G_sin, Y_sin)`` (its paper), optionally with the
    best-``top_k``-heads selection and InfoNCE term of its code.

    Args:
        pred_cos, pred_sin: ``(B, S, H)`` (or ``(B, S)``) float.
        target_cos, target_sin: ``(B, S)`` float, CF samples of the discounted reward sequence.

    Returns:
        ``(loss, parts)`` as :func:`sarl.objectives.cf.cf_loss`.
    """
    return cf_loss(pred_cos, pred_sin, target_cos, target_sin, cosine_loss=cosine_loss,
                   temperature=temperature, top_k=top_k, head_select=head_select)


@register
class CRESP(Objective):
    """CRESP as an objective: owns the predictor ``G`` over ``[z, flattened stored actions]``
    (per state) and raw ``theta`` (per frequency), as in the CRESP code (no embeddings)."""

    name = "cresp"
    window_obs = ()  # reads the stored actions and rewards, no window frames
    Config = CRESPConfig

    def __init__(self, cfg: CRESPConfig, obs_shape: tuple[int, ...], action_dim: int, feature_dim: int):
        super().__init__(cfg, obs_shape, action_dim, feature_dim)
        self.seq_len = cfg.seq_len
        self.weight = float(cfg.weight)
        t = cfg.seq_len
        self.register_buffer("theta_mu", torch.zeros(t))  # theta ~ N(0, I_T), fixed
        self.predictor = CFPredictor(feature_dim + t * action_dim, t, cfg.hidden_dim, cfg.depth,
                                     cfg.num_heads, cfg.activation)

    def make_optimizer(self, lr: float) -> torch.optim.Optimizer:
        """Adam over the predictor (``cfg.lr`` or the learner's ``lr``)."""
        lr = self.cfg.lr if self.cfg.lr is not None else lr
        return adam(self.predictor.parameters(), lr=lr)

    def loss(self, batch: Batch, ctx: UpdateContext) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """CRESP's loss on ``batch`` (windows: ``seq_action`` ``(B, T, A)``, ``seq_reward`` ``(B, T)``,
        optional ``seq_mask`` ``(B, T)``) and ``ctx.features`` ``(B, F)``. Masked steps are zeroed."""
        c = self.cfg
        require_windows(batch, self.seq_len, "CRESP", "seq_action", "seq_reward")
        z = ctx.features
        actions, rewards = batch.seq_action.float(), batch.seq_reward.float()
        if batch.seq_mask is not None:
            m = batch.seq_mask.to(actions.dtype)
            actions, rewards = actions * m[..., None], rewards * m
        with fp32(z):
            theta = sample_theta(c.num_theta, self.theta_mu, c.theta_std)  # (S, T)
            t_cos, t_sin = cf_target(theta, discounted(rewards, c.reward_discount), c.target_scale)
        predict = self.predictor if ctx.share_passes else self.predictor.forward_naive
        p_cos, p_sin = predict(torch.cat([z, actions.flatten(1).to(z.dtype)], -1), theta)
        with fp32(z):
            loss, parts = cresp_loss(p_cos.float(), p_sin.float(), t_cos, t_sin, cosine_loss=c.cosine_loss,
                                     temperature=c.temperature, top_k=c.top_k, head_select=c.head_select)
        return loss, {k: v.detach() for k, v in parts.items()}
