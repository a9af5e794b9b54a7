"""TorchRL's SACLoss plus sarl's SARLoss on a sarl Gymnasium id (docs/own_agent.md, "TorchRL").

TorchRL's ``GymEnv`` wraps ``sarl/<task>-v0``; rollouts of the current actor fill a
``TensorDictReplayBuffer`` whose ``SliceSampler`` returns T-step windows inside one episode.
Each update: ``SACLoss`` on the first step of every window, ``SARLoss`` on the whole windows,
one backward of the sum, one Adam step. SAR trains the actor's encoder (the critic has its
own); the target critic follows by ``SoftUpdate``.

Run: ``python examples/torchrl_sar.py`` (a small budget, seconds to a minute on 2 CPU cores;
``--updates`` and ``--rollouts`` change it). Prints one JSON line with the last losses.
Needs the ``torchrl`` extra (``pip install 'sarl[torchrl]'``).
"""

from __future__ import annotations

import argparse
import json

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import GymEnv
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

import sarl  # noqa: F401  (registers the sarl/<task>-v0 ids)
from sarl.integrations.torchrl import SARLoss

FEATURES = 32


class Encoder(nn.Module):
    """Stacked uint8 frames ``(..., C, H, W)`` -> ``(..., FEATURES)``."""

    def __init__(self, channels: int, size: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(channels, 16, 3, stride=2),
            nn.ReLU(),
            nn.Conv2d(16, 16, 3, stride=2),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n = self.net(torch.zeros(1, channels, size, size)).shape[1]
        self.head = nn.Sequential(nn.Linear(n, FEATURES), nn.LayerNorm(FEATURES), nn.Tanh())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        lead = obs.shape[:-3]
        x = obs.reshape(-1, *obs.shape[-3:]).float() / 255.0
        return self.head(self.net(x)).reshape(*lead, FEATURES)


class Critic(nn.Module):
    """Q(o, a) with its own encoder."""

    def __init__(self, channels: int, size: int, action_dim: int) -> None:
        super().__init__()
        self.encoder = Encoder(channels, size)
        self.q = nn.Sequential(nn.Linear(FEATURES + action_dim, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.q(torch.cat([self.encoder(obs), action], -1))


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="cartpole-swingup", help="domain-task of the sarl/<task>-v0 id")
    p.add_argument("--image-size", type=int, default=48)
    p.add_argument("--rollouts", type=int, default=2, help="rollouts of --rollout-steps steps")
    p.add_argument("--rollout-steps", type=int, default=60)
    p.add_argument("--updates", type=int, default=10, help="updates after each rollout")
    p.add_argument("--batch", type=int, default=16, help="windows per update")
    args = p.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(1)

    env = GymEnv(f"sarl/{args.task}-v0", image_size=args.image_size, render_quality="draft")
    c, size = env.observation_spec["observation"].shape[0], args.image_size
    action_dim = env.action_spec.shape[-1]

    encoder = Encoder(c, size)
    actor = ProbabilisticActor(
        TensorDictSequential(
            TensorDictModule(encoder, ["observation"], ["hidden"]),
            TensorDictModule(
                nn.Sequential(nn.Linear(FEATURES, 2 * action_dim), NormalParamExtractor()),
                ["hidden"],
                ["loc", "scale"],
            ),
        ),
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        spec=env.action_spec,
    )
    critic = ValueOperator(Critic(c, size, action_dim), in_keys=["observation", "action"])
    sac_loss = SACLoss(actor, critic, action_spec=env.action_spec)
    target_update = SoftUpdate(sac_loss, tau=0.01)
    sar_loss = SARLoss(encoder, actor, action_dim, FEATURES, sar_options={"hidden_dim": 64, "num_theta": 32})
    optim = torch.optim.Adam([*sac_loss.parameters(), *sar_loss.parameters()], lr=5e-4)

    t = sar_loss.seq_len
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(10_000),
        sampler=SliceSampler(slice_len=t, end_key=("next", "done"), strict_length=True),
        batch_size=args.batch * t,
    )
    last: dict[str, float] = {}
    for _ in range(args.rollouts):
        with torch.no_grad():
            buffer.extend(env.rollout(args.rollout_steps, actor, break_when_any_done=False))
        for _ in range(args.updates):
            windows = buffer.sample().reshape(-1, t)  # (B, T), inside one episode each
            sac = sac_loss(windows[:, 0])
            sar = sar_loss(windows)
            total = sac["loss_actor"] + sac["loss_qvalue"] + sac["loss_alpha"] + sar["loss_sar"]
            optim.zero_grad(set_to_none=True)
            total.backward()
            optim.step()
            target_update.step()
            last = {k: round(float(v.detach()), 4) for k, v in {**sac, **sar}.items() if v.numel() == 1}
    env.close()
    out = {"task": args.task, "updates": args.rollouts * args.updates, "losses": last}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
