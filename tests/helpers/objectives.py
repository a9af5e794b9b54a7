"""Objectives: tiny real networks, window batches and a real UpdateContext (tests/objectives/)."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from sarl.augment import random_shift
from sarl.nets import Actor, Critic, Encoder
from sarl.objectives.base import AgentModules, Objective, UpdateContext, make_objective
from sarl.replay import Batch, ReplayBuffer

OBS = (9, 16, 16)
A = 2
FEAT = 8
T = 5
B = 4


@dataclass
class World:
    """Real sarl networks on tiny shapes."""

    encoder: Encoder
    target_encoder: Encoder
    actor: Actor
    critic: Critic
    critic_target: Critic

    def modules(self) -> AgentModules:
        return AgentModules(
            encoder=self.encoder,
            actor=self.actor,
            target_encoder=self.target_encoder,
            critic=self.critic,
            critic_target=self.critic_target,
        )


def make_world(seed: int = 0) -> World:
    torch.manual_seed(seed)
    enc = Encoder(OBS, FEAT, num_filters=4)
    actor = Actor(FEAT, A, hidden_dim=16)
    critic = Critic(FEAT, A, hidden_dim=16)
    # A trainable copy: a test can then prove the key/target path gets no gradient.
    tenc = copy.deepcopy(enc)
    return World(enc, tenc, actor, critic, copy.deepcopy(critic))


def make_batch(b: int = B, t: int = T, seed: int = 0, overlapping: bool = False) -> Batch:
    """Windows of ``t`` steps; with ``overlapping`` window i starts at slot i (slots shared)."""
    g = torch.Generator().manual_seed(seed)
    n_slots = b + t if overlapping else b * t
    frames = torch.randint(0, 256, (n_slots + 1, *OBS), dtype=torch.uint8, generator=g)
    if overlapping:
        idx = torch.arange(b)[:, None] + torch.arange(t)[None, :]
    else:
        idx = torch.arange(b * t).view(b, t)
    seq_obs = frames[idx]
    return Batch(
        obs=seq_obs[:, 0].clone(),
        action=torch.rand(b, A, generator=g) * 2 - 1,
        reward=torch.rand(b, generator=g),
        not_done=torch.ones(b),
        next_obs=frames[idx[:, 0] + 1].clone(),
        index=idx[:, 0].clone(),
        seq_obs=seq_obs,
        seq_next_obs=frames[idx + 1],
        seq_action=torch.rand(b, t, A, generator=g) * 2 - 1,
        seq_reward=torch.rand(b, t, generator=g),
        seq_not_done=torch.ones(b, t),
        seq_index=idx,
        seq_mask=torch.ones(b, t, dtype=torch.bool),
    )


def shift(obs: torch.Tensor) -> torch.Tensor:
    """A real random shift (DrQ) on uint8 frames."""
    return random_shift(obs, 2)


def make_ctx(world: World, batch: Batch, augment=shift, step: int = 0) -> UpdateContext:
    obs_aug = augment(batch.obs)
    return UpdateContext(
        augment=augment,
        features=world.encoder(obs_aug),
        obs_aug=obs_aug,
        step=step,
        discount=0.99,
    )


def build(method: str, options: dict, world: World) -> Objective:
    obj = make_objective(method, options, OBS, A, FEAT)
    assert obj is not None
    obj.bind(world.modules())
    return obj


def grads_none_or_zero(module: torch.nn.Module) -> bool:
    return all(p.grad is None or not p.grad.any() for p in module.parameters())


def grads_all_nonzero(params) -> bool:
    params = list(params)
    return bool(params) and all(p.grad is not None and p.grad.abs().sum() > 0 for p in params)


def losses_around_actor_change(method: str, options: dict, seed: int, scale: float | None):
    """``(loss, metrics)`` of ``method`` on one batch before and after moving every actor weight
    (by ``scale * randn`` or, with ``scale=None``, by +1), same RNG seed for both losses."""
    w = make_world()
    obj = build(method, options, w)
    batch = make_batch()
    ctx = make_ctx(w, batch)
    torch.manual_seed(seed)
    before = obj.loss(batch, ctx)
    with torch.no_grad():
        for p in w.actor.parameters():
            p.add_(1.0 if scale is None else scale * torch.randn_like(p))
    torch.manual_seed(seed)
    return before, obj.loss(batch, ctx)


def tiny_buffer(seed: int = 0) -> ReplayBuffer:
    """Three episodes of 9, 4 and 12 transitions (the 4-transition one holds no 5-step window)."""
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(200, OBS, A, frame_stack=3, seed=seed)
    for length in (9, 4, 12):
        buf.add_first(rng.integers(0, 256, OBS, dtype=np.uint8))
        for k in range(length):
            buf.add(
                rng.uniform(-1, 1, A),
                float(rng.uniform()),
                rng.integers(0, 256, OBS, dtype=np.uint8),
                terminated=(k == length - 1),
            )
    return buf
