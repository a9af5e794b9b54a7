"""Each objective against a small hand-written transcription of its authors' loss formula.

The transcriptions below restate, in this file's own code, what the authors' update functions
compute (read in DMU-XMU/SAR ``auxiliary/sar.py`` and ``common/utils.py``, MIRALab-USTC/RL-CRESP
``VRL/cresp.py`` and ``VRL/utils.py``, MishaLaskin/curl ``curl_sac.py``,
facebookresearch/deep_bisim4control ``agent/bisim_agent.py``), in their tensor layout: heads first,
frequencies before rows, (cos, sin) last, copies stacked augmentation-major. sarl's objective runs
on the same features, weights, actions, rewards and theta noise; the transcription reads the
predictions sarl's predictor made (captured on the way into the loss function), so the gradients
of both reach the same encoder features and parameters. The "Checked against the authors' code"
notes in docs/methods/*.md quote these tests. Where a transcription starts further up (the actor
projection the SAR authors' predictor reads, CRESP's own update), it computes that part from the
weights too.
"""

from __future__ import annotations

import copy
import math
from typing import NamedTuple

import pytest
import torch
import torch.nn.functional as F

import sarl.objectives.cresp as cresp_mod
import sarl.objectives.sar as sar_mod
from conftest import benchmark_module
from helpers.objectives import OBS, A, World, build, make_batch, make_world, tiny_buffer
from sarl.agent import SACAgent
from sarl.augment import random_shift
from sarl.config import AgentConfig
from sarl.nets import Actor
from sarl.objectives.base import UpdateContext, make_objective
from sarl.objectives.cf import cf_loss, per_head_infonce, per_head_infonce_surrogate, select_heads
from sarl.objectives.curl import curl_logits
from sarl.replay import Batch

B6 = 6  # states per batch: enough rows for the InfoNCE rankings to differ
SMALL = {"hidden_dim": 16, "num_theta": 8}
# Mean actions: no policy noise. The transcriptions rank the heads as the authors' code does by
# default (opt_mode min); the reference variant's max (their run.sh) is checked, with the rest of
# their update, in tests/objectives/test_sar_authors.py.
SAR_REF = {**SMALL, "variant": "reference", "action_mode": "mean", "head_select": "min"}
CRESP_CODE = {
    **SMALL,
    "num_heads": 7,
    "top_k": 5,
    "cosine_loss": "infonce",
    "target_scale": math.pi / 2,
    "aux_copies": 2,
}


# ------------------------------------------------------------------------- the transcriptions
class Authors(NamedTuple):
    loss: torch.Tensor  # what their update returns (the contrastive stand-in value)
    mse: torch.Tensor
    mse_heads: list[set[int]]  # per copy (one entry when ranked jointly)
    cl_heads: list[set[int]]
    loss_ce: torch.Tensor  # the same with the cross-entropy whose gradient the stand-in has


def _psi(p_cos: torch.Tensor, p_sin: torch.Tensor) -> torch.Tensor:
    """sarl's ``(N, S, H)`` cos / sin predictions in the authors' layout ``(H, S, N, 2)``."""
    return torch.stack([p_cos.transpose(0, 1), p_sin.transpose(0, 1)], dim=0).transpose(0, -1)


def _psi_target(t_cos: torch.Tensor, t_sin: torch.Tensor, copies: int) -> torch.Tensor:
    """``(B, S)`` targets -> ``(S, copies*B, 2)``: the same target for every copy (their
    ``traj_a.repeat(num_aug, 1, 1)``)."""
    return torch.stack([t_cos.t(), t_sin.t()], dim=-1).repeat(1, copies, 1)


