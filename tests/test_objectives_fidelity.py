"""Each objective against a small hand-written transcription of its authors' loss formula.

The transcriptions below restate, in this file's own code, what the authors' update functions
compute (read in DMU-XMU/SAR ``auxiliary/sar.py`` and ``common/utils.py``, MIRALab-USTC/RL-CRESP
``VRL/cresp.py`` and ``VRL/utils.py``, MishaLaskin/curl ``curl_sac.py``,
facebookresearch/deep_bisim4control ``agent/bisim_agent.py``), in their tensor layout: heads first,
frequencies before rows, (cos, sin) last, copies stacked augmentation-major. sarl's objective runs
on the same features, weights, actions, rewards and theta noise; the transcription reads the
predictions sarl's predictor made (captured on the way into the loss function), so the gradients
of both reach the same encoder features and parameters. The "Checked against the authors' code"
notes in docs/methods/*.md quote these tests.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import pytest
import torch
import torch.nn.functional as F

import sarl.objectives.cresp as cresp_mod
import sarl.objectives.sar as sar_mod
from conftest import OBS, World, benchmark_module, build, make_batch, make_world, tiny_buffer
from sarl.agent import SACAgent
from sarl.config import AgentConfig
from sarl.objectives.base import UpdateContext, make_objective
from sarl.objectives.cf import cf_loss, per_head_infonce, per_head_infonce_surrogate, select_heads
from sarl.objectives.curl import curl_logits

B6 = 6  # states per batch: enough rows for the InfoNCE rankings to differ
SMALL = {"hidden_dim": 16, "num_theta": 8}
SAR_REF = {**SMALL, "variant": "reference", "action_mode": "mean"}  # mean actions: no policy noise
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
    loss: torch.Tensor
    mse: torch.Tensor
    mse_heads: list[set[int]]  # per copy (one entry when ranked jointly)
    cl_heads: list[set[int]]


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
    B rows, averaged over copies (sarl's documented choice). ``rank="ce"`` ranks the InfoNCE heads
    by the true cross-entropy instead of their stand-in value (not their code; for comparison)."""
    b = t_cos.shape[0]
    psi, targ = _psi(p_cos, p_sin), _psi_target(t_cos, t_sin, copies)
    err = (psi - targ[None]).pow(2)  # (H, S, C*B, 2)
    keep = _best(err.mean([-1, -2, -3]), k)
    mse = err[keep].sum(0).sum(-1).mean() * copies
    cl_targ = targ.transpose(0, 1).reshape(copies * b, -1)  # (C*B, 2S), cos/sin interleaved
    cl = psi.transpose(1, 2).reshape(psi.shape[0], copies * b, -1)  # (H, C*B, 2S)
    if rows == "authors":
        cl_loss = _stand_in_cl(
            cl.view(cl.shape[0], b, copies, -1)[:, :, 0], cl_targ.view(b, copies, -1)[:, 0], temperature
        )
    else:
        cl_loss = torch.stack(
            [
                _stand_in_cl(cl[:, c * b : (c + 1) * b], cl_targ[c * b : (c + 1) * b], temperature)
                for c in range(copies)
            ]
        ).mean(0)
    if rank == "stand_in":
        keep_cl = _best(cl_loss, k)
    else:
        pc, ps = p_cos.chunk(copies), p_sin.chunk(copies)
        ce = torch.stack(
            [per_head_infonce(pc[c], ps[c], t_cos, t_sin, temperature)[0] for c in range(copies)]
        ).mean(0)
        keep_cl = _best(ce, k)
    loss = mse + cl_loss[keep_cl].sum()
    return Authors(loss, mse, [set(keep.tolist())], [set(keep_cl.tolist())])


