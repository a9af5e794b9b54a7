"""CRESP: CF of the discounted reward sequence from stored actions; its loss and its own update
against the authors' (tests/helpers/authors.py)."""

from __future__ import annotations

import copy
import math

import pytest
import torch

import sarl.objectives.cresp as cresp_mod
from helpers.authors import (
    B6,
    CRESP_CODE,
    _best,
    _capture,
    _ctx,
    _grads,
    _infonce_heads,
    _max_diff,
    cresp_authors,
)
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
    tiny_buffer,
)
from sarl.agent import SACAgent
from sarl.augment import random_shift
from sarl.config import AgentConfig
from sarl.objectives.base import make_objective
from sarl.objectives.cf import cf_target, discounted, per_head_infonce
from sarl.objectives.cresp import CRESPConfig, cresp_loss
from sarl.replay import Batch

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


# ---------------------------------------------- against the authors' code (tests/helpers/authors.py)


def test_cresp_code_setting_matches_its_authors_two_copy_update(monkeypatch):
    seen = _capture(monkeypatch, cresp_mod, "cresp_loss")
    for seed in range(20):
        w = make_world(seed)
        obj = build("cresp", CRESP_CODE, w)
        batch = make_batch(b=B6, seed=seed)
        ctx = _ctx(w, batch, 2)
        torch.manual_seed(seed)
        loss, metrics = obj.loss(batch, ctx)
        pc, ps, tc, ts = seen["args"]
        authors = cresp_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1)
        by_ce = [
            set(_best(per_head_infonce(c, s, tc, ts)[0], 5).tolist())
            for c, s in zip(pc.chunk(2), ps.chunk(2), strict=True)
        ]
        if by_ce != authors.cl_heads:
            break
    else:
        raise AssertionError("no seed in 20 separated the two rankings")
    assert (
        _infonce_heads(
            pc, ps, tc, ts, 2, top_k=5, head_rank="surrogate", copy_heads="per_copy", infonce_copies="sum"
        )
        == authors.cl_heads
    )
    assert (
        _infonce_heads(
            pc, ps, tc, ts, 2, top_k=5, head_rank="loss", copy_heads="per_copy", infonce_copies="sum"
        )
        == by_ce
    )
    assert float(metrics["mse"]) == pytest.approx(float(authors.mse.detach()), rel=1e-6)
    assert abs(loss.item() - authors.loss_ce.item()) < 1e-5  # with their 0.01 * std term
    inputs = [ctx.features_all, *obj.predictor.parameters()]
    got = _grads(loss, inputs)
    assert _max_diff(got, _grads(authors.loss, inputs)) < 1e-6
    without_std = cresp_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1, std_weight=0.0)
    assert _max_diff(got, _grads(without_std.loss, inputs)) > 1e-5  # the std term counts
    ce_obj = build("cresp", {**CRESP_CODE, "head_rank": "loss"}, w)
    ce_obj.load_state_dict(obj.state_dict())
    torch.manual_seed(seed)
    ce_loss, _ = ce_obj.loss(batch, ctx)
    assert float((_grads(ce_loss, [ctx.features_all])[0] - got[0]).abs().max()) > 1e-4


CRESP_AGENT = AgentConfig(hidden_dim=16, num_filters=4, feature_dim=8, batch_size=6)


def _shifter(seed: int):
    """A fixed sequence of random shifts (pad 2): the n-th call shifts by the n-th draw."""
    g = torch.Generator().manual_seed(seed)
    return lambda x: random_shift(x, 2, shifts=torch.randint(-2, 3, (x.shape[0], 2), generator=g))