def _stand_in_cl(z1: torch.Tensor, z2: torch.Tensor, temperature: float) -> torch.Tensor:
    """Their contrastive value: cosine-similarity logits, then sum_j logit_ij (softmax_ij - [i = j])
    averaged over rows i, the softmax and the one-hot held constant. ``z1 (H, N, D)``, ``z2 (N, D)``."""
    z1 = z1 / z1.norm(dim=-1, keepdim=True)
    z2 = z2 / z2.norm(dim=-1, keepdim=True)
    sim = z1 @ z2.transpose(-1, -2) / temperature
    with torch.no_grad():
        diff = torch.softmax(sim, dim=-1) - torch.eye(sim.shape[-1])
    return (sim * diff).sum(-1).mean(-1)


def _ce_cl(z1: torch.Tensor, z2: torch.Tensor, temperature: float) -> torch.Tensor:
    """The cross-entropy of the same logits as :func:`_stand_in_cl`, positives on the diagonal."""
    z1 = z1 / z1.norm(dim=-1, keepdim=True)
    z2 = z2 / z2.norm(dim=-1, keepdim=True)
    sim = z1 @ z2.transpose(-1, -2) / temperature
    return (sim.logsumexp(-1) - sim.diagonal(dim1=-2, dim2=-1)).mean(-1)


def _best(values: torch.Tensor, k: int) -> torch.Tensor:
    return values.detach().sort()[1][:k]


def sar_authors(
    p_cos,
    p_sin,
    t_cos,
    t_sin,
    *,
    copies: int,
    k: int,
    temperature: float,
    rows: str = "authors",
    rank: str = "stand_in",
) -> Authors:
    """DMU-XMU/SAR ``update_extr`` with ``opt_mode='min'``. ``rows="authors"``: their InfoNCE rows
    (the augmentation-major stack read as state-major, copy index 0); ``"per_copy"``: each copy's
    B rows, averaged over copies (sarl's ``infonce_rows="per_copy"``). ``rank="ce"`` ranks the
    InfoNCE heads by the true cross-entropy instead of their stand-in value (not their code; for
    comparison)."""
    b = t_cos.shape[0]
    psi, targ = _psi(p_cos, p_sin), _psi_target(t_cos, t_sin, copies)
    err = (psi - targ[None]).pow(2)  # (H, S, C*B, 2)
    keep = _best(err.mean([-1, -2, -3]), k)
    mse = err[keep].sum(0).sum(-1).mean() * copies
    cl_targ = targ.transpose(0, 1).reshape(copies * b, -1)  # (C*B, 2S), cos/sin interleaved
    cl = psi.transpose(1, 2).reshape(psi.shape[0], copies * b, -1)  # (H, C*B, 2S)
    if rows == "authors":
        z1, z2 = cl.view(cl.shape[0], b, copies, -1)[:, :, 0], cl_targ.view(b, copies, -1)[:, 0]
        cl_loss, cl_ce = _stand_in_cl(z1, z2, temperature), _ce_cl(z1, z2, temperature)
    else:
        blocks = [(cl[:, c * b : (c + 1) * b], cl_targ[c * b : (c + 1) * b]) for c in range(copies)]
        cl_loss = torch.stack([_stand_in_cl(z1, z2, temperature) for z1, z2 in blocks]).mean(0)
        cl_ce = torch.stack([_ce_cl(z1, z2, temperature) for z1, z2 in blocks]).mean(0)
    if rank == "stand_in":
        keep_cl = _best(cl_loss, k)
    else:
        pc, ps = p_cos.chunk(copies), p_sin.chunk(copies)
        ce = torch.stack(
            [per_head_infonce(pc[c], ps[c], t_cos, t_sin, temperature)[0] for c in range(copies)]
        ).mean(0)
        keep_cl = _best(ce, k)
    loss = mse + cl_loss[keep_cl].sum()
    return Authors(loss, mse, [set(keep.tolist())], [set(keep_cl.tolist())], mse + cl_ce[keep_cl].sum())