def cresp_authors(p_cos, p_sin, t_cos, t_sin, *, copies: int, k: int, temperature: float) -> Authors:
    """MIRALab-USTC/RL-CRESP ``Agent.update_extr`` without its ``0.01 * std`` term: every copy ranks
    its own 5 best heads (``elite_rank``) for the MSE and for the contrastive value, and the
    copies' selected terms are added."""
    b = t_cos.shape[0]
    targ = _psi_target(t_cos, t_sin, 1)  # (S, B, 2)
    mse, cl_sum, mse_heads, cl_heads = 0.0, 0.0, [], []
    for c in range(copies):
        psi = _psi(p_cos[c * b : (c + 1) * b], p_sin[c * b : (c + 1) * b])  # (H, S, B, 2)
        err = (psi - targ[None]).pow(2)
        keep = _best(err.mean([1, 2, 3]), k)
        mse = mse + err[keep].sum(0).sum(-1).mean()
        ce = _stand_in_cl(
            psi.permute(0, 2, 1, 3).reshape(psi.shape[0], b, -1),
            targ.permute(1, 0, 2).reshape(b, -1),
            temperature,
        )
        keep_cl = _best(ce, k)
        cl_sum = cl_sum + ce[keep_cl].sum()
        mse_heads.append(set(keep.tolist()))
        cl_heads.append(set(keep_cl.tolist()))
    return Authors(mse + cl_sum, mse, mse_heads, cl_heads)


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
    assert cresp_mod.CRESPConfig().head_rank == "surrogate" and cresp_mod.CRESPConfig().aux_copies == 1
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
    inputs = [ctx.features_all, *obj.predictor.parameters()]
    got = _grads(loss, inputs)
    assert _max_diff(got, _grads(authors.loss, inputs)) < 1e-6
    ce_obj = build("cresp", {**CRESP_CODE, "head_rank": "loss"}, w)
    ce_obj.load_state_dict(obj.state_dict())
    torch.manual_seed(seed)
    ce_loss, _ = ce_obj.loss(batch, ctx)
    assert float((_grads(ce_loss, [ctx.features_all])[0] - got[0]).abs().max()) > 1e-4


# ------------------------------------------------------------------------------ two copies
def test_sar_reference_two_copies_mse_is_the_authors_and_gradients_match(monkeypatch):
    obj, w, batch, ctx, seed, (loss, metrics, pc, ps, tc, ts) = _sar_case(
        monkeypatch, SAR_REF, 2, want_differ=True
    )
    assert obj.options.aux_copies == 2 and pc.shape[0] == 2 * B6
    authors = sar_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1)
    # The MSE term: their sum over both copies (num_aug times the mean over 2B rows), heads ranked once.
    assert float(metrics["mse"]) == pytest.approx(float(authors.mse.detach()), rel=1e-6)
    one = sar_authors(pc[:B6], ps[:B6], tc, ts, copies=1, k=5, temperature=0.1)
    assert 1.5 < float(authors.mse.detach()) / float(one.mse.detach()) < 2.5  # about twice one copy's
    # Gradients: equal with the InfoNCE rows taken per copy (sarl's choice, docs/methods/sar.md).
    per_copy = sar_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1, rows="per_copy")
    inputs = [ctx.features_all, *_trained(obj, w)]
    got = _grads(loss, inputs)
    assert _max_diff(got, _grads(per_copy.loss, inputs)) < 1e-6
    # Both copies reach the encoder: the second copy's rows get gradient too.
    assert float(got[0][B6:].abs().sum()) > 0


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
    for make, agent_cls in ((make_objective, SACAgent), (naive.make_naive_objective, naive.NaiveSACAgent)):
        torch.manual_seed(0)
        obj = make("sar", {**SMALL, "variant": "reference"}, OBS, 2, cfg.feature_dim)
        agent = agent_cls(OBS, 2, cfg, obj)
        seen = {}
        orig = obj.loss

        def spy(batch, ctx, orig=orig, seen=seen):
            seen["ctx"] = ctx
            return orig(batch, ctx)

        obj.loss = spy
        metrics = agent.update(tiny_buffer().sample_sequences(6, 5))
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
