"""CRESP: CF of the discounted reward sequence from stored actions."""

from __future__ import annotations

import math

import pytest
import torch

from helpers.objectives import (
    FEAT,
    OBS,
    A,
    T,
    build,
    grads_all_nonzero,
    losses_around_actor_change,
    make_batch,
    make_ctx,
    make_world,
)
from sarl.objectives.base import make_objective
from sarl.objectives.cf import cf_target, discounted
from sarl.objectives.cresp import CRESPConfig, cresp_loss

SMALL = {"hidden_dim": 16, "num_theta": 8}


def _zero_output(obj) -> None:
    with torch.no_grad():
        obj.predictor.rest[-1].weight.zero_()
        obj.predictor.rest[-1].bias.zero_()


def test_cresp_loss_is_mse_only_on_the_toy():
    pc = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    tc = torch.tensor([[1.0, 0.0], [1.0, -1.0]])
    loss, parts = cresp_loss(pc, torch.zeros(2, 2), tc, torch.tensor([[1.0, 0.0], [0.0, 1.0]]))
    torch.testing.assert_close(loss, torch.tensor(1.5))  # 1 (cos) + 0.5 (sin), no cosine term
    assert "cs" not in parts


def test_reward_sequence_target_by_hand():
    # r = (1, 1, 1, 1, 1), gamma_r = 0.9: r^s = (1, .9, .81, .729, .6561); theta = e_1 + e_3.
    r = torch.ones(1, 5)
    rs = discounted(r, 0.9)
    c, s = cf_target(torch.tensor([[1.0, 0.0, 1.0, 0.0, 0.0]]), rs)
    torch.testing.assert_close(c, torch.tensor([[math.cos(1.81)]]))
    torch.testing.assert_close(s, torch.tensor([[math.sin(1.81)]]))


def test_zero_predictor_loss_is_one_and_target_uses_rewards():
    w = make_world()
    obj = build("cresp", {**SMALL, "std_weight": 0.0}, w)
    _zero_output(obj)
    batch = make_batch()
    loss, m = obj.loss(batch, make_ctx(w, batch))
    assert loss.item() == pytest.approx(1.0, abs=1e-5)  # mean(cos^2 + sin^2) with G = 0
    assert "std" not in m
    # With a live predictor the loss depends on the rewards (target) and the stored actions (input).
    obj = build("cresp", SMALL, w)
    ctx = make_ctx(w, batch)
    torch.manual_seed(0)
    l1, _ = obj.loss(batch, ctx)
    batch.seq_reward.mul_(3.0)
    torch.manual_seed(0)
    l2, _ = obj.loss(batch, ctx)
    batch.seq_action.uniform_(-1, 1)
    torch.manual_seed(0)
    l3, _ = obj.loss(batch, ctx)
    assert l1.item() != pytest.approx(l2.item(), abs=1e-6)
    assert l2.item() != pytest.approx(l3.item(), abs=1e-6)


def test_stored_actions_not_the_policy():
    (l1, _), (l2, _) = losses_around_actor_change("cresp", SMALL, seed=0, scale=None)
    assert l1.item() == pytest.approx(l2.item(), rel=1e-6)


def test_gradients_reach_encoder_and_predictor_only():
    w = make_world()
    obj = build("cresp", SMALL, w)
    batch = make_batch()
    loss, _ = obj.loss(batch, make_ctx(w, batch))
    loss.backward()
    assert grads_all_nonzero(w.encoder.parameters())
    assert grads_all_nonzero(obj.predictor.parameters())
    for m in (w.actor, w.critic, w.target_encoder):
        assert all(p.grad is None for p in m.parameters())
    assert obj.predictor.state_dim == FEAT + T * A and obj.predictor.theta_dim == T


def test_code_options_heads_and_infonce():
    w = make_world()
    obj = build(
        "cresp",
        {**SMALL, "num_heads": 7, "top_k": 5, "cosine_loss": "infonce", "target_scale": math.pi / 2},
        w,
    )
    batch = make_batch()
    loss, m = obj.loss(batch, make_ctx(w, batch))
    assert torch.isfinite(loss) and {"mse", "infonce", "infonce_acc"} <= set(m)
    with pytest.raises(ValueError, match="top_k"):
        CRESPConfig(num_heads=2, top_k=3)
    with pytest.raises(ValueError, match="cosine_loss"):
        CRESPConfig(cosine_loss="cosine")


