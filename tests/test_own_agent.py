"""examples/own_agent.py runs: SAR added to a non-sarl PyTorch agent trains its encoder."""

from __future__ import annotations

import math

import numpy as np
import torch

from conftest import example_module
from sarl.objectives.base import AgentModules, UpdateContext, make_objective
from sarl.replay import ReplayBuffer


def test_example_runs_and_logs_sar_metrics():
    mod = example_module("own_agent")
    history = mod.main(num_updates=2, batch_size=4)
    assert len(history) == 2
    for m in history:
        assert {"rl_loss", "aux/sar/mse", "aux/sar/cs"} <= set(m)
        assert all(math.isfinite(v) for v in m.values())


def test_example_contract_sar_gradient_reaches_the_users_encoder_not_policy():
    mod = example_module("own_agent")
    torch.manual_seed(0)
    enc, policy = mod.MyEncoder(), mod.MyPolicy()
    enc(torch.zeros(1, *mod.OBS_SHAPE, dtype=torch.uint8))
    sar = make_objective(
        "sar", {"hidden_dim": 16, "num_theta": 8}, mod.OBS_SHAPE, mod.ACTION_DIM, mod.FEATURE_DIM
    )
    sar.bind(AgentModules(encoder=enc, actor=policy))
    buf = ReplayBuffer(200, mod.OBS_SHAPE, mod.ACTION_DIM)
    mod.fill_buffer(buf, np.random.default_rng(0), episodes=2, length=8)
    batch = buf.sample_sequences(4, sar.seq_len)
    feats = enc(batch.obs)
    ctx = UpdateContext(
        augment=lambda x: x,
        features=feats,
        obs_aug=batch.obs,
        step=0,
        discount=0.99,
    )
    loss, _ = sar.loss(batch, ctx)
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())
    assert all(p.grad is None for p in policy.parameters())
