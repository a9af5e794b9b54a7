"""Characteristic-function (CF) pieces shared by SAR and CRESP.

Both methods regress a predictor ``G`` onto samples of a characteristic function
``E[exp(i <theta, x>)]`` at ``S`` random frequencies ``theta`` (SAR: ``x`` = the current policy's
action sequence, paper eqs 6-7; CRESP: ``x`` = the discounted reward sequence). What they share
lives here, as pure tensor functions plus one module:

* :func:`discounted`, :func:`sample_theta`, :func:`cf_target`: the target ``Y = (cos, sin)(<theta, x>)``.
* :class:`~sarl.config.methods.cf.CFOptions` (a settings module, without torch): the options of
  the predictor and its loss that both methods declare alike (each method's ``Config`` extends it).
* :class:`CFPredictor`: the MLP ``G`` over ``[state_part, theta_part]`` with its first Linear split
  into a per-state and a per-theta part (exact maths, ~S times fewer first-layer FLOPs).
* :func:`cf_loss` and its per-head pieces: MSE on the cos and sin parts (paper eq 11), the cosine
  term (paper eq 12) or the authors' InfoNCE over the batch, the "best k of H heads" selection
  of the authors' code (ranked, for InfoNCE, by the loss itself or by the authors' stand-in value,
  :func:`per_head_infonce_surrogate`), and the loss over ``C`` augmented copies of each state.

Shapes: ``B`` states, ``S`` frequencies, ``H`` predictor heads, ``D`` frequency dimension, ``C``
augmented copies of each state (rows copy-major: row ``c * B + b`` is copy ``c`` of state ``b``).
"""

from __future__ import annotations

from contextlib import AbstractContextManager

import torch
import torch.nn.functional as F
from torch import nn

from sarl.config.methods.cf import (
    Activation,
    CopyHeads,
    CopyReduce,
    CosineLoss,
    HeadRank,
    HeadSelect,
    InfoNCERows,
)
from sarl.nets import weight_init

_ACTIVATIONS: dict[str, type[nn.Module]] = {"swish": nn.SiLU, "relu": nn.ReLU}


def fp32(x: torch.Tensor) -> AbstractContextManager:
    """A context that turns autocast off on ``x``'s device (CF targets are computed in fp32:
    ``cos`` of inner products of a few radians is too coarse in bf16)."""
    return torch.autocast(device_type=x.device.type, enabled=False)


# ------------------------------------------------------------------------------------------ target
def discounted(seq: torch.Tensor, discount: float) -> torch.Tensor:
    """``seq * discount ** k`` along the last axis.

    Args:
        seq: ``(B, T)`` float, e.g. rewards ``r_t .. r_{t+T-1}``.
        discount: factor per step.

    Returns:
        ``(B, T)`` float: ``out[b, k] = discount**k * seq[b, k]``.
    """
    t = seq.shape[-1]
    powers = discount ** torch.arange(t, device=seq.device, dtype=seq.dtype)
    return seq * powers


def sample_theta(
    num: int, mu: torch.Tensor, std: float = 1.0, generator: torch.Generator | None = None
) -> torch.Tensor:
    """``num`` frequency vectors ``theta ~ N(mu, std^2 I)`` (reparametrised: gradients reach ``mu``).

    Args:
        num: S, how many vectors.
        mu: ``(D,)`` float mean (a learned parameter in SAR's ``reference`` variant, else zeros).
        std: standard deviation (1 in the paper and in the authors' ``min_mu`` mode).
        generator: optional torch generator for the noise.

    Returns:
        ``(S, D)`` float.
    """
    noise = torch.randn(num, mu.shape[0], device=mu.device, dtype=mu.dtype, generator=generator)
    return mu + std * noise