def test_learn_mu_trains_the_mean_of_theta():
    w = make_world()
    fixed = build("cresp", SMALL, w)
    batch = make_batch()
    loss, _ = fixed.loss(batch, make_ctx(w, batch))
    loss.backward()
    assert fixed.theta_mu.grad is None and not fixed.theta_mu.requires_grad
    opt = {id(p) for g in fixed.make_optimizer(1e-3).param_groups for p in g["params"]}
    assert id(fixed.theta_mu) not in opt
    learned = build("cresp", {**SMALL, "learn_mu": True}, w)
    loss, _ = learned.loss(batch, make_ctx(w, batch))
    loss.backward()
    assert learned.theta_mu.grad is not None and learned.theta_mu.grad.abs().sum() > 0
    opt = {id(p) for g in learned.make_optimizer(1e-3).param_groups for p in g["params"]}
    assert id(learned.theta_mu) in opt
    assert set(fixed.state_dict()) == set(learned.state_dict())  # same checkpoint keys either way


def test_two_copies_sum_the_copies_losses():
    # G == 0: per copy MSE = mean(cos^2 + sin^2) = 1; two copies add up to 2.
    w = make_world()
    obj = build("cresp", {**SMALL, "aux_copies": 2, "std_weight": 0.0}, w)
    _zero_output(obj)
    batch = make_batch()
    loss, m = obj.loss(batch, make_ctx(w, batch))
    assert loss.item() == pytest.approx(2.0, abs=1e-5) and float(m["mse"]) == pytest.approx(2.0, abs=1e-5)
    with pytest.raises(ValueError, match="aux_copies"):
        CRESPConfig(aux_copies=0)


def test_std_term_by_hand():
    # G = 0, one state, S = 2: squared errors cos (1, 0) and sin (0, 1); each has the unbiased std
    # sqrt(2 * 0.5^2 / 1) = 1/sqrt(2) over the two frequencies; the term is their mean.
    pc = torch.zeros(1, 2)
    tc, ts = torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 1.0]])
    loss, parts = cresp_loss(pc, pc, tc, ts, std_weight=0.01)
    assert float(parts["std"]) == pytest.approx(1 / math.sqrt(2), abs=1e-6)
    assert loss.item() == pytest.approx(1.0 + 0.01 / math.sqrt(2), abs=1e-6)  # MSE 0.5 + 0.5
    # Two copies add their terms; the default CRESP loss carries it with weight 0.01.
    loss2, parts2 = cresp_loss(torch.zeros(2, 2), torch.zeros(2, 2), tc, ts, copies=2, std_weight=0.01)
    assert float(parts2["std"]) == pytest.approx(2 / math.sqrt(2), abs=1e-6)
    assert CRESPConfig().std_weight == 0.01


def test_cresp_optimizer_and_update_options():
    c = CRESPConfig()
    assert (c.cf_update, c.cf_update_freq, c.adam_beta2) == ("fresh_batch", 1, 0.95)
    w = make_world()
    obj = build("cresp", SMALL, w)
    assert obj.separate_update and obj.fresh_batch
    opt = obj.make_optimizer(1e-3)
    held = {id(p) for g in opt.param_groups for p in g["params"]}
    assert {id(p) for p in w.encoder.parameters()} <= held  # its own update steps the encoder
    assert {id(p) for p in obj.predictor.parameters()} <= held
    assert all(g["betas"] == (0.9, 0.95) for g in opt.param_groups)
    joint = build("cresp", {**SMALL, "cf_update": "critic_loss", "adam_beta2": 0.999}, w)
    assert not joint.separate_update and not joint.fresh_batch
    held = {id(p) for g in joint.make_optimizer(1e-3).param_groups for p in g["params"]}
    assert held.isdisjoint(id(p) for p in w.encoder.parameters())
    every10 = build("cresp", {**SMALL, "cf_update_freq": 10}, w)
    assert [s for s in range(25) if every10.update_due(s)] == [0, 10, 20]
    assert not build("cresp", {**SMALL, "cf_update": "critic_batch"}, w).fresh_batch
    for bad, match in (
        ({"cf_update": "sometimes"}, r"method_options.cf_update='sometimes' is not valid; valid: \['fresh"),
        (
            {"cf_update_freq": 0},
            r"method_options.cf_update_freq=0 is out of range: valid values lie in \[1, inf\)",
        ),
        ({"cf_update": "critic_loss", "cf_update_freq": 10}, "cf_update_freq=10 needs an update of its own"),
        ({"adam_beta2": 1.0}, r"adam_beta2=1.0 is out of range: valid values lie in \[0.0, 1.0\)"),
        ({"std_weight": -1.0}, r"std_weight=-1.0 is out of range: valid values lie in \[0.0, inf\)"),
    ):
        with pytest.raises(ValueError, match=match):
            CRESPConfig(**bad)
    unbound = make_objective("cresp", SMALL, OBS, A, FEAT)
    with pytest.raises(RuntimeError, match="bind"):
        unbound.make_optimizer(1e-3)
