"""Characteristic-function pieces shared by SAR and CRESP, on hand-computed values: targets,
InfoNCE and its surrogate, head selection and ranking."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

import sarl.objectives.cresp as cresp_mod
import sarl.objectives.sar as sar_mod
from helpers.authors import _stand_in_cl
from sarl.objectives.cf import (
    CFPredictor,
    cf_loss,
    cf_target,
    discounted,
    per_head_cosine,
    per_head_infonce,
    per_head_infonce_surrogate,
    per_head_mse,
    sample_theta,
    select_heads,
)


def test_discounted_rewards():
    r = torch.tensor([[1.0, 1.0, 1.0], [2.0, 0.0, 4.0]])
    out = discounted(r, 0.5)
    assert torch.equal(out, torch.tensor([[1.0, 0.5, 0.25], [2.0, 0.0, 1.0]]))


def test_cf_target_is_cos_sin_of_inner_product_for_a_hand_made_sequence():
    # T = 2 steps, |A| = 2: a^s = (a_t, a_{t+1}) = ((0.5, -1), (0.25, 0)), flattened step-major.
    a_seq = torch.tensor([[[0.5, -1.0], [0.25, 0.0]]])
    x = a_seq.flatten(1)
    theta = torch.tensor(
        [
            [1.0, 1.0, 0.0, 0.0],  # <theta, a> = 0.5 - 1 = -0.5
            [0.0, 0.0, 2.0, 0.0],  # = 2 * 0.25 = 0.5
            [1.0, 0.0, 0.0, 3.0],
        ]
    )  # = 0.5
    c, s = cf_target(theta, x)
    assert c.shape == s.shape == (1, 3)
    torch.testing.assert_close(c, torch.tensor([[math.cos(-0.5), math.cos(0.5), math.cos(0.5)]]))
    torch.testing.assert_close(s, torch.tensor([[math.sin(-0.5), math.sin(0.5), math.sin(0.5)]]))
    c2, s2 = cf_target(theta, x, scale=math.pi / 2)
    torch.testing.assert_close(c2, math.pi / 2 * c)
    torch.testing.assert_close(s2, math.pi / 2 * s)


def test_sample_theta_shape_and_gradient_to_mu():
    mu = torch.zeros(3, requires_grad=True)
    th = sample_theta(5, mu, 1.0, generator=torch.Generator().manual_seed(0))
    assert th.shape == (5, 3)
    th.sum().backward()
    torch.testing.assert_close(mu.grad, torch.full((3,), 5.0))


@pytest.mark.parametrize("activation", ["swish", "relu"])
def test_split_predictor_equals_the_concat_mlp(activation):
    torch.manual_seed(0)
    pred = CFPredictor(state_dim=7, theta_dim=4, hidden_dim=32, depth=2, num_heads=3, activation=activation)
    with torch.no_grad():  # non-zero biases so the bias path is exercised too
        for p in pred.parameters():
            p.add_(0.1 * torch.randn_like(p))
    state, theta = torch.randn(5, 7), torch.randn(6, 4)
    c, s = pred(state, theta)
    assert c.shape == s.shape == (5, 6, 3)
    # The concat MLP, written out by hand: entry (b, s) is MLP([state_b; theta_s]), first layer
    # the unsplit Linear.
    lin = pred.concat_linear()
    for b in range(5):
        for k in range(6):
            out = pred.rest(lin(torch.cat([state[b], theta[k]])))
            torch.testing.assert_close(c[b, k], out[:3], rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(s[b, k], out[3:], rtol=1e-5, atol=1e-6)


def test_split_predictor_init_is_one_orthogonal_matrix():
    pred = CFPredictor(state_dim=6, theta_dim=4, hidden_dim=16)
    w = pred.concat_linear().weight  # (16, 10): orthonormal columns
    torch.testing.assert_close(w.t() @ w, torch.eye(10), rtol=1e-5, atol=1e-5)


# --------------------------------------------------------------------------- the 2x2 toy losses
PRED_COS = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
TARG_COS = torch.tensor([[1.0, 0.0], [1.0, -1.0]])
PRED_SIN = torch.zeros(2, 2)
TARG_SIN = torch.tensor([[1.0, 0.0], [0.0, 1.0]])


def test_mse_on_2x2_toy():
    # cos: squared errors (0, 0, 0, 4) -> 1; sin: (1, 0, 0, 1) -> 0.5.
    torch.testing.assert_close(per_head_mse(PRED_COS, PRED_SIN, TARG_COS, TARG_SIN), torch.tensor([1.5]))


def test_cosine_term_on_2x2_toy():
    # row 0: (1,0).(1,0) = 1; row 1: (1,1).(1,-1) = 0  ->  1 - mean(1, 0) = 0.5 (paper eq 12).
    torch.testing.assert_close(per_head_cosine(PRED_COS, TARG_COS), torch.tensor([0.5]))


def test_paper_loss_on_2x2_toy():
    loss, parts = cf_loss(PRED_COS, PRED_SIN, TARG_COS, TARG_SIN, cosine_loss="cosine")
    torch.testing.assert_close(loss, torch.tensor(2.0))
    assert float(parts["mse"]) == pytest.approx(1.5) and float(parts["cs"]) == pytest.approx(0.5)
    assert float(parts["mse_cos"]) == pytest.approx(1.0) and float(parts["mse_sin"]) == pytest.approx(0.5)
    loss_none, _ = cf_loss(PRED_COS, PRED_SIN, TARG_COS, TARG_SIN, cosine_loss="none")
    torch.testing.assert_close(loss_none, torch.tensor(1.5))


def test_infonce_by_hand():
    # S = 1: state vectors [cos; sin] are b0 = (1, 0), b1 = (0, 1) for both prediction and target.
    pc, ps = torch.tensor([[1.0], [0.0]]), torch.tensor([[0.0], [1.0]])
    loss, acc = per_head_infonce(pc, ps, pc, ps, temperature=0.1)
    # logits = [[10, 0], [0, 10]]: each row's CE = log(1 + e^-10).
    torch.testing.assert_close(loss, torch.tensor([math.log1p(math.exp(-10.0))]))
    assert float(acc) == 1.0
    # Swapped targets: positives have logit 0, negatives 10: CE = log(1 + e^10).
    loss2, acc2 = per_head_infonce(pc, ps, ps, pc, temperature=0.1)
    torch.testing.assert_close(loss2, torch.tensor([math.log1p(math.exp(10.0))]))
    assert float(acc2) == 0.0
    # Scale invariance: the cosine similarity ignores the pi/2 target scale.
    loss3, _ = per_head_infonce(pc, ps, math.pi / 2 * pc, math.pi / 2 * ps, temperature=0.1)
    torch.testing.assert_close(loss3, loss)


def test_select_heads():
    v = torch.tensor([3.0, 1.0, 2.0, 5.0])
    s, idx = select_heads(v, 2, "min")
    assert float(s) == 3.0 and sorted(idx.tolist()) == [1, 2]
    s, idx = select_heads(v, 2, "max")
    assert float(s) == 8.0 and sorted(idx.tolist()) == [0, 3]
    with pytest.raises(ValueError, match="top_k"):
        select_heads(v, 5)


def test_loss_on_the_best_heads_only():
    # Three heads predicting constants 1, 2, 3 against zero targets: per-head MSE (cos) = 1, 4, 9.
    pc = torch.ones(2, 2, 3) * torch.tensor([1.0, 2.0, 3.0])
    zeros = torch.zeros(2, 2)
    pc.requires_grad_(True)
    loss, parts = cf_loss(pc, torch.zeros(2, 2, 3), zeros, zeros, cosine_loss="none", top_k=2)
    torch.testing.assert_close(loss, torch.tensor(5.0))
    loss.backward()
    assert pc.grad[..., 2].abs().sum() == 0 and pc.grad[..., :2].abs().sum() > 0  # worst head untouched


def test_two_copies_by_hand_joint_and_per_copy():
    # Two heads predicting constants, zero targets, 2 states x 1 frequency, 2 copies:
    # copy 0 heads (1, 3) -> per-head MSE (cos) 1, 9; copy 1 heads (2, 0) -> 4, 0.
    pc = torch.cat(
        [torch.ones(2, 1, 2) * torch.tensor([1.0, 3.0]), torch.ones(2, 1, 2) * torch.tensor([2.0, 0.0])]
    )
    zeros = torch.zeros(2, 1)
    kw = {"cosine_loss": "none", "top_k": 1, "copies": 2}
    # joint: per head 1 + 4 = 5 and 9 + 0 = 9 -> keeps head 0: 5. per copy: min(1, 9) + min(4, 0) = 1.
    loss, parts = cf_loss(pc, torch.zeros_like(pc), zeros, zeros, copy_heads="joint", **kw)
    torch.testing.assert_close(loss, torch.tensor(5.0))
    loss, _ = cf_loss(pc, torch.zeros_like(pc), zeros, zeros, copy_heads="per_copy", **kw)
    torch.testing.assert_close(loss, torch.tensor(1.0))
    assert float(parts["mse_cos"]) == pytest.approx((1 + 9 + 4 + 0) / 4)
    with pytest.raises(ValueError, match="copies"):
        cf_loss(pc, torch.zeros_like(pc), zeros, zeros, cosine_loss="none", copies=3)


def test_two_copies_infonce_mean_or_sum_of_the_copies():
    # S = 1: copy 0 predicts the targets (CE log(1 + e^-10) per row), copy 1 swaps them (log(1 + e^10)).
    pc, ps = torch.tensor([[1.0], [0.0]]), torch.tensor([[0.0], [1.0]])
    good, bad = math.log1p(math.exp(-10.0)), math.log1p(math.exp(10.0))
    two_c, two_s = torch.cat([pc, ps]), torch.cat([ps, pc])
    loss, parts = cf_loss(two_c, two_s, pc, ps, cosine_loss="infonce", copies=2, infonce_copies="mean")
    assert float(parts["infonce"]) == pytest.approx((good + bad) / 2, rel=1e-5)
    assert float(parts["infonce_acc"]) == pytest.approx(0.5)
    _, parts = cf_loss(
        two_c, two_s, pc, ps, cosine_loss="infonce", copies=2, infonce_copies="sum", copy_heads="per_copy"
    )
    assert float(parts["infonce"]) == pytest.approx(good + bad, rel=1e-5)
    assert float(parts["mse"]) == pytest.approx(0.0 + 2.0)  # copy 1: (0-1)^2 and (1-0)^2 per part


def test_head_rank_surrogate_keeps_other_heads_than_the_cross_entropy():
    # Random predictions (fixed seed) for which the two rankings of 7 heads disagree on the best 5.
    torch.manual_seed(0)
    for _ in range(50):
        pc, ps = torch.randn(6, 4, 7), torch.randn(6, 4, 7)
        tc, ts = torch.randn(6, 4), torch.randn(6, 4)
        ce, _ = per_head_infonce(pc, ps, tc, ts, 0.1)
        sur = per_head_infonce_surrogate(pc, ps, tc, ts, 0.1)
        by_ce, by_sur = torch.argsort(ce)[:5], torch.argsort(sur)[:5]
        if set(by_ce.tolist()) != set(by_sur.tolist()):
            break
    else:
        raise AssertionError("no draw separated the rankings")
    for rank, want in (("loss", by_ce), ("surrogate", by_sur)):
        loss, parts = cf_loss(pc, ps, tc, ts, cosine_loss="infonce", top_k=5, head_rank=rank)
        assert float(parts["infonce"]) == pytest.approx(float(ce[want].sum()), rel=1e-6)
    with pytest.raises(ValueError, match="head_rank"):
        cf_loss(pc, ps, tc, ts, cosine_loss="infonce", head_rank="entropy")


# ---------------------------------------------- against the authors' code (tests/helpers/authors.py)


def test_surrogate_is_ce_minus_entropy_with_the_ce_gradient():
    torch.manual_seed(0)
    pc, ps = torch.randn(5, 4, 3, requires_grad=True), torch.randn(5, 4, 3)
    tc, ts = torch.randn(5, 4), torch.randn(5, 4)
    ce, _ = per_head_infonce(pc, ps, tc, ts, 0.1)
    sur = per_head_infonce_surrogate(pc, ps, tc, ts, 0.1)
    logits = torch.stack(
        [
            F.normalize(torch.cat([pc[..., h], ps[..., h]], 1), dim=1)
            @ F.normalize(torch.cat([tc, ts], 1), dim=1).t()
            / 0.1
            for h in range(3)
        ]
    )
    entropy = -(torch.softmax(logits, -1) * torch.log_softmax(logits, -1)).sum(-1).mean(-1)
    torch.testing.assert_close(sur, (ce - entropy).detach(), rtol=0, atol=1e-5)
    stand_in = _stand_in_cl(torch.cat([pc, ps], 1).permute(2, 0, 1), torch.cat([tc, ts], 1), 0.1)
    torch.testing.assert_close(sur, stand_in.detach(), rtol=0, atol=1e-5)
    g_ce = torch.autograd.grad(ce.sum(), pc)[0]
    g_sur = torch.autograd.grad(stand_in.sum(), pc)[0]
    torch.testing.assert_close(g_ce, g_sur, rtol=0, atol=1e-5)  # same gradient, other value


def test_select_heads_ranks_by_the_given_values():
    v = torch.tensor([3.0, 1.0, 2.0, 5.0])
    total, idx = select_heads(v, 2, "min", rank_by=torch.tensor([0.0, 9.0, 1.0, 8.0]))
    assert float(total) == 5.0 and sorted(idx.tolist()) == [0, 2]


def test_paper_default_head_rank_is_unchanged():
    assert sar_mod.SARConfig().resolved().head_rank == "loss"
    assert sar_mod.SARConfig(variant="reference").resolved().head_rank == "surrogate"
    mixed = sar_mod.SARConfig(variant="paper", cosine_loss="infonce", num_heads=7, top_k=5).resolved()
    assert mixed.head_rank == "loss" and mixed.aux_copies == 1
    paper = cresp_mod.CRESPConfig().resolved()
    assert paper.head_rank == "surrogate" and paper.aux_copies == 1
    with pytest.raises(ValueError, match="head_rank"):
        sar_mod.SARConfig(head_rank="entropy")
    with pytest.raises(ValueError, match="head_rank"):
        cresp_mod.CRESPConfig(head_rank="entropy")
