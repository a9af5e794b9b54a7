"""SAR: Sequential Action-induced invariant Representation (the paper's "Algorithm" section).

For each window ``o_t .. o_{t+T-1}`` (inside one episode) the CURRENT policy recomputes the action
sequence ``a^s`` on the stored, un-augmented observations (paper eq 5), ``S`` frequencies
``theta ~ N(mu, sigma^2)`` give samples of its characteristic function
``Y = (cos, sin)(<theta, a^s>)`` (eqs 6-7), and a predictor ``G`` over
``[phi(aug(o_t)), embed(theta), embed(discounted r_t .. r_{t+T-1})]`` (eq 8) is regressed onto it:
``L = MSE(G_cos, Y_cos) + MSE(G_sin, Y_sin) + L_CS`` (eqs 11-12). Its gradient trains the encoder
phi and the predictor.

The paper and the authors' code (DMU-XMU/SAR) differ on several points (../shared/SPEC.md §2).
Each point is its own option of :class:`SARConfig`; ``variant`` only chooses their defaults:

1. ``variant`` (``paper`` | ``reference``) picks a column of :data:`VARIANTS`.
2. Every variant-dependent option left at ``None`` takes that column's value; any option given
   explicitly wins, so points can be mixed (e.g. ``variant="paper", cosine_loss="infonce"``).
3. Dependent defaults: ``projection_dim`` -> 5 when ``theta_mode="projected"``; ``top_k`` -> the
   variant's value, except that if you set ``num_heads`` yourself and leave ``top_k`` unset, all
   heads count.
4. The result is validated and frozen as :class:`SAROptions` (``SARConfig.resolved()``); the
   objective keeps it as ``.options``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import nn

from sarl.nets import weight_init
from sarl.objectives.base import Objective, UpdateContext, register, require_windows
from sarl.objectives.cf import (
    CFPredictor,
    HeadSelect,
    cf_loss,
    cf_target,
    discounted,
    fp32,
    sample_theta,
)
from sarl.optim import adam
from sarl.replay import Batch

ThetaMode = Literal["per_coordinate", "projected"]
SARCosine = Literal["cosine", "infonce"]

#: The two columns of the SPEC §2 table: the defaults each variant gives its options.
VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {
        "theta_mode": "per_coordinate",  # theta in R^{T x |A|} (paper eq 6)
        "target_detach": True,
        "target_scale": 1.0,
        "learn_mu": False,  # theta ~ N(0, 1)
        "num_heads": 1,
        "top_k": 1,
        "cosine_loss": "cosine",  # paper eq 12
        "aux_trains_actor_trunk": False,  # "the auxiliary module will only train phi"
        "reward_discount": 0.99,  # SPEC §2: gamma^k with the learner's gamma
        "updates_per_step": 1,
    },
    "reference": {
        "theta_mode": "projected",  # authors' code: Linear(T*|A| -> 5), 5-dim theta
        "target_detach": False,  # gradient reaches the projection and mu
        "target_scale": math.pi / 2,  # authors' code scales cos and sin by pi/2
        "learn_mu": True,  # authors' `min_mu`: mu learned, sigma fixed at 1
        "num_heads": 7,
        "top_k": 5,  # loss on the 5 best heads
        "cosine_loss": "infonce",  # InfoNCE over the batch, temperature 0.1
        "aux_trains_actor_trunk": True,
        # The authors' buffer discounts the reward sequence by gamma = 0.99 per step and their
        # SAR module again by discount_of_rs = 0.8: 0.99 * 0.8 per step.
        "reward_discount": 0.99 * 0.8,
        "updates_per_step": 2,  # 2 batches per env step, critic and aux each twice
    },
}

_CHOICES: dict[str, tuple[Any, ...]] = {
    "variant": tuple(VARIANTS),
    "theta_mode": ("per_coordinate", "projected"),
    "cosine_loss": ("cosine", "infonce"),
    "action_mode": ("sample", "mean"),
    "activation": ("swish", "relu"),
    "head_select": ("min", "max"),
}


@dataclass(frozen=True)
class SAROptions:
    """Every SAR option with a concrete value (what :meth:`SARConfig.resolved` returns)."""

    variant: str
    seq_len: int
    num_theta: int
    action_mode: str
    hidden_dim: int
    depth: int
    activation: str
    theta_std: float
    temperature: float
    head_select: str
    theta_mode: str
    projection_dim: int | None
    target_detach: bool
    target_scale: float
    learn_mu: bool
    num_heads: int
    top_k: int
    cosine_loss: str
    aux_trains_actor_trunk: bool
    reward_discount: float
    updates_per_step: int


@dataclass(frozen=True)
class SARConfig:
    """SAR's hyperparameters. Fields marked *variant* default to ``None`` = the variant's value
    (:data:`VARIANTS`); set them to mix the paper's and the authors' choices."""

    variant: Literal["paper", "reference"] = "paper"
    """``paper`` (the paper's equations) or ``reference`` (the authors' released code); only sets
    the defaults of the *variant* fields below."""
    seq_len: int = 5
    """T, steps per action/reward sequence (paper Table 2: 5)."""
    num_theta: int = 256
    """S, frequency vectors theta drawn per update (256 in the DMC runs)."""
    action_mode: Literal["sample", "mean"] = "sample"
    """How the current policy recomputes a^s (paper eq 5): ``sample`` a ~ pi(.|o) as the authors'
    code does, or its ``mean`` tanh(mu(o))."""
    hidden_dim: int = 1024
    """Width of the predictor's hidden layers (authors' code: 1024; the paper is silent)."""
    depth: int = 2
    """Hidden layers of the predictor (authors' code: 2)."""
    activation: Literal["swish", "relu"] = "swish"
    """Predictor non-linearity (authors' code: Swish; the paper is silent)."""
    theta_std: float = 1.0
    """sigma of theta ~ N(mu, sigma^2) (paper: N(0, 1); authors' code: fixed at 1)."""
    temperature: float = 0.1
    """InfoNCE temperature when ``cosine_loss="infonce"`` (authors' code: 0.1)."""
    head_select: Literal["min", "max"] = "min"
    """Which ``top_k`` heads count: the best (``min`` loss; the authors' default ``opt_mode``) or
    the worst (``max``; the authors' run.sh passes ``--opt_mode max``)."""
    weight: float = 1.0
    """Multiplier of this loss in the encoder's total loss (paper: L = L_MSE + L_CS + ...)."""
    lr: float | None = None
    """Adam learning rate of the predictor (and its other parameters); ``None`` = the learner's
    (5e-4, as the authors' ``extr_lr``)."""
    theta_mode: Literal["per_coordinate", "projected"] | None = None
    """*variant*. ``per_coordinate``: theta in R^{T x |A|}, one frequency per action coordinate and
    step (paper); ``projected``: actions go through a learned Linear(T*|A| -> projection_dim) and
    theta has projection_dim entries (authors' code)."""
    projection_dim: int | None = None
    """*variant*. Output size of the action projection (authors' code: 5); only with
    ``theta_mode="projected"``."""
    target_detach: bool | None = None
    """*variant*. Stop the gradient at the target Y (paper: yes; authors' code: no, so the
    projection and mu are trained through it)."""
    target_scale: float | None = None
    """*variant*. Multiplier of both target parts (paper: 1; authors' code: pi/2 = 1.5707963...)."""
    learn_mu: bool | None = None
    """*variant*. Learn the mean mu of theta by the same loss (authors' ``min_mu``) instead of the
    fixed N(0, 1) (paper)."""
    num_heads: int | None = None
    """*variant*. H, (cos, sin) output pairs of the predictor (paper: 1; authors' code: 7)."""
    top_k: int | None = None
    """*variant*. Heads whose losses count, chosen per term by ``head_select`` (paper: 1; authors'
    code: 5). Unset with an explicit ``num_heads``: all heads."""
    cosine_loss: Literal["cosine", "infonce"] | None = None
    """*variant*. The second term: ``cosine`` = 1 - cosine(G_cos, Y_cos) over the S samples, mean
    over the batch (paper eq 12); ``infonce`` = InfoNCE over the batch on the [cos; sin] vectors
    (authors' code)."""
    aux_trains_actor_trunk: bool | None = None
    """*variant*. Route the predictor's state input through the actor's first trunk layer, so the
    aux loss also trains it (the authors' aux reads the actor's own state projection; see
    docs/methods/sar.md for how sarl maps this). Requires :meth:`SAR.bind`."""
    reward_discount: float | None = None
    """*variant*. gamma_r of the reward sequence, discounted gamma_r^k before its embedding
    (paper variant: the learner's 0.99; authors' code: 0.99 * 0.8 = 0.792)."""
    updates_per_step: int | None = None
    """*variant*. Gradient updates per environment step the agent should run (paper: 1; authors'
    code: 2); passed on by :meth:`SAR.agent_overrides`."""

    def __post_init__(self) -> None:
        self.resolved()  # fail at construction on a bad option

    def resolved(self) -> SAROptions:
        """The concrete options: variant defaults, explicit fields override (module docstring)."""
        for name, choices in _CHOICES.items():
            v = getattr(self, name)
            if v is not None and v not in choices:
                raise ValueError(f"SAR option {name}={v!r} is not one of {list(choices)}")
        base = VARIANTS[self.variant]
        vals = {k: (getattr(self, k) if getattr(self, k) is not None else v) for k, v in base.items()}
        if self.top_k is None and self.num_heads is not None:
            vals["top_k"] = self.num_heads
        if vals["theta_mode"] == "projected":
            vals["projection_dim"] = self.projection_dim if self.projection_dim is not None else 5
        elif self.projection_dim is not None:
            raise ValueError("SAR option projection_dim is set but theta_mode is 'per_coordinate'; "
                             "set theta_mode='projected' or drop projection_dim")
        else:
            vals["projection_dim"] = None
        common = {f.name: getattr(self, f.name) for f in dataclasses.fields(SAROptions)
                  if f.name not in vals}
        opts = SAROptions(**common, **vals)
        _validate(opts)
        return opts


def _validate(o: SAROptions) -> None:
    positive = {"seq_len": o.seq_len, "num_theta": o.num_theta, "hidden_dim": o.hidden_dim,
                "depth": o.depth, "num_heads": o.num_heads, "updates_per_step": o.updates_per_step}
    for k, v in positive.items():
        if int(v) != v or v < 1:
            raise ValueError(f"SAR option {k} must be a positive integer, got {v!r}")
    if o.projection_dim is not None and o.projection_dim < 1:
        raise ValueError(f"SAR option projection_dim must be >= 1, got {o.projection_dim}")
    if not 1 <= o.top_k <= o.num_heads:
        raise ValueError(f"SAR option top_k={o.top_k} must be in [1, num_heads={o.num_heads}]")
    if o.temperature <= 0 or o.theta_std <= 0:
        raise ValueError("SAR options temperature and theta_std must be > 0")
    if not 0.0 <= o.reward_discount <= 1.0:
        raise ValueError(f"SAR option reward_discount must be in [0, 1], got {o.reward_discount}")


# ------------------------------------------------------------------------------------ pure pieces
def sar_loss(pred_cos: torch.Tensor, pred_sin: torch.Tensor, target_cos: torch.Tensor,
             target_sin: torch.Tensor, *, cosine_loss: SARCosine = "cosine", temperature: float = 0.1,
             top_k: int | None = None, head_select: HeadSelect = "min"
             ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """SAR's loss: ``MSE(G_cos, Y_cos) + MSE(G_sin, Y_sin) + L_CS`` (paper eqs 11-12), or the
    authors' form (best ``top_k`` of H heads, InfoNCE instead of the cosine term).

    Args:
        pred_cos, pred_sin: ``(B, S, H)`` (or ``(B, S)``) float, ``G``'s outputs.
        target_cos, target_sin: ``(B, S)`` float, ``Y`` (detach them for the paper variant).
        cosine_loss: ``cosine`` (paper eq 12) or ``infonce`` (authors' code).
        temperature: InfoNCE temperature.
        top_k: heads that count (``None`` = all).
        head_select: ``min`` or ``max``.

    Returns:
        ``(loss, parts)`` as :func:`sarl.objectives.cf.cf_loss`.
    """
    return cf_loss(pred_cos, pred_sin, target_cos, target_sin, cosine_loss=cosine_loss,
                   temperature=temperature, top_k=top_k, head_select=head_select)


@torch.no_grad()
def recompute_actions(encoder: nn.Module, actor: nn.Module, seq_obs: torch.Tensor,
                      seq_index: torch.Tensor | None = None, deterministic: bool = False) -> torch.Tensor:
    """The current policy's actions on stored observations (paper eq 5), without gradient.

    Overlapping windows share buffer slots. When at least a quarter of the ``B*T`` slots are
    repeats (small buffers, early in a run), each UNIQUE slot of ``seq_index`` is encoded once
    (``torch.unique`` with inverse) and its action broadcast back to every place it occurs, so a
    slot gets one action however many windows hold it. Below that the windows are encoded as they
    are: gathering the unique frames (a copy of ~64 KB per frame) costs more than encoding the
    few repeats saves (measured on CPU: a 640-frame gather ~25 ms vs ~0.13 ms per frame encoded),
    and the encoder keeps one input shape. Either way every action is a draw of the current
    policy at its step; with ``deterministic`` the two are the same numbers.

    Args:
        encoder: ``(N, C, H, W)`` uint8 -> what ``actor`` reads (the online encoder, or the
            agent's ``policy_input`` when the actor has its own projection).
        actor: has ``sample(h, deterministic) -> (action, log_prob, mean)`` (:class:`sarl.nets.Actor`).
        seq_obs: ``(B, T, C, H, W)`` uint8, un-augmented stored observations.
        seq_index: ``(B, T)`` int64 buffer slots (equal slots = equal observations); ``None``
            encodes all ``B*T`` (the naive path).
        deterministic: use the mean action ``tanh(mu)`` instead of a sample.

    Returns:
        ``(B, T, A)`` float32.
    """
    b, t = seq_obs.shape[:2]
    flat_obs = seq_obs.reshape(b * t, *seq_obs.shape[2:])

    def policy(obs: torch.Tensor) -> torch.Tensor:
        act, _, mean = actor.sample(encoder(obs), deterministic)
        return (mean if deterministic else act).float()

    if seq_index is None:
        return policy(flat_obs).view(b, t, -1)
    flat = seq_index.reshape(-1).to(flat_obs.device)
    uniq, inverse = torch.unique(flat, return_inverse=True)
    if 4 * uniq.numel() > 3 * flat.numel():  # under a quarter repeats: sharing does not pay
        return policy(flat_obs).view(b, t, -1)
    pos = torch.arange(flat.numel(), device=flat.device)
    first = torch.full((uniq.numel(),), flat.numel(), dtype=torch.long, device=flat.device)
    first.scatter_reduce_(0, inverse, pos, reduce="amin")  # first occurrence of each slot
    return policy(flat_obs[first])[inverse].view(b, t, -1)


# ------------------------------------------------------------------------------------------ module
@register
class SAR(Objective):
    """SAR as an objective of the one SAC learner (see the module docstring for the options).

    Parameters it owns: the predictor ``G`` (:class:`~sarl.objectives.cf.CFPredictor`), the
    theta and reward embeddings (square Linears, as the authors' ``omeg_fc`` / ``rseq_fc``), the
    mean ``theta_mu`` of theta (trainable only with ``learn_mu``) and, with
    ``theta_mode="projected"``, the action projection. With ``aux_trains_actor_trunk`` its
    optimizer also holds the actor trunk's first Linear (bound, not owned: not in its state_dict).
    """

    name = "sar"
    window_obs = ("seq_obs",)  # the policy is re-run on o_t .. o_{t+T-1} only
    Config = SARConfig

    def __init__(self, cfg: SARConfig, obs_shape: tuple[int, ...], action_dim: int, feature_dim: int):
        super().__init__(cfg, obs_shape, action_dim, feature_dim)
        o = cfg.resolved()
        self.options = o
        self.seq_len = o.seq_len
        self.weight = float(cfg.weight)
        t = o.seq_len
        if o.theta_mode == "projected":
            self.action_proj: nn.Linear | None = nn.Linear(t * action_dim, o.projection_dim)
            weight_init(self.action_proj)
            theta_dim = o.projection_dim
        else:
            self.action_proj = None
            theta_dim = t * action_dim
        self.theta_dim = theta_dim
        self.theta_mu = nn.Parameter(torch.zeros(theta_dim), requires_grad=o.learn_mu)
        self.theta_embed = nn.Linear(theta_dim, theta_dim)
        self.reward_embed = nn.Linear(t, t)
        weight_init(self.theta_embed)
        weight_init(self.reward_embed)
        self.predictor = self._make_predictor(feature_dim + t)
        self._bound: dict[str, nn.Module] = {}  # plain dict: bound modules stay unregistered

    def _make_predictor(self, state_dim: int) -> CFPredictor:
        o = self.options
        return CFPredictor(state_dim, self.theta_dim, o.hidden_dim, o.depth, o.num_heads, o.activation)

    # ---------------------------------------------------------------------------- agent hooks
    def bind(self, agent_modules: dict[str, nn.Module]) -> None:
        """Keep the actor (for ``aux_trains_actor_trunk``). With that option the predictor's state
        input is the actor trunk's first hidden layer, so the predictor is rebuilt to its width."""
        self._bound = dict(agent_modules)
        if self.options.aux_trains_actor_trunk:
            first = self._actor_first_layer()
            want = first.out_features + self.seq_len
            if self.predictor.state_dim != want:
                self.predictor = self._make_predictor(want).to(first.weight.device)

    def _actor_first_layer(self) -> nn.Linear:
        actor = self._bound.get("actor")
        if actor is None:
            raise RuntimeError("SAR with aux_trains_actor_trunk=True needs bind({'actor': actor, ...}) "
                               "before use")
        first = actor.trunk[0]
        if not isinstance(first, nn.Linear):
            raise TypeError(f"actor.trunk[0] must be an nn.Linear, got {type(first).__name__}")
        return first

    def agent_overrides(self) -> dict[str, Any]:
        """``{"updates_per_step": n}`` when the options ask for more than one update per step."""
        n = self.options.updates_per_step
        return {"updates_per_step": n} if n != 1 else {}

    def make_optimizer(self, lr: float) -> torch.optim.Optimizer:
        """Adam over the owned trainable parameters, plus the actor trunk's first Linear with
        ``aux_trains_actor_trunk`` (authors' code: the aux step also steps the actor's trunk)."""
        params = [p for p in self.parameters() if p.requires_grad]
        if self.options.aux_trains_actor_trunk:
            params += list(self._actor_first_layer().parameters())
        return adam(params, lr=self.cfg.lr if self.cfg.lr is not None else lr)

    # ---------------------------------------------------------------------------- the loss
    def action_features(self, actions: torch.Tensor) -> torch.Tensor:
        """``(B, T, A)`` actions -> ``(B, D)`` the vector theta pairs with: flattened (paper) or
        projected by the learned Linear (authors' code)."""
        x = actions.flatten(1)
        return self.action_proj(x) if self.action_proj is not None else x

    def state_input(self, features: torch.Tensor, rewards: torch.Tensor) -> torch.Tensor:
        """The predictor's per-state input ``[z, embed(r)]``: ``(B, F)``, ``(B, T)`` -> ``(B, F' + T)``.
        With ``aux_trains_actor_trunk``, ``z = relu(actor.trunk[0](features))`` (bound actor)."""
        z = features
        if self.options.aux_trains_actor_trunk:
            z = F.relu(self._actor_first_layer()(features))
        return torch.cat([z, self.reward_embed(rewards)], dim=-1)

    def loss(self, batch: Batch, ctx: UpdateContext) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """SAR's loss on ``batch`` (T-step windows; ``seq_obs`` ``(B, T, C, H, W)`` uint8,
        ``seq_reward`` ``(B, T)``, optional ``seq_mask``) and ``ctx.features`` ``(B, F)``.

        Steps past a window's end (``seq_mask`` False, partial windows) are zeroed in both the
        action and the reward sequence, so they add nothing to ``<theta, a^s>``.
        """
        o = self.options
        require_windows(batch, self.seq_len, "SAR", "seq_obs", "seq_reward")
        z = ctx.features
        if z.shape[0] != batch.seq_obs.shape[0]:
            raise ValueError(f"ctx.features has {z.shape[0]} rows for a batch of {batch.seq_obs.shape[0]}")

        # Paper eq 5 / authors' code: current policy on the stored, un-augmented observations.
        actions = recompute_actions(ctx.policy_input or ctx.encoder, ctx.actor, batch.seq_obs,
                                    batch.seq_index if ctx.share_passes else None,
                                    deterministic=(o.action_mode == "mean"))
        rewards = batch.seq_reward.float()
        if batch.seq_mask is not None:
            m = batch.seq_mask.to(actions.dtype)
            actions, rewards = actions * m[..., None], rewards * m
        rewards = discounted(rewards, o.reward_discount)

        with fp32(z):  # theta and the target in fp32 even under bf16 autocast
            theta = sample_theta(o.num_theta, self.theta_mu, o.theta_std)  # (S, D)
            t_cos, t_sin = cf_target(theta, self.action_features(actions), o.target_scale)  # (B, S)
        if o.target_detach:
            t_cos, t_sin = t_cos.detach(), t_sin.detach()

        predict = self.predictor if ctx.share_passes else self.predictor.forward_naive
        p_cos, p_sin = predict(self.state_input(z, rewards), self.theta_embed(theta))
        with fp32(z):
            loss, parts = sar_loss(p_cos.float(), p_sin.float(), t_cos, t_sin, cosine_loss=o.cosine_loss,
                                   temperature=o.temperature, top_k=o.top_k, head_select=o.head_select)
        metrics = {k: v.detach() for k, v in parts.items()}
        metrics["target_cos_mean"] = t_cos.detach().mean()
        if o.learn_mu:
            metrics["theta_mu_norm"] = self.theta_mu.detach().norm()
        return loss, metrics