def test_cresp_own_update_is_the_authors_step_after_the_actor_on_a_fresh_batch(monkeypatch):
    # MIRALab-USTC/RL-CRESP ``Agent.update``: critic, then actor, then ``update_extr`` on a batch
    # of its own, two fresh augmentations, its own backward and an AdamW (0.9, 0.95), weight decay
    # 0, step over the encoder and the predictor. sarl's agent against a DrQ agent on the same
    # weights, augmentations and policy noise, and the CF step written out by hand.
    torch.manual_seed(0)
    obj = make_objective("cresp", CRESP_CODE, OBS, A, CRESP_AGENT.feature_dim)
    agent = SACAgent(OBS, A, CRESP_AGENT, obj)
    drq = SACAgent(OBS, A, CRESP_AGENT)
    drq.load_state_dict({k: v for k, v in agent.state_dict().items() if not k.startswith("objective.")})
    start = copy.deepcopy(obj)
    batch = agent.sample(tiny_buffer())
    n = CRESP_AGENT.batch_size
    assert batch.obs.shape[0] == 2 * n  # the critic's half and the CF update's half
    thetas: list[torch.Tensor] = []
    draw = cresp_mod.sample_theta
    monkeypatch.setattr(cresp_mod, "sample_theta", lambda *a, **k: thetas.append(draw(*a, **k)) or thetas[-1])
    grads: dict = {}
    step = agent.objective_opt.step

    def spy_step(*a, **k):
        grads["g"] = [
            None if p.grad is None else p.grad.clone() for p in agent.objective_opt.param_groups[0]["params"]
        ]
        return step(*a, **k)

    monkeypatch.setattr(agent.objective_opt, "step", spy_step)
    for a, seed in ((agent, 1), (drq, 1)):
        a.augment = _shifter(seed)
        torch.manual_seed(11)
        a.update(
            batch
            if a is agent
            else Batch(**{f: None if v is None else v[:n] for f, v in vars(batch).items()})
        )
    # Critic, actor, temperature and the target critic: DrQ's update (the CF loss is not in the
    # critic's backward, and the actor step, which re-encodes with the stepped encoder, came first).
    theirs = dict(drq.named_parameters())
    for name, p in agent.named_parameters():
        if not name.startswith(("objective.", "encoder.", "target_encoder.")):
            assert torch.equal(p, theirs[name]), name
    # The CF step by hand: DrQ's encoder after its step, the initial predictor, the second half of
    # the batch, the 5th and 6th shifts of the sequence, the same theta.
    enc, pred = copy.deepcopy(drq.encoder), copy.deepcopy(start)
    aux = Batch(**{f: None if v is None else v[n:] for f, v in vars(batch).items()})
    shift = _shifter(1)
    for _ in range(4):  # the critic's two observation and two next-observation copies
        shift(aux.obs)
    z = torch.cat([enc(shift(aux.obs)), enc(shift(aux.obs))])  # obs1, obs2
    (theta,) = thetas
    r = aux.seq_reward * 0.9 ** torch.arange(aux.seq_reward.shape[1])
    inner = theta @ r.t()  # (S, B)
    tc, ts = (math.pi / 2 * torch.cos(inner)).t(), (math.pi / 2 * torch.sin(inner)).t()
    acts = aux.seq_action.flatten(1).repeat(2, 1)
    pc, ps = pred.predictor(torch.cat([z, acts], -1), theta)
    authors = cresp_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1)
    params = [*enc.parameters(), *pred.predictor.parameters()]
    want = torch.autograd.grad(authors.loss, params)
    assert _max_diff(grads["g"], list(want)) < 1e-5
    opt = torch.optim.AdamW(params, lr=CRESP_AGENT.lr, betas=(0.9, 0.95), weight_decay=0.0)
    for p, g in zip(params, want, strict=True):
        p.grad = g
    opt.step()
    mine = [*agent.encoder.parameters(), *agent.objective.predictor.parameters()]
    assert _max_diff([p.detach() for p in mine], [p.detach() for p in params]) < 1e-6
    assert any(
        not torch.equal(p, q)
        for p, q in zip(agent.encoder.parameters(), drq.encoder.parameters(), strict=True)
    )
    # A second CF step (Adam's first step does not depend on its betas; the second does).
    agent.augment, shift = _shifter(2), _shifter(2)
    agent._separate_objective_update(aux, {})
    z = torch.cat([enc(shift(aux.obs)), enc(shift(aux.obs))])
    theta = thetas[1]
    inner = theta @ r.t()
    tc, ts = (math.pi / 2 * torch.cos(inner)).t(), (math.pi / 2 * torch.sin(inner)).t()
    pc, ps = pred.predictor(torch.cat([z, acts], -1), theta)
    authors = cresp_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1)
    opt.zero_grad()
    authors.loss.backward()
    opt.step()
    # Measured: 6e-8 here; with the learner's betas (0.9, 0.999) instead, 5e-6.
    assert _max_diff([p.detach() for p in mine], [p.detach() for p in params]) < 5e-7


def test_cresp_critic_loss_option_keeps_the_one_backward():
    torch.manual_seed(0)
    options = {**CRESP_CODE, "cf_update": "critic_loss", "adam_beta2": 0.999, "std_weight": 0.0}
    agent = SACAgent(OBS, A, CRESP_AGENT, make_objective("cresp", options, OBS, A, CRESP_AGENT.feature_dim))
    batch = agent.sample(tiny_buffer())
    assert batch.obs.shape[0] == CRESP_AGENT.batch_size
    seen = {}
    orig = agent.objective.loss
    agent.objective.loss = lambda b, ctx: seen.setdefault("ctx", ctx) and orig(b, ctx)
    agent.update(batch)
    # The objective read the critic's own pass (both copies), not a pass of its own.
    assert seen["ctx"].features_all.shape[0] == CRESP_AGENT.aug_m * CRESP_AGENT.batch_size
    held = {id(p) for g in agent.objective_opt.param_groups for p in g["params"]}
    assert held.isdisjoint(id(p) for p in agent.encoder.parameters())