def cresp_authors(
    p_cos, p_sin, t_cos, t_sin, *, copies: int, k: int, temperature: float, std_weight: float = 0.01
) -> Authors:
    """MIRALab-USTC/RL-CRESP ``Agent.update_extr``: every copy ranks its own 5 best heads
    (``elite_rank``) for the MSE and for the contrastive value, and the copies' selected terms are
    added; plus ``std_weight`` (their 0.01) times the spread of the kept heads' squared errors over
    the frequencies (``psi_error.std(1).mean()`` per copy, the copies added)."""
    b = t_cos.shape[0]
    targ = _psi_target(t_cos, t_sin, 1)  # (S, B, 2)
    mse, cl_sum, ce_sum, std, mse_heads, cl_heads = 0.0, 0.0, 0.0, 0.0, [], []
    for c in range(copies):
        psi = _psi(p_cos[c * b : (c + 1) * b], p_sin[c * b : (c + 1) * b])  # (H, S, B, 2)
        err = (psi - targ[None]).pow(2)
        keep = _best(err.mean([1, 2, 3]), k)
        mse = mse + err[keep].sum(0).sum(-1).mean()
        std = std + err[keep].std(1).mean()
        z1 = psi.permute(0, 2, 1, 3).reshape(psi.shape[0], b, -1)
        z2 = targ.permute(1, 0, 2).reshape(b, -1)
        ce = _stand_in_cl(z1, z2, temperature)
        keep_cl = _best(ce, k)
        cl_sum = cl_sum + ce[keep_cl].sum()
        ce_sum = ce_sum + _ce_cl(z1, z2, temperature)[keep_cl].sum()
        mse_heads.append(set(keep.tolist()))
        cl_heads.append(set(keep_cl.tolist()))
    spread = std_weight * std
    return Authors(mse + spread + cl_sum, mse, mse_heads, cl_heads, mse + spread + ce_sum)


# ------------------------------------------------------------------------------------ helpers
def _ctx(w: World, batch, copies: int) -> UpdateContext:
    """A context whose copies are fixed (identity, then a horizontal flip): no augmentation noise,
    so the objective's only random draw is theta."""
    views = [batch.obs, torch.flip(batch.obs, dims=[-1])][:copies]
    feats = w.encoder(torch.cat(views))
    return UpdateContext(
        encoder=w.encoder,
        target_encoder=w.target_encoder,
        actor=w.actor,
        critic=w.critic,
        augment=lambda x: x,
        features=feats[: batch.obs.shape[0]],
        obs_aug=batch.obs,
        step=0,
        discount=0.99,
        features_all=feats,
    )


def _capture(monkeypatch, module, name: str) -> dict:
    """Record the tensors ``module.name`` (the loss function) is called with."""
    seen: dict = {}
    orig = getattr(module, name)

    def spy(*args, **kwargs):
        seen["args"] = args
        return orig(*args, **kwargs)

    monkeypatch.setattr(module, name, spy)
    return seen


def _infonce_heads(pc, ps, tc, ts, copies: int, **kw) -> list[set[int]]:
    """The heads whose InfoNCE term counts, read off the gradient that term adds to the predictions
    (gradient of the loss with InfoNCE minus the same loss without it), per copy."""
    pc, ps = pc.detach().requires_grad_(True), ps.detach().requires_grad_(True)
    with_nce, _ = cf_loss(pc, ps, tc.detach(), ts.detach(), cosine_loss="infonce", copies=copies, **kw)
    without, _ = cf_loss(pc, ps, tc.detach(), ts.detach(), cosine_loss="none", copies=copies, **kw)
    g = torch.autograd.grad(with_nce, pc)[0] - torch.autograd.grad(without, pc)[0]  # (C*B, S, H)
    return [set(torch.nonzero(gc.abs().amax((0, 1)) > 0).flatten().tolist()) for gc in g.chunk(copies)]


def _grads(loss: torch.Tensor, inputs: list[torch.Tensor]) -> list[torch.Tensor]:
    return list(torch.autograd.grad(loss, inputs, retain_graph=True, allow_unused=True))


