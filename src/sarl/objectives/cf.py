"""Characteristic-function (CF) pieces shared by SAR and CRESP.

Both methods regress a predictor ``G`` onto samples of a characteristic function
``E[exp(i <theta, x>)]`` at ``S`` random frequencies ``theta`` (SAR: ``x`` = the current policy's
action sequence, paper eqs 6-7; CRESP: ``x`` = the discounted reward sequence). What they share
lives here, as pure tensor functions plus one module:

* :func:`discounted`, :func:`sample_theta`, :func:`cf_target`: the target ``Y = (cos, sin)(<theta, x>)``.
* :class:`CFPredictor`: the MLP ``G`` over ``[state_part, theta_part]`` with its first Linear split
  into a per-state and a per-theta part (exact maths, ~S times fewer first-layer FLOPs).
* :func:`cf_loss` and its per-head pieces: MSE on the cos and sin parts (paper eq 11), the cosine
  term (paper eq 12) or the authors' InfoNCE over the batch, and the "best k of H heads" selection
  of the authors' code.

Shapes: ``B`` states, ``S`` frequencies, ``H`` predictor heads, ``D`` frequency dimension.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from sarl.nets import weight_init

Activation = Literal["swish", "relu"]
CosineLoss = Literal["none", "cosine", "infonce"]
HeadSelect = Literal["min", "max"]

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


def sample_theta(num: int, mu: torch.Tensor, std: float = 1.0,
                 generator: torch.Generator | None = None) -> torch.Tensor:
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
    Same numbers as the naive concat MLP (see :meth:`forward_naive`), without the ``B x S`` first
    layer. ``W`` is initialised as one orthogonal matrix and then split, so the initial
    distribution equals the naive MLP's.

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

    def __init__(self, state_dim: int, theta_dim: int, hidden_dim: int = 1024, depth: int = 2,
                 num_heads: int = 1, activation: Activation = "swish"):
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
        return out[..., : self.num_heads], out[..., self.num_heads:]

    def concat_weight(self) -> torch.Tensor:
        """``W = [W_s W_t]``, ``(hidden, state_dim + theta_dim)``, built from the parameters
        (differentiable: gradients reach ``W_s`` and ``W_t``)."""
        return torch.cat([self.state_fc.weight, self.theta_fc.weight], dim=1)

    def concat_linear(self) -> nn.Linear:
        """The equivalent unsplit first Linear over ``[state; theta]`` (a copy, for tests/export)."""
        lin = nn.Linear(self.state_dim + self.theta_dim, self.state_fc.out_features)
        lin = lin.to(self.state_fc.weight.device, self.state_fc.weight.dtype)
        with torch.no_grad():
            lin.weight.copy_(self.concat_weight())
            lin.bias.copy_(self.state_fc.bias)
        return lin

    def forward_naive(self, state_in: torch.Tensor, theta_in: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reference implementation and the naive baseline path: concatenate every (state, theta)
        pair, ``(B, S, state+theta)``, then the unsplit MLP (``W = [W_s W_t]`` built from the same
        parameters, so gradients reach them). Same result as :meth:`forward`; ``S`` times the
        first-layer cost."""
        b, s = state_in.shape[0], theta_in.shape[0]
        x = torch.cat([state_in[:, None, :].expand(b, s, -1), theta_in[None, :, :].expand(b, s, -1)], -1)
        out = self.rest(F.linear(x, self.concat_weight(), self.state_fc.bias))
        return out[..., : self.num_heads], out[..., self.num_heads:]


# ------------------------------------------------------------------------------------------ losses
def _heads(pred: torch.Tensor) -> torch.Tensor:
    return pred[..., None] if pred.ndim == 2 else pred


def per_head_mse(pred_cos: torch.Tensor, pred_sin: torch.Tensor, target_cos: torch.Tensor,
                 target_sin: torch.Tensor) -> torch.Tensor:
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