def cf_target(theta: torch.Tensor, x: torch.Tensor, scale: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Samples of the CF target: ``scale * cos(<theta_s, x_b>)`` and ``scale * sin(<theta_s, x_b>)``
    (paper eqs 6-7, one sample of ``exp(i <theta, a^s>)`` per state and frequency).

    Args:
        theta: ``(S, D)`` float frequencies.
        x: ``(B, D)`` float, the flattened sequence (SAR: actions, CRESP: discounted rewards).
        scale: multiplies both parts (1 in the paper; pi/2 in the authors' code).

    Returns:
        ``(cos, sin)``, each ``(B, S)`` float.
    """
    inner = x @ theta.t()  # (B, S): <theta_s, x_b>
    return scale * torch.cos(inner), scale * torch.sin(inner)


# --------------------------------------------------------------------------------------- predictor
class CFPredictor(nn.Module):
    """The CF predictor ``G``: MLP over ``[state_part, theta_part]`` -> ``(cos, sin)`` per head.

    Mathematically ``G(s, theta) = rest(W [s; theta] + b)`` with one first Linear ``W`` over the
    concatenation, evaluated for all ``B x S`` (state, frequency) pairs. The first Linear is split
    as ``W [s; theta] + b = (W_s s + b) + W_t theta``: the per-state part runs on ``B`` rows, the
    per-theta part on ``S`` rows, and a broadcast add gives the ``(B, S, hidden)`` pre-activation.
    Same numbers as the concat MLP (:meth:`concat_linear` then ``rest`` on every pair), without
    the ``B x S`` first layer. ``W`` is initialised as one orthogonal matrix and then split, so the
    initial distribution equals the concat MLP's.

    Args:
        state_dim: size of the per-state input (e.g. ``feature_dim + T`` for SAR).
        theta_dim: size of the per-frequency input.
        hidden_dim: width of the hidden layers (1024 in the authors' code).
        depth: number of hidden layers (2 in the authors' code: in -> 1024 -> 1024 -> out).
        num_heads: H, independent ``(cos, sin)`` output pairs sharing the hidden layers.
        activation: ``swish`` (authors' code) or ``relu``.

    ``forward(state_in, theta_in)``: ``(B, state_dim)``, ``(S, theta_dim)`` float ->
    ``(cos, sin)`` each ``(B, S, H)`` float. Output layout as in the authors' code: the last
    Linear's first H outputs are the cos parts, the next H the sin parts.
    """

    def __init__(
        self,
        state_dim: int,
        theta_dim: int,
        hidden_dim: int = 1024,
        depth: int = 2,
        num_heads: int = 1,
        activation: Activation = "swish",
    ):
        super().__init__()
        if depth < 1:
            raise ValueError(f"predictor depth must be >= 1 hidden layer, got {depth}")
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
        self.state_dim, self.theta_dim = state_dim, theta_dim
        self.num_heads = num_heads
        act = _ACTIVATIONS[activation]
        self.state_fc = nn.Linear(state_dim, hidden_dim)  # W_s and the first bias b
        self.theta_fc = nn.Linear(theta_dim, hidden_dim, bias=False)  # W_t
        layers: list[nn.Module] = [act()]
        for _ in range(depth - 1):
            layers += [nn.Linear(hidden_dim, hidden_dim), act()]
        layers.append(nn.Linear(hidden_dim, 2 * num_heads))
        self.rest = nn.Sequential(*layers)
        self.apply(weight_init)
        # Initialise W = [W_s W_t] as ONE orthogonal matrix, as a concat Linear would be.
        full = nn.Linear(state_dim + theta_dim, hidden_dim)
        weight_init(full)
        with torch.no_grad():
            self.state_fc.weight.copy_(full.weight[:, :state_dim])
            self.theta_fc.weight.copy_(full.weight[:, state_dim:])

    def forward(self, state_in: torch.Tensor, theta_in: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        hs = self.state_fc(state_in)  # (B, hidden), once per state
        ht = self.theta_fc(theta_in)  # (S, hidden), once per frequency
        out = self.rest(hs[:, None, :] + ht[None, :, :])  # (B, S, 2H)
        return out[..., : self.num_heads], out[..., self.num_heads :]

    def concat_weight(self) -> torch.Tensor:
        """``W = [W_s W_t]``, ``(hidden, state_dim + theta_dim)``, built from the parameters
        (differentiable: gradients reach ``W_s`` and ``W_t``)."""
        return torch.cat([self.state_fc.weight, self.theta_fc.weight], dim=1)

    def concat_linear(self) -> nn.Linear:
        """The equivalent unsplit first Linear over ``[state; theta]`` (a copy, for tests/export;
        :meth:`concat_weight` is the differentiable weight)."""
        lin = nn.Linear(self.state_dim + self.theta_dim, self.state_fc.out_features)
        lin = lin.to(self.state_fc.weight.device, self.state_fc.weight.dtype)
        with torch.no_grad():
            lin.weight.copy_(self.concat_weight())
            lin.bias.copy_(self.state_fc.bias)
        return lin


# ------------------------------------------------------------------------------------------ losses
def _heads(pred: torch.Tensor) -> torch.Tensor:
    return pred[..., None] if pred.ndim == 2 else pred


def per_head_mse(
    pred_cos: torch.Tensor, pred_sin: torch.Tensor, target_cos: torch.Tensor, target_sin: torch.Tensor
) -> torch.Tensor:
    """``MSE(G_cos, Y_cos) + MSE(G_sin, Y_sin)`` per head, means over states and frequencies
    (paper eq 11).

    Args:
        pred_cos, pred_sin: ``(B, S, H)`` (or ``(B, S)`` for one head) float.
        target_cos, target_sin: ``(B, S)`` float.

    Returns:
        ``(H,)`` float.
    """
    pc, ps = _heads(pred_cos), _heads(pred_sin)
    mse_cos = (pc - target_cos[..., None]).pow(2).mean(dim=(0, 1))
    mse_sin = (ps - target_sin[..., None]).pow(2).mean(dim=(0, 1))
    return mse_cos + mse_sin


def per_head_cosine(pred_cos: torch.Tensor, target_cos: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Paper eq 12 per head: ``1 - mean_b cos_sim(G_cos[b, :], Y_cos[b, :])``, the cosine taken
    over the S frequencies of each state.

    Args:
        pred_cos: ``(B, S, H)`` (or ``(B, S)``) float.
        target_cos: ``(B, S)`` float.
        eps: floor of each vector norm.

    Returns:
        ``(H,)`` float.
    """
    pc = _heads(pred_cos)
    sim = F.cosine_similarity(pc, target_cos[..., None].expand_as(pc), dim=1, eps=eps)  # (B, H)
    return 1.0 - sim.mean(0)


def _infonce_logits(
    pred_cos: torch.Tensor,
    pred_sin: torch.Tensor,
    target_cos: torch.Tensor,
    target_sin: torch.Tensor,
    temperature: float,
) -> torch.Tensor:
    """``(H, B, B)`` logits ``cos_sim(G_b, Y_b') / temperature`` on the ``[cos; sin]`` vectors."""
    pc, ps = _heads(pred_cos), _heads(pred_sin)
    pred = F.normalize(torch.cat([pc, ps], dim=1), dim=1, eps=1e-8).permute(2, 0, 1)  # (H, B, 2S)
    targ = F.normalize(torch.cat([target_cos, target_sin], dim=1), dim=1, eps=1e-8)  # (B, 2S)
    return pred @ targ.t() / temperature


def _infonce_terms(logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(H, B, B)`` logits -> per head ``(cross-entropy, accuracy, surrogate)``, each ``(H,)``;
    the last two detached."""
    h, b, _ = logits.shape
    labels = torch.arange(b, device=logits.device)
    ce = F.cross_entropy(logits.reshape(h * b, b), labels.repeat(h), reduction="none").view(h, b)
    acc = (logits.argmax(-1) == labels).float().mean(1)
    with torch.no_grad():
        # The authors' value: sum_b' logit_bb' * (softmax_bb' - [b' = b]), mean over rows b. It equals
        # cross-entropy minus the softmax entropy of the row and has the cross-entropy's gradient.
        sur = (logits * (torch.softmax(logits, -1) - torch.eye(b, device=logits.device))).sum(-1).mean(1)
    return ce.mean(1), acc.detach(), sur


def per_head_infonce(
    pred_cos: torch.Tensor,
    pred_sin: torch.Tensor,
    target_cos: torch.Tensor,
    target_sin: torch.Tensor,
    temperature: float = 0.1,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The authors' "CL" term per head: InfoNCE over the batch on CF vectors.

    Each state's prediction and target are flattened to ``2S``-vectors ``[cos; sin]``; logits are
    ``cos_sim(G_b, Y_b') / temperature`` (``(B, B)``), the positive of row ``b`` is ``b``
    (cross-entropy with labels ``arange(B)``).

    Args:
        pred_cos, pred_sin: ``(B, S, H)`` (or ``(B, S)``) float.
        target_cos, target_sin: ``(B, S)`` float.
        temperature: softmax temperature (0.1 in the authors' code).

    Returns:
        ``(loss, accuracy)``, each ``(H,)`` float; accuracy = share of rows whose argmax is the
        positive.
    """
    ce, acc, _ = _infonce_terms(_infonce_logits(pred_cos, pred_sin, target_cos, target_sin, temperature))
    return ce, acc


def per_head_infonce_surrogate(
    pred_cos: torch.Tensor,
    pred_sin: torch.Tensor,
    target_cos: torch.Tensor,
    target_sin: torch.Tensor,
    temperature: float = 0.1,
) -> torch.Tensor:
    """The value the authors' InfoNCE returns, per head (detached): with ``p = softmax(logits)`` per
    row, ``mean_b sum_b' logit_bb' (p_bb' - [b' = b])``, i.e. the cross-entropy minus the mean
    softmax entropy of the rows. Its gradient equals the cross-entropy's, its value does not: the
    authors' code ranks its heads by it (``head_rank="surrogate"``).

    Args:
        as :func:`per_head_infonce`.

    Returns:
        ``(H,)`` float, detached.
    """
    return _infonce_terms(_infonce_logits(pred_cos, pred_sin, target_cos, target_sin, temperature))[2]


def select_heads(
    values: torch.Tensor, k: int, mode: HeadSelect = "min", rank_by: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sum of the ``k`` per-head losses with the smallest (``min``, "best") or largest (``max``)
    ranking values, ranked on detached values (authors' code: 7 heads, loss on the 5 best).

    Args:
        values: ``(H,)`` float per-head losses.
        k: how many heads count (``1 <= k <= H``).
        mode: ``min`` or ``max``.
        rank_by: ``(H,)`` float values to rank the heads by; ``None`` = ``values`` themselves.

    Returns:
        ``(sum, index)``: scalar and ``(k,)`` int64 of the chosen heads.
    """
    h = values.shape[0]
    if not 1 <= k <= h:
        raise ValueError(f"top_k must be in [1, {h}], got {k}")
    if mode not in ("min", "max"):
        raise ValueError(f"head_select must be 'min' or 'max', got {mode!r}")
    key = values if rank_by is None else rank_by
    order = torch.argsort(key.detach(), descending=(mode == "max"))
    idx = order[:k]
    return values[idx].sum(), idx


def _select_over_copies(
    values: torch.Tensor,
    rank: torch.Tensor,
    k: int,
    mode: HeadSelect,
    copy_heads: CopyHeads,
    reduce: CopyReduce,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-copy per-head values ``(C, H)`` -> the selected total and the chosen heads ``(C', k)``.

    ``joint``: the copies' values are combined per head (``reduce``: sum or mean), the heads are
    ranked once on ``rank`` combined the same way (one row of chosen heads). ``per_copy``: each
    copy ranks and selects its own ``k`` heads; the copies' selected sums are combined.
    """
    combine = (lambda x: x.sum(0)) if reduce == "sum" else (lambda x: x.mean(0))
    if copy_heads == "joint":
        total, idx = select_heads(combine(values), k, mode, rank_by=combine(rank))
        return total, idx[None]
    chosen = [select_heads(values[c], k, mode, rank_by=rank[c]) for c in range(values.shape[0])]
    return combine(torch.stack([t for t, _ in chosen])), torch.stack([i for _, i in chosen])


def cf_loss(
    pred_cos: torch.Tensor,
    pred_sin: torch.Tensor,
    target_cos: torch.Tensor,
    target_sin: torch.Tensor,
    *,
    cosine_loss: CosineLoss = "cosine",
    temperature: float = 0.1,
    top_k: int | None = None,
    head_select: HeadSelect = "min",
    head_rank: HeadRank = "loss",
    copies: int = 1,
    copy_heads: CopyHeads = "joint",
    infonce_copies: CopyReduce = "mean",
    infonce_rows: InfoNCERows = "per_copy",
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``L = sum_{k chosen heads} MSE_h + sum_{k chosen heads} C_h`` with ``C`` the cosine term
    (paper eq 12), the authors' InfoNCE, or nothing. Each term chooses its heads on its own values
    (as the authors' code ranks MSE and InfoNCE separately); the InfoNCE heads are ranked on the
    cross-entropy itself (``head_rank="loss"``) or on the authors' stand-in value
    (``"surrogate"``, :func:`per_head_infonce_surrogate`). With one head, one copy and ``cosine``
    this is exactly ``MSE(G_cos, Y_cos) + MSE(G_sin, Y_sin) + 1 - cos_sim`` (paper eqs 11-12).

    With ``copies = C > 1`` the predictions hold ``C`` augmented copies of each of the ``B`` states
    (copy-major rows), each compared with the same target; each term is computed per copy, then
    the MSE and cosine terms summed over the copies (the authors' MSE), the InfoNCE terms
    averaged (``infonce_copies="mean"``: SAR's authors) or summed (``"sum"``: CRESP's), or one
    InfoNCE taken over the authors' rows (``infonce_rows``, :func:`_infonce_part`).
    ``copy_heads="joint"`` ranks the heads once on the combined values (SAR's authors);
    ``"per_copy"`` lets each copy choose its own (CRESP's authors).

    Args:
        pred_cos, pred_sin: ``(C*B, S, H)`` (or ``(C*B, S)`` for one head) float predictions.
        target_cos, target_sin: ``(B, S)`` float targets, shared by the copies.
        cosine_loss: ``cosine`` | ``infonce`` | ``none``; temperature: InfoNCE's.
        top_k: heads that count (``None`` = all); head_select: ``min`` (best heads) or ``max``.
        head_rank: what ranks the InfoNCE heads: ``loss`` or ``surrogate``.
        copies: C; copy_heads, infonce_copies, infonce_rows: see above.

    Returns:
        ``(loss, parts)``: scalar loss; ``parts`` holds detached scalars ``mse`` (the selected sum),
        ``mse_cos``/``mse_sin`` (means over all heads and copies) and, per ``cosine_loss``, ``cs`` or
        ``infonce`` and ``infonce_acc`` (mean over the copies and their chosen heads).
    """
    _check_choices(
        cosine_loss=cosine_loss,
        head_rank=head_rank,
        infonce_rows=infonce_rows,
        copy_heads=copy_heads,
        infonce_copies=infonce_copies,
    )
    pc, ps = _heads(pred_cos), _heads(pred_sin)
    b = target_cos.shape[0]
    if copies < 1 or pc.shape[0] != copies * b:
        raise ValueError(f"predictions have {pc.shape[0]} rows; expected copies * B = {copies} * {b}")
    k = pc.shape[-1] if top_k is None else top_k
    pcs, pss = pc.chunk(copies), ps.chunk(copies)  # C x (B, S, H)
    mse_c = torch.stack([per_head_mse(c, s, target_cos, target_sin) for c, s in zip(pcs, pss, strict=True)])
    mse, _ = _select_over_copies(mse_c, mse_c, k, head_select, copy_heads, "sum")
    parts: dict[str, torch.Tensor] = {
        "mse": mse.detach(),
        "mse_cos": (pc - target_cos.repeat(copies, 1)[..., None]).pow(2).mean().detach(),
        "mse_sin": (ps - target_sin.repeat(copies, 1)[..., None]).pow(2).mean().detach(),
    }
    loss = mse
    if cosine_loss == "cosine":
        cs_c = torch.stack([per_head_cosine(c, target_cos) for c in pcs])
        cs, _ = _select_over_copies(cs_c, cs_c, k, head_select, copy_heads, "sum")
        parts["cs"] = cs.detach()
        loss = loss + cs
    elif cosine_loss == "infonce":
        nce, acc = _infonce_part(
            pc, ps, target_cos, target_sin, temperature, k, head_select, head_rank, copies, copy_heads,
            infonce_copies, infonce_rows,
        )  # fmt: skip
        parts["infonce"], parts["infonce_acc"] = nce.detach(), acc
        loss = loss + nce
    return loss, parts


#: The choices of :func:`cf_loss`'s string arguments.
_LOSS_CHOICES: dict[str, tuple[str, ...]] = {
    "cosine_loss": ("none", "cosine", "infonce"),
    "head_rank": ("loss", "surrogate"),
    "infonce_rows": ("per_copy", "authors"),
    "copy_heads": ("joint", "per_copy"),
    "infonce_copies": ("sum", "mean"),
}


def _check_choices(**given: str) -> None:
    for name, value in given.items():
        if value not in _LOSS_CHOICES[name]:
            raise ValueError(f"{name} must be one of {list(_LOSS_CHOICES[name])}, got {value!r}")


def _infonce_part(
    pc: torch.Tensor,
    ps: torch.Tensor,
    target_cos: torch.Tensor,
    target_sin: torch.Tensor,
    temperature: float,
    k: int,
    head_select: HeadSelect,
    head_rank: HeadRank,
    copies: int,
    copy_heads: CopyHeads,
    infonce_copies: CopyReduce,
    infonce_rows: InfoNCERows,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`cf_loss`'s InfoNCE term over its chosen heads and its accuracy (detached); arguments
    as there, ``pc``/``ps`` ``(C*B, S, H)``.

    ``infonce_rows="per_copy"``: one InfoNCE per copy over its ``B`` states. ``"authors"``: ONE
    InfoNCE over the rows SAR's authors' code forms: it reads the copy-major ``(C*B)`` stack as if
    it were state-major ``(B, C)`` and keeps index 0 of each group, i.e. rows ``0, C, 2C, ...,
    (B-1)*C`` of the stack, each paired with its own state's target (row ``n`` is state ``n mod
    B``). With ``C = 2`` these are the even-numbered states of copy 0 then those of copy 1, so
    every state's target appears twice among the columns. With one copy both are the same rows.
    """
    b = target_cos.shape[0]
    if infonce_rows == "authors" and copies > 1:
        rows = torch.arange(b, device=pc.device) * copies  # (B,): index 0 of each (B, C) group
        st = rows % b  # the state each row holds
        logits = [_infonce_logits(pc[rows], ps[rows], target_cos[st], target_sin[st], temperature)]
    else:
        pairs = zip(pc.chunk(copies), ps.chunk(copies), strict=True)
        logits = [_infonce_logits(c, s, target_cos, target_sin, temperature) for c, s in pairs]
    terms = [_infonce_terms(lg) for lg in logits]
    nce_c, acc_c, sur_c = (torch.stack(t) for t in zip(*terms, strict=True))  # each (C, H)
    rank = nce_c if head_rank == "loss" else sur_c
    nce, idx = _select_over_copies(nce_c, rank, k, head_select, copy_heads, infonce_copies)
    acc_rows = acc_c if copy_heads == "per_copy" else acc_c.mean(0, keepdim=True)
    return nce, acc_rows.gather(1, idx).mean()