def _max_diff(a: list[torch.Tensor], b: list[torch.Tensor]) -> float:
    """Largest entry of ``|a - b|`` over the tensors, relative to the largest ``|b|`` (at least 1):
    float32 sums of a few hundred terms round at about 1e-7 of their size."""
    pairs = [(x, y) for x, y in zip(a, b, strict=True) if x is not None]
    scale = max(1.0, *(float(y.abs().max()) for _, y in pairs))
    return max(float((x - y).abs().max()) for x, y in pairs) / scale


def _sar_case(monkeypatch, options: dict, copies: int, want_differ: bool):
    """The first world/theta seed (of 20) whose InfoNCE rankings (cross-entropy vs stand-in) pick
    different heads (``want_differ``) -> (objective, world, batch, ctx, seed, captured inputs)."""
    seen = _capture(monkeypatch, sar_mod, "sar_loss")
    for seed in range(20):
        w = make_world(seed)
        obj = build("sar", {**options, "aux_copies": copies}, w)
        batch = make_batch(b=B6, seed=seed)
        ctx = _ctx(w, batch, copies)
        torch.manual_seed(seed)
        loss, metrics = obj.loss(batch, ctx)
        pc, ps, tc, ts = seen["args"]
        pairs = list(zip(pc.chunk(copies), ps.chunk(copies), strict=True))
        ce = torch.stack([per_head_infonce(c, s, tc, ts)[0] for c, s in pairs]).mean(0)
        sur = torch.stack([per_head_infonce_surrogate(c, s, tc, ts) for c, s in pairs]).mean(0)
        differ = set(_best(ce, 5).tolist()) != set(_best(sur, 5).tolist())
        if differ == want_differ:
            return obj, w, batch, ctx, seed, (loss, metrics, pc, ps, tc, ts)
    raise AssertionError("no seed in 20 gave the wanted ranking case")


def _trained(obj, w: World) -> list[torch.Tensor]:
    return [p for p in [*obj.parameters(), *w.actor.trunk[0].parameters()] if p.requires_grad]


# ------------------------------------------------------------------------------ head ranking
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


def test_sar_reference_keeps_the_authors_infonce_heads_and_their_gradients(monkeypatch):
    obj, w, batch, ctx, seed, (loss, _, pc, ps, tc, ts) = _sar_case(monkeypatch, SAR_REF, 1, want_differ=True)
    assert obj.options.head_rank == "surrogate"
    authors = sar_authors(pc, ps, tc, ts, copies=1, k=5, temperature=0.1)
    by_ce = sar_authors(pc, ps, tc, ts, copies=1, k=5, temperature=0.1, rank="ce")
    assert authors.cl_heads != by_ce.cl_heads  # the batch separates the two rankings
    # Which heads each setting keeps (read off the InfoNCE gradient, not from a returned index).
    assert _infonce_heads(pc, ps, tc, ts, 1, top_k=5, head_rank="surrogate") == authors.cl_heads
    assert _infonce_heads(pc, ps, tc, ts, 1, top_k=5, head_rank="loss") == by_ce.cl_heads
    # Gradients on the encoder features and on everything the aux optimizer steps.
    inputs = [ctx.features, *_trained(obj, w)]
    got = _grads(loss, inputs)
    assert _max_diff(got, _grads(authors.loss, inputs)) < 1e-6
    # sarl's loss value: their MSE plus the cross-entropy their stand-in is the gradient of.
    assert abs(loss.item() - authors.loss_ce.item()) < 1e-5
    # The paper variant's ranking on the same batch keeps other heads: other encoder gradients.
    ce_obj = build("sar", {**SAR_REF, "aux_copies": 1, "head_rank": "loss"}, w)
    ce_obj.load_state_dict(obj.state_dict())
    torch.manual_seed(seed)
    ce_loss, _ = ce_obj.loss(batch, ctx)
    ce_inputs = [ctx.features, *_trained(ce_obj, w)]
    assert _max_diff(_grads(ce_loss, ce_inputs), _grads(by_ce.loss, inputs)) < 1e-6
    assert float((_grads(ce_loss, [ctx.features])[0] - got[0]).abs().max()) > 1e-4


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