def per_head_infonce(pred_cos: torch.Tensor, pred_sin: torch.Tensor, target_cos: torch.Tensor,
                     target_sin: torch.Tensor, temperature: float = 0.1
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
    pc, ps = _heads(pred_cos), _heads(pred_sin)
    b, _, h = pc.shape
    pred = F.normalize(torch.cat([pc, ps], dim=1), dim=1, eps=1e-8).permute(2, 0, 1)  # (H, B, 2S)
    targ = F.normalize(torch.cat([target_cos, target_sin], dim=1), dim=1, eps=1e-8)  # (B, 2S)
    logits = pred @ targ.t() / temperature  # (H, B, B)
    labels = torch.arange(b, device=pc.device)
    ce = F.cross_entropy(logits.reshape(h * b, b), labels.repeat(h), reduction="none").view(h, b)
    acc = (logits.argmax(-1) == labels).float().mean(1)
    return ce.mean(1), acc.detach()


def select_heads(values: torch.Tensor, k: int, mode: HeadSelect = "min") -> tuple[torch.Tensor, torch.Tensor]:
    """Sum of the ``k`` per-head losses with the smallest (``min``, "best") or largest (``max``)
    values, ranked on detached values (authors' code: 7 heads, loss on the 5 best).

    Args:
        values: ``(H,)`` float per-head losses.
        k: how many heads count (``1 <= k <= H``).
        mode: ``min`` or ``max``.

    Returns:
        ``(sum, index)``: scalar and ``(k,)`` int64 of the chosen heads.
    """
    h = values.shape[0]
    if not 1 <= k <= h:
        raise ValueError(f"top_k must be in [1, {h}], got {k}")
    if mode not in ("min", "max"):
        raise ValueError(f"head_select must be 'min' or 'max', got {mode!r}")
    order = torch.argsort(values.detach(), descending=(mode == "max"))
    idx = order[:k]
    return values[idx].sum(), idx


def cf_loss(pred_cos: torch.Tensor, pred_sin: torch.Tensor, target_cos: torch.Tensor,
            target_sin: torch.Tensor, *, cosine_loss: CosineLoss = "cosine", temperature: float = 0.1,
            top_k: int | None = None, head_select: HeadSelect = "min"
            ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``L = sum_{k chosen heads} MSE_h + sum_{k chosen heads} C_h`` with ``C`` the cosine term
    (paper eq 12), the authors' InfoNCE, or nothing. Each term chooses its heads on its own values
    (as the authors' code ranks MSE and InfoNCE separately). With one head and ``cosine`` this is
    exactly ``MSE(G_cos, Y_cos) + MSE(G_sin, Y_sin) + 1 - cos_sim`` (paper eqs 11-12).

    Args:
        pred_cos, pred_sin: ``(B, S, H)`` (or ``(B, S)``) float predictions.
        target_cos, target_sin: ``(B, S)`` float targets.
        cosine_loss: ``cosine`` | ``infonce`` | ``none``.
        temperature: InfoNCE temperature.
        top_k: heads that count (``None`` = all).
        head_select: ``min`` (best heads) or ``max``.

    Returns:
        ``(loss, parts)``: scalar loss; ``parts`` holds detached scalars ``mse`` (the selected sum),
        ``mse_cos``/``mse_sin`` (means over all heads) and, per ``cosine_loss``, ``cs`` or
        ``infonce`` and ``infonce_acc``.
    """
    if cosine_loss not in ("none", "cosine", "infonce"):
        raise ValueError(f"cosine_loss must be 'none', 'cosine' or 'infonce', got {cosine_loss!r}")
    pc, ps = _heads(pred_cos), _heads(pred_sin)
    k = pc.shape[-1] if top_k is None else top_k
    mse_h = per_head_mse(pc, ps, target_cos, target_sin)
    mse, _ = select_heads(mse_h, k, head_select)
    parts: dict[str, torch.Tensor] = {
        "mse": mse.detach(),
        "mse_cos": (pc - target_cos[..., None]).pow(2).mean().detach(),
        "mse_sin": (ps - target_sin[..., None]).pow(2).mean().detach(),
    }
    loss = mse
    if cosine_loss == "cosine":
        cs, _ = select_heads(per_head_cosine(pc, target_cos), k, head_select)
        parts["cs"] = cs.detach()
        loss = loss + cs
    elif cosine_loss == "infonce":
        nce_h, acc_h = per_head_infonce(pc, ps, target_cos, target_sin, temperature)
        nce, idx = select_heads(nce_h, k, head_select)
        parts["infonce"] = nce.detach()
        parts["infonce_acc"] = acc_h[idx].mean()
        loss = loss + nce
    return loss, parts
