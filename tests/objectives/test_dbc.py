"""DBC: bisimulation loss by hand; transition and reward models learn; encoder gradients; the
losses against the authors'."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from helpers.authors import B6, _ctx, _grads, _max_diff
from helpers.objectives import build, grads_all_nonzero, make_batch, make_ctx, make_world
from sarl.objectives.dbc import DBCConfig, bisim_loss, gaussian_w2, transition_nll

SMALL = {"transition_width": 16, "reward_width": 16}

# Two states paired with each other: z, rewards, predicted next-latent Gaussians.
Z = torch.tensor([[0.0, 0.0], [1.0, 2.0]])
R = torch.tensor([1.0, 0.0])
MU = torch.tensor([[0.0, 0.0], [3.0, 0.0]])
SIG = torch.tensor([[1.0, 1.0], [1.0, 5.0]])
PERM = torch.tensor([1, 0])


def test_w2_between_diagonal_gaussians():
    # (mu diff)^2 = (9, 0), (sigma diff)^2 = (0, 16): per dim sqrt(9), sqrt(16); total sqrt(25).
    torch.testing.assert_close(
        gaussian_w2(MU[:1], SIG[:1], MU[1:], SIG[1:], elementwise=True), torch.tensor([[3.0, 4.0]])
    )
    torch.testing.assert_close(gaussian_w2(MU[:1], SIG[:1], MU[1:], SIG[1:]), torch.tensor([5.0]))


def test_bisim_loss_paper_form_by_hand():
    # ||z_0 - z_1||_1 = 3, |r_0 - r_1| = 1, W2 = 5, gamma = 0.5: target 3.5, loss (3 - 3.5)^2.
    loss, parts = bisim_loss(Z, R, MU, SIG, PERM, 0.5, "paper")
    assert loss.item() == pytest.approx(0.25)
    assert float(parts["z_dist"]) == pytest.approx(3.0) and float(parts["bisim_target"]) == pytest.approx(3.5)


def test_bisim_loss_code_form_by_hand():
    # smooth-L1 per dim of z diff (-1, -2): (0.5, 1.5); of r diff 1: 0.5; W2 per dim (3, 4);
    # target (0.5 + 0.5*3, 0.5 + 0.5*4) = (2, 2.5); loss = mean((0.5-2)^2, (1.5-2.5)^2) = 1.625.
    loss, _ = bisim_loss(Z, R, MU, SIG, PERM, 0.5, "code")
    assert loss.item() == pytest.approx(1.625)


def test_bisim_target_is_detached():
    z = Z.clone().requires_grad_(True)
    mu = MU.clone().requires_grad_(True)
    loss, _ = bisim_loss(z, R, mu, SIG, PERM, 0.5, "paper")
    loss.backward()
    # Both pairs (0,1) and (1,0) have d_z = 3 vs target 3.5; each adds 2 * (3 - 3.5) * d|z_0 - z_1|/dz_0
    # = -(sign(z_0 - z_1)) = (1, 1) to z_0; the mean over 2 pairs gives (1, 1) (and (-1, -1) for z_1).
    torch.testing.assert_close(z.grad, torch.tensor([[1.0, 1.0], [-1.0, -1.0]]))
    assert mu.grad is None


def test_transition_nll_by_hand():
    val = transition_nll(torch.tensor([[0.0]]), torch.tensor([[2.0]]), torch.tensor([[1.0]]))
    assert val.item() == pytest.approx(0.5 * 0.25 + math.log(2.0))


def test_models_and_encoder_get_gradients_nothing_else():
    w = make_world()
    obj = build("dbc", SMALL, w)
    batch = make_batch()
    loss, m = obj.loss(batch, make_ctx(w, batch))
    assert {"bisim", "transition_nll", "reward_mse", "z_dist", "bisim_target", "sigma_mean"} <= set(m)
    loss.backward()
    assert grads_all_nonzero(obj.transition.parameters())
    assert grads_all_nonzero(obj.reward_decoder.parameters())
    assert grads_all_nonzero(w.encoder.parameters())
    for mod in (w.actor, w.critic, w.target_encoder):
        assert all(p.grad is None for p in mod.parameters())
    assert obj.make_optimizer(5e-4).param_groups[0]["lr"] == 1e-3


def test_total_is_weighted_sum_and_options():
    w = make_world()
    batch = make_batch()
    for opts in ({}, {"distance": "paper", "next_encoder": "target", "augment_next": False}):
        obj = build("dbc", {**SMALL, **opts}, w)
        loss, m = obj.loss(batch, make_ctx(w, batch))
        total = 0.5 * float(m["bisim"]) + float(m["transition_nll"]) + float(m["reward_mse"])
        assert loss.item() == pytest.approx(total, rel=1e-5)
        assert 1e-4 <= m["sigma_mean"] <= 10.0
    with pytest.raises(ValueError, match="distance"):
        DBCConfig(distance="l2")


# ---------------------------------------------- against the authors' code (tests/helpers/authors.py)


def test_dbc_losses_match_its_authors():
    w = make_world()
    obj = build("dbc", {"transition_width": 16, "reward_width": 16}, w)
    batch = make_batch(b=B6)
    ctx = _ctx(w, batch, 1)
    torch.manual_seed(2)
    loss, m = obj.loss(batch, ctx)
    h, a, r = ctx.features, batch.action, batch.reward[:, None]
    torch.manual_seed(2)
    eps = torch.randn(B6, h.shape[1])  # the same draws, in sarl's order: noise, then the pairing
    perm = torch.randperm(B6)
    with torch.no_grad():
        next_h = w.encoder(batch.next_obs)
        mu1, sig1 = obj.transition(h, a)
    # update_encoder: bisimulation with element-wise smooth-L1 distances and the W2 of the predictions.
    z_dist = F.smooth_l1_loss(h, h[perm], reduction="none")
    r_dist = F.smooth_l1_loss(r, r[perm], reduction="none")
    w2 = torch.sqrt((mu1 - mu1[perm]).pow(2) + (sig1 - sig1[perm]).pow(2))
    encoder_loss = (z_dist - (r_dist + 0.99 * w2)).pow(2).mean()
    # update_transition_reward_model: Gaussian NLL of the next latent, reward of a sampled next latent.
    mu, sig = obj.transition(h, a)
    transition_loss = torch.mean(0.5 * ((mu - next_h) / sig).pow(2) + torch.log(sig))
    reward_loss = F.mse_loss(obj.reward_decoder(mu + sig * eps), r)
    theirs = 0.5 * encoder_loss + transition_loss + reward_loss
    parts = {"bisim": encoder_loss, "transition_nll": transition_loss, "reward_mse": reward_loss}
    for key, value in parts.items():
        assert abs(float(m[key]) - value.item()) < 1e-6, key
    inputs = [ctx.features, *obj.parameters()]
    assert _max_diff(_grads(loss, inputs), _grads(theirs, inputs)) < 1e-6
