"""Adding the SAR objective to your own PyTorch agent (see docs/own_agent.md).

Your agent keeps its own networks and losses. SAR needs from it:

* an encoder ``phi``: ``(N, C, H, W)`` uint8 -> ``(N, F)`` float;
* a policy with ``sample(h, deterministic) -> (action, log_prob, mean_action)`` (SAR recomputes
  the action sequence with the CURRENT policy, paper eq 5);
* T-step windows from a replay buffer (``sarl.replay.ReplayBuffer.sample_sequences`` or your own
  :class:`sarl.replay.Batch`).

Run: ``python examples/own_agent.py`` (a few updates on random frames, CPU, seconds).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sarl.augment import random_shift
from sarl.objectives.base import AgentModules, UpdateContext, make_objective
from sarl.replay import ReplayBuffer

OBS_SHAPE = (9, 32, 32)  # 3 stacked RGB frames
ACTION_DIM = 2
FEATURE_DIM = 16


# ------------------------------------------------------------------ "your" agent's networks
class MyEncoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(9, 8, 3, stride=2),
            nn.ReLU(),
            nn.Conv2d(8, 8, 3, stride=2),
            nn.ReLU(),
            nn.Flatten(),
            nn.LazyLinear(FEATURE_DIM),
            nn.LayerNorm(FEATURE_DIM),
            nn.Tanh(),
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs.float() / 255.0)


class MyPolicy(nn.Module):
    """Tanh-Gaussian policy. ``trunk[0]`` is a Linear: only needed for aux_trains_actor_trunk."""

    def __init__(self):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(FEATURE_DIM, 32), nn.ReLU(), nn.Linear(32, 2 * ACTION_DIM))

    def sample(self, h: torch.Tensor, deterministic: bool = False):
        mu, log_std = self.trunk(h).chunk(2, -1)
        std = log_std.clamp(-5, 2).exp()
        pre = mu if deterministic else mu + std * torch.randn_like(mu)
        log_prob = torch.distributions.Normal(mu, std).log_prob(pre).sum(-1, keepdim=True)
        log_prob = log_prob - torch.log1p(-torch.tanh(pre).pow(2) + 1e-6).sum(-1, keepdim=True)
        return torch.tanh(pre), log_prob, torch.tanh(mu)


class MyCritic(nn.Module):
    def __init__(self):
        super().__init__()
        self.q = nn.Sequential(nn.Linear(FEATURE_DIM + ACTION_DIM, 32), nn.ReLU(), nn.Linear(32, 1))

    def forward(self, h: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.q(torch.cat([h, a], -1)).squeeze(-1)


def fill_buffer(buf: ReplayBuffer, rng: np.random.Generator, episodes: int = 3, length: int = 20) -> None:
    """Random frames standing in for your environment."""
    for _ in range(episodes):
        buf.add_first(rng.integers(0, 256, OBS_SHAPE, dtype=np.uint8))
        for k in range(length):
            buf.add(
                rng.uniform(-1, 1, ACTION_DIM),
                float(rng.uniform()),
                rng.integers(0, 256, OBS_SHAPE, dtype=np.uint8),
                terminated=(k == length - 1),
            )


def main(num_updates: int = 3, batch_size: int = 8, seed: int = 0) -> list[dict[str, float]]:
    """A few updates of "your" critic loss + SAR on random data; returns the metrics of each."""
    torch.manual_seed(seed)
    encoder, policy, critic = MyEncoder(), MyPolicy(), MyCritic()
    encoder(torch.zeros(1, *OBS_SHAPE, dtype=torch.uint8))  # materialise the LazyLinear

    # 1. The objective, with its paper defaults (small widths here to run in seconds).
    sar = make_objective("sar", {"hidden_dim": 64, "num_theta": 32}, OBS_SHAPE, ACTION_DIM, FEATURE_DIM)
    sar.bind(AgentModules(encoder=encoder, actor=policy))  # once; target_encoder/critic: other methods
    # 2. Its optimizer: SAR's own parameters (predictor, embeddings...). The encoder stays in yours.
    sar_opt = sar.make_optimizer(lr=5e-4)
    opt = torch.optim.Adam([*encoder.parameters(), *critic.parameters()], lr=5e-4)

    buf = ReplayBuffer(1000, OBS_SHAPE, ACTION_DIM, frame_stack=3, seed=seed)
    fill_buffer(buf, np.random.default_rng(seed))
    history = []
    for step in range(num_updates):
        # 3. SAR needs T-step windows inside one episode (T = sar.seq_len = 5).
        batch = buf.sample_sequences(batch_size, sar.seq_len)
        obs_aug = random_shift(batch.obs, 4)
        features = encoder(obs_aug)  # ONE pass: your loss and SAR's share it

        with torch.no_grad():  # "your" RL loss: here a one-step TD critic loss
            next_a, _, _ = policy.sample(encoder(random_shift(batch.next_obs, 4)))
            target = batch.reward + 0.99 * batch.not_done * critic(encoder(batch.next_obs), next_a)
        rl_loss = F.mse_loss(critic(features, batch.action), target)

        # 4. SAR's loss on the same features.
        ctx = UpdateContext(
            augment=lambda x: random_shift(x, 4),
            features=features,
            obs_aug=obs_aug,
            step=step,
            discount=0.99,
        )
        aux_loss, metrics = sar.loss(batch, ctx)

        # 5. One backward; step your optimizer and SAR's.
        opt.zero_grad(set_to_none=True)
        sar_opt.zero_grad(set_to_none=True)
        (rl_loss + sar.weight * aux_loss).backward()
        opt.step()
        sar_opt.step()
        sar.after_update(ctx)
        # SAR's metrics are 0-d tensors (no host sync inside the update): read them here.
        history.append({"rl_loss": rl_loss.item(), **{f"aux/sar/{k}": float(v) for k, v in metrics.items()}})
    return history


if __name__ == "__main__":
    for i, m in enumerate(main()):
        print(i, {k: round(v, 4) for k, v in m.items()})