# ------------------------------------------------------------------------------ two copies
def test_sar_reference_two_copies_is_the_authors_update(monkeypatch):
    obj, w, batch, ctx, seed, (loss, metrics, pc, ps, tc, ts) = _sar_case(
        monkeypatch, SAR_REF, 2, want_differ=True
    )
    assert obj.options.aux_copies == 2 and obj.options.infonce_rows == "authors" and pc.shape[0] == 2 * B6
    authors = sar_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1)
    # The MSE term: their sum over both copies (num_aug times the mean over 2B rows), heads ranked once.
    assert float(metrics["mse"]) == pytest.approx(float(authors.mse.detach()), rel=1e-6)
    one = sar_authors(pc[:B6], ps[:B6], tc, ts, copies=1, k=5, temperature=0.1)
    assert 1.5 < float(authors.mse.detach()) / float(one.mse.detach()) < 2.5  # about twice one copy's
    # Their InfoNCE rows: the kept heads, the loss value and the gradients.
    kw = {"top_k": 5, "head_rank": "surrogate", "infonce_rows": "authors"}
    assert _infonce_heads(pc, ps, tc, ts, 2, **kw)[:1] == authors.cl_heads
    assert abs(loss.item() - authors.loss_ce.item()) < 1e-5
    inputs = [ctx.features_all, *_trained(obj, w)]
    got = _grads(loss, inputs)
    assert _max_diff(got, _grads(authors.loss, inputs)) < 1e-6
    # Both copies reach the encoder: the second copy's rows get gradient too.
    assert float(got[0][B6:].abs().sum()) > 0


def test_sar_per_copy_infonce_rows_option(monkeypatch):
    obj, w, batch, ctx, seed, (loss, metrics, pc, ps, tc, ts) = _sar_case(
        monkeypatch, {**SAR_REF, "infonce_rows": "per_copy"}, 2, want_differ=True
    )
    assert obj.options.infonce_rows == "per_copy"
    per_copy = sar_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1, rows="per_copy")
    authors = sar_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1)
    inputs = [ctx.features_all, *_trained(obj, w)]
    got = _grads(loss, inputs)
    assert abs(loss.item() - per_copy.loss_ce.item()) < 1e-5
    assert _max_diff(got, _grads(per_copy.loss, inputs)) < 1e-6
    # The two row sets give other feature gradients on this batch.
    assert float((got[0] - _grads(authors.loss, inputs)[0]).abs().max()) > 1e-4
    # With one copy both settings are the same rows.
    assert sar_mod.SARConfig(variant="paper").resolved().infonce_rows == "per_copy"
    with pytest.raises(ValueError, match=r"infonce_rows='mixed' is not valid; valid: \['per_copy'"):
        sar_mod.SARConfig(infonce_rows="mixed")


def _their_actor_state(w: World, views: list[torch.Tensor]) -> torch.Tensor:
    """DMU-XMU/SAR ``actor.forward_trunk(extr(aug_o))`` from the weights: the encoder's four
    convolutions (ReLU, the first on obs / 255), flattened, then the actor's Linear, LayerNorm,
    tanh. ``views`` stacked augmentation-major."""
    x = torch.cat(views).float() / 255.0
    for conv in w.encoder.convs[0::2]:
        x = torch.relu(F.conv2d(x, conv.weight, conv.bias, conv.stride))
    fc, ln = w.actor.head.fc, w.actor.head.ln
    return torch.tanh(
        F.layer_norm(F.linear(x.flatten(1), fc.weight, fc.bias), (fc.out_features,), ln.weight, ln.bias)
    )


