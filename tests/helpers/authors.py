"""Each objective against a small hand-written transcription of its authors' loss formula.

The transcriptions below restate, in this file's own code, what the authors' update functions
compute (read in DMU-XMU/SAR ``auxiliary/sar.py`` and ``common/utils.py``, MIRALab-USTC/RL-CRESP
``VRL/cresp.py`` and ``VRL/utils.py``, MishaLaskin/curl ``curl_sac.py``,
facebookresearch/deep_bisim4control ``agent/bisim_agent.py``), in their tensor layout: heads first,
frequencies before rows, (cos, sin) last, copies stacked augmentation-major. sarl's objective runs
on the same features, weights, actions, rewards and theta noise; the transcription reads the
predictions sarl's predictor made (captured on the way into the loss function), so the gradients
of both reach the same encoder features and parameters. The tests that compare against them sit with
each method (tests/objectives/test_<method>.py); the "Checked against the authors' code" notes in
docs/methods/*.md quote them. Where a transcription starts further up (the actor
projection the SAR authors' predictor reads, CRESP's own update), it computes that part from the
weights too.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

import sarl.objectives.sar as sar_mod
from helpers.objectives import World, build, make_batch, make_world
from sarl.objectives.base import UpdateContext
from sarl.objectives.cf import cf_loss, per_head_infonce, per_head_infonce_surrogate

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
