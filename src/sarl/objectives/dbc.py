"""DBC (Zhang et al. 2021): deep bisimulation for control.

The encoder is trained so that latent distances match a bisimulation metric estimated with a
learned probabilistic transition model ``P(z' | z, a) = N(mu(z, a), diag sigma(z, a)^2)`` and a
reward decoder:

* bisimulation loss on a random pairing ``j = perm(i)`` of the batch (DBC paper eq 4):
  ``J = mean_i (d_z(z_i, z_j) - [d_r(r_i, r_j) + gamma * W2(P_i, P_j)])^2``, the bracket detached;
* transition loss: Gaussian NLL of the next latent, ``mean(0.5 ((mu - z') / sigma)^2 + log sigma)``;
* reward loss: ``MSE(R(z'_sample), r)`` with ``z'_sample = mu + sigma * eps``.

Total (DBC code): ``bisim_coef * J + L_transition + L_reward``; all three terms train the encoder
(through ``z`` and through the models' input), the last two also the models.

``distance="code"`` (default) uses DBC's code form: element-wise smooth-L1 ``d_z`` ``(B, Z)`` and
``d_r`` ``(B, 1)``, element-wise ``W2 = sqrt((mu_i - mu_j)^2 + (sigma_i - sigma_j)^2)`` ``(B, Z)``,
broadcast. ``distance="paper"`` uses the paper's norms: ``||z_i - z_j||_1``, ``|r_i - r_j|`` and
``W2 = sqrt(||mu_i - mu_j||^2 + ||sigma_i - sigma_j||^2)``, one value per pair.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from sarl.config.methods.dbc import DBCConfig
from sarl.nets import weight_init
from sarl.objectives.base import Objective, UpdateContext, register
from sarl.objectives.cf import fp32
from sarl.optim import adam
from sarl.replay import Batch

Distance = Literal["code", "paper"]


# ------------------------------------------------------------------------------------ pure pieces
def gaussian_w2(
    mu1: torch.Tensor,
    sigma1: torch.Tensor,
    mu2: torch.Tensor,
    sigma2: torch.Tensor,
    elementwise: bool = False,
) -> torch.Tensor:
    """2-Wasserstein distance between diagonal Gaussians ``N(mu1, sigma1^2)`` and ``N(mu2, sigma2^2)``.

    Args:
        mu1, sigma1, mu2, sigma2: ``(B, Z)`` float (sigma = standard deviation).
        elementwise: per dimension (DBC code) instead of over all dimensions.

    Returns:
        ``(B, Z)`` if ``elementwise`` else ``(B,)``:
        ``sqrt(||mu1 - mu2||^2 + ||sigma1 - sigma2||^2)``.
    """
    sq = (mu1 - mu2).pow(2) + (sigma1 - sigma2).pow(2)
    return sq.sqrt() if elementwise else sq.sum(-1).sqrt()


def bisim_loss(
    z: torch.Tensor,
    reward: torch.Tensor,
    mu: torch.Tensor,
    sigma: torch.Tensor,
    perm: torch.Tensor,
    discount: float,
    distance: Distance = "code",
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """DBC's bisimulation loss between each state ``i`` and its partner ``perm[i]``.

    Args:
        z: ``(B, Z)`` float latents (with gradient to the encoder).
        reward: ``(B,)`` float rewards.
        mu, sigma: ``(B, Z)`` float predicted next-latent mean and std (treated as constants).
        perm: ``(B,)`` int64 permutation pairing the states.
        discount: gamma.
        distance: ``code`` (element-wise smooth-L1 / W2) or ``paper`` (norms).

    Returns:
        ``(loss, parts)``: ``mean((d_z - bisim)^2)`` with ``bisim = d_r + gamma * W2`` detached;
        parts ``z_dist`` and ``bisim_target`` (means).
    """
    mu, sigma, reward = mu.detach(), sigma.detach(), reward.detach()
    if distance == "code":
        z_dist = F.smooth_l1_loss(z, z[perm], reduction="none")  # (B, Z)
        r = reward[:, None]
        r_dist = F.smooth_l1_loss(r, r[perm], reduction="none")  # (B, 1)
        w2 = gaussian_w2(mu, sigma, mu[perm], sigma[perm], elementwise=True)  # (B, Z)
    elif distance == "paper":
        z_dist = (z - z[perm]).abs().sum(-1)  # (B,)
        r_dist = (reward - reward[perm]).abs()  # (B,)
        w2 = gaussian_w2(mu, sigma, mu[perm], sigma[perm])  # (B,)
    else:
        raise ValueError(f"distance must be 'code' or 'paper', got {distance!r}")
    target = (r_dist + discount * w2).detach()
    loss = (z_dist - target).pow(2).mean()
    return loss, {"z_dist": z_dist.mean().detach(), "bisim_target": target.mean()}


def transition_nll(mu: torch.Tensor, sigma: torch.Tensor, next_z: torch.Tensor) -> torch.Tensor:
    """Gaussian NLL up to a constant, DBC code's form: ``mean(0.5 ((mu - z') / sigma)^2 + log sigma)``.

    Args:
        mu, sigma: ``(B, Z)`` float prediction; next_z: ``(B, Z)`` float target (no gradient).

    Returns:
        scalar float.
    """
    diff = (mu - next_z.detach()) / sigma
    return (0.5 * diff.pow(2) + sigma.log()).mean()


# ------------------------------------------------------------------------------------------ module
class ProbabilisticTransition(nn.Module):
    """``P(z' | z, a)``: Linear -> LayerNorm -> ReLU, then mean and std heads;
    ``sigma = min + (max - min) * sigmoid(.)``.

    ``forward(z, a)``: ``(B, Z)``, ``(B, A)`` float -> ``(mu, sigma)`` each ``(B, Z)``.
    """

    def __init__(
        self,
        feature_dim: int,
        action_dim: int,
        width: int = 512,
        min_sigma: float = 1e-4,
        max_sigma: float = 10.0,
    ):
        super().__init__()
        self.fc = nn.Linear(feature_dim + action_dim, width)
        self.ln = nn.LayerNorm(width)
        self.fc_mu = nn.Linear(width, feature_dim)
        self.fc_sigma = nn.Linear(width, feature_dim)
        self.min_sigma, self.max_sigma = min_sigma, max_sigma
        self.apply(weight_init)

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.relu(self.ln(self.fc(torch.cat([z, a], dim=-1))))
        sigma = self.min_sigma + (self.max_sigma - self.min_sigma) * torch.sigmoid(self.fc_sigma(x))
        return self.fc_mu(x), sigma


@register
class DBC(Objective):
    """DBC as an objective: owns the transition model and the reward decoder ``R(z')``."""

    name = "dbc"
    Config = DBCConfig

    def __init__(self, cfg: DBCConfig, obs_shape: tuple[int, ...], action_dim: int, feature_dim: int):
        super().__init__(cfg, obs_shape, action_dim, feature_dim)
        self.weight = float(cfg.weight)
        self.transition = ProbabilisticTransition(
            feature_dim, action_dim, cfg.transition_width, cfg.min_sigma, cfg.max_sigma
        )
        self.reward_decoder = nn.Sequential(
            nn.Linear(feature_dim, cfg.reward_width),
            nn.LayerNorm(cfg.reward_width),
            nn.ReLU(),
            nn.Linear(cfg.reward_width, 1),
        )
        self.reward_decoder.apply(weight_init)

    def _optimizer(self, lr: float) -> torch.optim.Optimizer:
        """Adam over the transition model and reward decoder (``cfg.lr``, default 1e-3)."""
        return adam(self.parameters(), lr=self.cfg.lr if self.cfg.lr is not None else lr)

    def loss(self, batch: Batch, ctx: UpdateContext) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """DBC's total loss on transitions (``obs``, ``action`` ``(B, A)``, ``reward`` ``(B,)``,
        ``next_obs``) with ``z = ctx.features`` ``(B, F)``."""
        c = self.cfg
        z = ctx.features
        with torch.no_grad():
            nxt = ctx.augment(batch.next_obs) if c.augment_next else batch.next_obs
            m = self.agent_modules
            enc = m.encoder if c.next_encoder == "online" else m.need("target_encoder", "DBC")
            next_z = enc(nxt)
        with fp32(z):
            z32, a, r = z.float(), batch.action.float(), batch.reward.float()
            mu, sigma = self.transition(z32, a)
            l_trans = transition_nll(mu, sigma, next_z.float())
            sample = mu + sigma * torch.randn_like(sigma)  # DBC code: reward of a sampled z'
            l_reward = F.mse_loss(self.reward_decoder(sample).squeeze(-1), r)
            perm = torch.randperm(z.shape[0], device=z.device)
            gamma = ctx.discount if c.discount is None else c.discount
            l_bisim, parts = bisim_loss(z32, r, mu, sigma, perm, gamma, c.distance)
            loss = c.bisim_coef * l_bisim + l_trans + l_reward
        metrics = {
            "bisim": l_bisim.detach(),
            "transition_nll": l_trans.detach(),
            "reward_mse": l_reward.detach(),
            "sigma_mean": sigma.detach().mean(),
        }
        metrics.update({k: v.detach() for k, v in parts.items()})
        return loss, metrics