@pytest.mark.parametrize("copies", [1, 2])
def test_sar_reference_predictor_reads_the_actors_projection_as_the_authors(monkeypatch, copies):
    w = make_world(3)
    torch.manual_seed(7)
    w.actor = Actor(w.actor.trunk[0].in_features, A, hidden_dim=16, repr_dim=w.encoder.repr_dim)
    obj = build("sar", {**SAR_REF, "aux_copies": copies}, w)
    assert obj.options.aux_trains_actor_trunk and obj.options.aux_actor_layer == "projection"
    batch = make_batch(b=B6, seed=3)
    views = [batch.obs, torch.flip(batch.obs, dims=[-1])][:copies]
    maps = w.encoder.conv_maps(torch.cat(views))
    feats = w.encoder.head(maps)
    ctx = UpdateContext(
        encoder=w.encoder,
        target_encoder=w.target_encoder,
        actor=w.actor,
        critic=w.critic,
        augment=lambda x: x,
        features=feats[:B6],
        obs_aug=batch.obs,
        step=0,
        discount=0.99,
        policy_input=w.encoder.conv_maps,
        features_all=feats,
        maps_all=maps,
    )
    seen_loss = _capture(monkeypatch, sar_mod, "sar_loss")
    seen_pred: dict = {}
    forward = obj.predictor.forward
    monkeypatch.setattr(obj.predictor, "forward", lambda *a: seen_pred.setdefault("args", a) and forward(*a))
    torch.manual_seed(1)
    loss, _ = obj.loss(batch, ctx)
    state_in, theta_in = seen_pred["args"]
    _, _, tc, ts = seen_loss["args"]
    theirs = _their_actor_state(w, views)  # (C*B, feature_dim)
    assert theirs.shape[1] == w.actor.head.fc.out_features
    assert float((state_in[:, : theirs.shape[1]] - theirs).detach().abs().max()) < 1e-5  # (fp32 conv orders)
    # Their loss on their actor state: the same predictor, reward embedding, theta and targets.
    pc, ps = forward(torch.cat([theirs, state_in[:, theirs.shape[1] :]], -1), theta_in)
    authors = sar_authors(pc, ps, tc, ts, copies=copies, k=5, temperature=0.1)
    trained = [*w.encoder.convs.parameters(), *w.actor.head.parameters(), *obj.predictor.parameters()]
    got = _grads(loss, trained)
    # 1e-5, not 1e-6: the two conv stacks round differently (sarl folds 1/255 into the first
    # weight, theirs divides the observation), and the conv weights' gradients sum many terms.
    assert _max_diff(got, _grads(authors.loss, trained)) < 1e-5
    assert abs(loss.item() - authors.loss_ce.item()) < 1e-5
    # Their aux step trains the convolutions and the actor's projection, not the critic's.
    untouched = [*w.encoder.fc.parameters(), *w.encoder.ln.parameters(), *w.actor.trunk.parameters()]
    assert all(g is None for g in _grads(loss, untouched))


def test_second_copy_comes_from_the_agents_pass_or_is_encoded_once(monkeypatch):
    w = make_world()
    obj = build("sar", {**SMALL, "variant": "reference"}, w)
    batch = make_batch()
    calls: list[int] = []
    hook = w.encoder.register_forward_hook(lambda m, i, o: calls.append(o.shape[0]))
    ctx = _ctx(w, batch, 2)
    calls.clear()
    obj.loss(batch, ctx)
    with_all = list(calls)
    ctx.features_all = None
    calls.clear()
    obj.loss(batch, ctx)
    hook.remove()
    t = batch.seq_obs.shape[1]
    # Action recomputation encodes the B*T window slots either way; only the fallback adds one pass.
    assert with_all == [batch.obs.shape[0] * t]
    assert sorted(calls) == sorted([batch.obs.shape[0], batch.obs.shape[0] * t])


