"""CURL: bilinear InfoNCE; W and the online encoder learn, the momentum key path does not; the
logits and loss against the authors'."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from helpers.authors import B6, _grads, _max_diff
from helpers.objectives import FEAT, build, grads_all_nonzero, make_batch, make_ctx, make_world
from sarl.objectives.base import UpdateContext
from sarl.objectives.curl import curl_logits, curl_loss


def test_logits_by_hand():
    q = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    k = torch.tensor([[1.0, 0.0], [0.0, 2.0]])
    # W = I: q k^T = [[1, 0], [0, 2]]; minus row max -> [[0, -1], [-2, 0]].
    torch.testing.assert_close(curl_logits(q, k, torch.eye(2)), torch.tensor([[0.0, -1.0], [-2.0, 0.0]]))
    # W = [[0, 1], [1, 0]]: q W k^T = [[0, 2], [1, 0]] -> [[-2, 0], [0, -1]].
    w = torch.tensor([[0.0, 1.0], [1.0, 0.0]])
    torch.testing.assert_close(curl_logits(q, k, w), torch.tensor([[-2.0, 0.0], [0.0, -1.0]]))


def test_loss_by_hand():
    q = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    k = torch.tensor([[1.0, 0.0], [0.0, 2.0]])
    loss, parts = curl_loss(q, k, torch.eye(2))
    # rows: -log softmax([0, -1])[0] = log(1 + e^-1); -log softmax([-2, 0])[1] = log(1 + e^-2).
    expected = 0.5 * (math.log1p(math.exp(-1.0)) + math.log1p(math.exp(-2.0)))
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    assert float(parts["acc"]) == 1.0
    loss_w, parts_w = curl_loss(q, k, torch.tensor([[0.0, 1.0], [1.0, 0.0]]))
    expected_w = 0.5 * (math.log1p(math.exp(2.0)) + math.log1p(math.exp(1.0)))
    assert loss_w.item() == pytest.approx(expected_w, rel=1e-6) and float(parts_w["acc"]) == 0.0


def test_key_is_the_momentum_encoder_on_a_second_augmentation():
    w = make_world()
    obj = build("curl", {}, w)
    batch = make_batch()
    calls = []

    def aug(x):
        calls.append(x.shape[0])
        return torch.flip(x, dims=[-1])  # a deterministic "augmentation" to check the key by hand

    ctx = make_ctx(w, batch, augment=aug)  # one call for the query (the learner's pass)
    with torch.no_grad():
        for p in w.target_encoder.parameters():
            p.mul_(0.5)  # make the EMA encoder differ from the online one
    loss, m = obj.loss(batch, ctx)
    assert calls == [4, 4]  # query view (learner) + key view (objective)
    key = w.target_encoder(torch.flip(batch.obs, dims=[-1]))
    expected, _ = curl_loss(ctx.features, key, obj.W)
    assert loss.item() == pytest.approx(expected.item(), rel=1e-6)
    assert set(m) == {"acc"}


def test_gradients_w_and_online_encoder_only():
    w = make_world()
    obj = build("curl", {}, w)
    assert obj.W.shape == (FEAT, FEAT) and (obj.W >= 0).all() and (obj.W < 1).all()  # U[0, 1) as CURL
    batch = make_batch()
    loss, _ = obj.loss(batch, make_ctx(w, batch))
    loss.backward()
    assert obj.W.grad is not None and obj.W.grad.abs().sum() > 0
    assert grads_all_nonzero(w.encoder.parameters())
    assert all(p.grad is None for p in w.target_encoder.parameters())  # momentum key path
    for m in (w.actor, w.critic):
        assert all(p.grad is None for p in m.parameters())
    opt = obj.make_optimizer(5e-4)
    assert opt.param_groups[0]["lr"] == 1e-3 and opt.param_groups[0]["params"] == [obj.W]


# ---------------------------------------------- against the authors' code (tests/helpers/authors.py)


def test_curl_logits_and_loss_match_its_authors():
    w = make_world()
    obj = build("curl", {}, w)
    batch = make_batch(b=B6)
    flip = lambda x: torch.flip(x, dims=[-1])  # noqa: E731 - a fixed augmentation
    ctx = UpdateContext(
        augment=flip,
        features=w.encoder(batch.obs),
        obs_aug=batch.obs,
        step=0,
        discount=0.99,
    )
    loss, _ = obj.loss(batch, ctx)
    z_a, z_pos = ctx.features, w.target_encoder(flip(batch.obs)).detach()
    logits = z_a @ (obj.W @ z_pos.T)
    logits = logits - logits.max(1)[0][:, None]
    theirs = F.cross_entropy(logits, torch.arange(B6))
    assert float((curl_logits(z_a, z_pos, obj.W) - logits).detach().abs().max()) < 1e-6
    assert abs(loss.item() - theirs.item()) < 1e-6
    inputs = [ctx.features, obj.W]
    assert _max_diff(_grads(loss, inputs), _grads(theirs, inputs)) < 1e-6