def test_agent_hands_its_augmented_copies_to_the_objective():
    cfg = AgentConfig(hidden_dim=16, num_filters=4, feature_dim=8, batch_size=6)
    naive = benchmark_module("naive")  # and so does benchmarks/naive.py's baseline agent
    # one backward: the critic's own pass; the authors' order (two batches): the aux step's pass
    orders = [({"update_order": "one_backward", "aux_policy_step": "skip"}, 6), ({}, 12)]
    cases = [
        (m, c, o, n)
        for m, c in ((make_objective, SACAgent), (naive.make_naive_objective, naive.NaiveSACAgent))
        for o, n in orders
    ]
    for make, agent_cls, order, rows in cases:
        torch.manual_seed(0)
        obj = make("sar", {**SMALL, "variant": "reference", **order}, OBS, 2, cfg.feature_dim)
        agent = agent_cls(OBS, 2, cfg, obj)
        seen = {}
        orig = obj.loss

        def spy(batch, ctx, orig=orig, seen=seen):
            seen["ctx"] = ctx
            return orig(batch, ctx)

        obj.loss = spy
        metrics = agent.update(tiny_buffer().sample_sequences(rows, 5))
        ctx = seen["ctx"]
        assert ctx.features_all.shape == (cfg.aug_m * 6, cfg.feature_dim)
        torch.testing.assert_close(ctx.features_all[:6], ctx.features)
        assert math.isfinite(float(metrics["aux/sar/mse"]))


# ------------------------------------------------------------------ other methods, other forms
def test_sar_paper_form_is_eqs_11_12(monkeypatch):
    seen = _capture(monkeypatch, sar_mod, "sar_loss")
    w = make_world()
    obj = build("sar", SMALL, w)
    batch = make_batch(b=B6)
    ctx = _ctx(w, batch, 1)
    loss, _ = obj.loss(batch, ctx)
    pc, ps, tc, ts = (x[..., 0] if x.ndim == 3 else x for x in seen["args"])
    mse = ((pc - tc) ** 2).mean() + ((ps - ts) ** 2).mean()  # eq 11
    cs = 1 - (pc * tc).sum(1).div(pc.norm(dim=1) * tc.norm(dim=1)).mean()  # eq 12
    assert abs(loss.item() - (mse + cs).item()) < 1e-6
    inputs = [ctx.features, *_trained(obj, w)]
    assert _max_diff(_grads(loss, inputs), _grads(mse + cs, inputs)) < 1e-6


def test_sar_targets_are_the_authors_calc_psi(monkeypatch):
    seen = _capture(monkeypatch, sar_mod, "sar_loss")
    w = make_world(1)
    obj = build("sar", {**SAR_REF, "aux_copies": 1}, w)
    batch = make_batch(b=B6)
    torch.manual_seed(4)
    obj.loss(batch, _ctx(w, batch, 1))
    _, _, t_cos, t_sin = seen["args"]
    # By hand: the policy's mean actions on every window slot, their learned projection, theta drawn
    # first (mu + N(0, 1) noise), then pi/2 (cos, sin) of the (S, B) inner products.
    with torch.no_grad():
        b, t = batch.seq_obs.shape[:2]
        mu, _ = w.actor(w.encoder(batch.seq_obs.flatten(0, 1)))
        a_seq = torch.tanh(mu).view(b, t, -1)
        torch.manual_seed(4)
        omega = obj.theta_mu + torch.randn(8, obj.theta_dim)
        inner = omega @ obj.action_proj(a_seq.view(b, -1)).t()
    assert float((t_cos.detach().t() - math.pi / 2 * torch.cos(inner)).abs().max()) < 1e-6
    assert float((t_sin.detach().t() - math.pi / 2 * torch.sin(inner)).abs().max()) < 1e-6


def test_curl_logits_and_loss_match_its_authors():
    w = make_world()
    obj = build("curl", {}, w)
    batch = make_batch(b=B6)
    flip = lambda x: torch.flip(x, dims=[-1])  # noqa: E731 - a fixed augmentation
    ctx = UpdateContext(
        encoder=w.encoder,
        target_encoder=w.target_encoder,
        actor=w.actor,
        critic=w.critic,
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


def test_select_heads_ranks_by_the_given_values():
    v = torch.tensor([3.0, 1.0, 2.0, 5.0])
    total, idx = select_heads(v, 2, "min", rank_by=torch.tensor([0.0, 9.0, 1.0, 8.0]))
    assert float(total) == 5.0 and sorted(idx.tolist()) == [0, 2]


# ------------------------------------------------------------------------------ CRESP's own update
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
