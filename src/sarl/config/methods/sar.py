"""SAR's options (the paper's "Algorithm" section; the objective is :mod:`sarl.objectives.sar`).

The paper and the authors' code (DMU-XMU/SAR) differ on several points (the table "Paper vs the
authors' code" in docs/methods/sar.md). Each point is its own option of :class:`SARConfig`;
``variant`` only chooses their defaults. The options are defined once, as the fields of
:class:`SARConfig`; a *variant* field carries the value of each variant in its metadata, and
:data:`VARIANTS` (the table of per-variant defaults) and the choices of every ``Literal`` field are
read from the fields.

1. ``variant`` (``paper`` | ``reference``) picks a column of :data:`VARIANTS`.
2. Every variant-dependent option left at ``None`` takes that column's value; any option given
   explicitly wins, so points can be mixed (e.g. ``variant="paper", cosine_loss="infonce"``).
3. Dependent defaults: ``projection_dim`` -> 5 when ``theta_mode="projected"``; ``top_k`` -> the
   variant's value, except that if you set ``num_heads`` yourself and leave ``top_k`` unset, all
   heads count.
4. The result is validated and frozen as an :class:`SARConfig` with every option filled in
   (``SARConfig.resolved()``); the objective keeps it as ``.options``.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from typing import Any, Literal

from ..fields import setting
from .cf import Activation, CFOptions, HeadRank, HeadSelect, InfoNCERows, by_variant
from .registry import MethodSpec, declare

SARCosine = Literal["cosine", "infonce"]


_by_variant = by_variant  # a *variant* field (sarl.config.methods.cf.by_variant)


@dataclass(frozen=True)
class SARConfig(CFOptions):
    """SAR's hyperparameters. Fields marked *variant* default to ``None`` = the variant's value
    (:data:`VARIANTS`, read from each field's ``_by_variant(paper, reference)``); set them to mix
    the paper's and the authors' choices."""

    variant: Literal["paper", "reference"] = "paper"
    """``paper`` (the paper's equations) or ``reference`` (the authors' released code); only sets
    the defaults of the *variant* fields below."""
    action_mode: Literal["sample", "mean"] = "sample"
    """How the current policy recomputes a^s (paper eq 5): ``sample`` a ~ pi(.|o) as the authors'
    code does, or its ``mean`` tanh(mu(o))."""
    theta_mode: Literal["per_coordinate", "projected"] | None = _by_variant("per_coordinate", "projected")
    """*variant*. ``per_coordinate``: theta in R^{T x |A|}, one frequency per action coordinate and
    step (paper eq 6); ``projected``: actions go through a learned Linear(T*|A| -> projection_dim)
    and theta has projection_dim entries (authors' code)."""
    projection_dim: int | None = setting(None, at_least=1)
    """*variant* (dependent). Output size of the action projection (authors' code: 5); only with
    ``theta_mode="projected"``, where it defaults to 5."""
    target_detach: bool | None = _by_variant(True, False)
    """*variant*. Stop the gradient at the target Y (paper: yes; authors' code: no, so the
    projection and mu are trained through it)."""
    target_scale: float | None = _by_variant(1.0, math.pi / 2)
    """*variant*. Multiplier of both target parts (paper: 1; authors' code: pi/2 = 1.5707963...)."""
    learn_mu: bool | None = _by_variant(False, True)
    """*variant*. Learn the mean mu of theta by the same loss (authors' ``min_mu``, sigma fixed at
    1) instead of the fixed N(0, 1) (paper)."""
    num_heads: int | None = _by_variant(1, 7, at_least=1)
    """*variant*. H, (cos, sin) output pairs of the predictor (paper: 1; authors' code: 7)."""
    top_k: int | None = _by_variant(1, 5, at_least=1)
    """*variant*. Heads whose losses count, chosen per term by ``head_select`` (paper: 1; authors'
    code: the 5 best). Unset with an explicit ``num_heads``: all heads."""
    cosine_loss: Literal["cosine", "infonce"] | None = _by_variant("cosine", "infonce")
    """*variant*. The second term: ``cosine`` = 1 - cosine(G_cos, Y_cos) over the S samples, mean
    over the batch (paper eq 12); ``infonce`` = InfoNCE over the batch on the [cos; sin] vectors,
    temperature ``temperature`` (authors' code)."""
    head_rank: Literal["loss", "surrogate"] | None = _by_variant("loss", "surrogate")
    """*variant*. What ranks the InfoNCE heads for ``top_k``: the InfoNCE loss itself
    (cross-entropy; paper variant) or the value the authors' InfoNCE returns (cross-entropy minus
    the mean softmax entropy; same gradient per head, other heads chosen). Matters only with
    ``cosine_loss="infonce"`` and ``top_k < num_heads``."""
    aux_copies: int | None = _by_variant(1, 2, at_least=1)
    """*variant*. Augmented copies of each state the loss runs on (paper: 1, the learner's first
    augmentation; authors' code: 2, both DrQ augmentations). MSE and cosine terms are summed over
    the copies, the InfoNCE rows are set by ``infonce_rows``, heads are ranked once on the combined
    values. Copies past the first come from ``UpdateContext.features_all`` (no extra encoder pass
    inside the learner)."""
    infonce_rows: Literal["per_copy", "authors"] | None = _by_variant("per_copy", "authors")
    """*variant*. The InfoNCE rows with ``aux_copies > 1``: ``per_copy``, each copy's InfoNCE over
    its B states, averaged over the copies; ``authors``, one InfoNCE over the B rows the authors'
    code forms (the copy-major stack read as state-major, index 0 of each state: rows 0, C, 2C, ...
    of the stack, see :func:`sarl.objectives.cf.cf_loss`). The same with one copy."""
    aux_trains_actor_trunk: bool | None = _by_variant(False, True)
    """*variant*. Route the predictor's state input through the actor's first trunk layer, so the
    aux loss also trains it (paper: "the auxiliary module will only train phi", no; the authors'
    aux reads the actor's own state projection and steps the actor optimizer, yes; see
    docs/methods/sar.md for how sarl maps this). Requires :meth:`SAR.bind`."""
    aux_actor_layer: Literal["projection", "first_layer"] = "projection"
    """With ``aux_trains_actor_trunk``, the actor layer the predictor's state input comes from:
    ``projection``, the actor's own input projection (``Actor.head``: Linear + LayerNorm + tanh on
    the augmented observation's conv maps, feature_dim wide: the authors' ``actor.forward_trunk``;
    an actor without one, ``agent.actor_head="shared"``, reads the encoder's features, and so does
    the predictor); ``first_layer``, ``relu(actor.trunk[0](z))`` on the encoder's features
    (hidden_dim wide)."""
    # The authors' buffer discounts the reward sequence by gamma = 0.99 per step and their SAR
    # module again by discount_of_rs = 0.8: 0.99 * 0.8 per step.
    reward_discount: float | None = _by_variant(0.99, 0.99 * 0.8, at_least=0.0, at_most=1.0)
    """*variant*. gamma_r of the reward sequence, discounted gamma_r^k before its embedding
    (paper variant: the learner's 0.99; authors' code: 0.99 * 0.8 = 0.792)."""
    # A *variant* field narrows CFOptions' type once resolved(): None until then.
    head_select: HeadSelect | None = _by_variant("min", "max")  # type: ignore[assignment]
    """*variant*. Which ``top_k`` heads count: the best (``min`` loss; the paper variant, and the
    authors' code's default ``opt_mode``) or the worst (``max``; what the authors' run.sh passes,
    ``--opt_mode max``: the reference variant)."""
    update_order: Literal["one_backward", "authors"] | None = _by_variant("one_backward", "authors")
    """*variant*. How the loss trains. ``one_backward`` (paper variant): added to the critic loss
    on the critic's encoder pass, one backward, the critic's and SAR's optimizers stepped.
    ``authors`` (reference variant; the authors' ``update``): every update draws two batches and
    computes both batches' action sequences first, then runs the critic, actor and target steps on
    the first batch and on the second, then an auxiliary step per batch (the loss on the critic's
    augmentations of that batch encoded again, its own backward, the encoder's, the actor's and
    SAR's optimizers stepped; docs/methods/sar.md lists the steps)."""
    aux_policy_step: Literal["skip", "momentum"] | None = _by_variant("skip", "momentum")
    """*variant*. With ``update_order="authors"``, what the auxiliary step's actor-optimizer step
    does to the actor parameters the loss does not reach (the policy MLP): ``momentum`` (reference
    variant) gives them a zero gradient, so Adam moves them by its moments alone, as the authors'
    pinned torch 1.6 does (``zero_grad`` leaves zero tensors, ``optimizer.step`` then steps them);
    ``skip`` leaves them alone (torch >= 2, where ``zero_grad`` sets the gradients to None).
    Unset with ``update_order="one_backward"``: ``skip`` (``momentum`` is refused there)."""
    updates_per_step: int = setting(1, at_least=1)
    """Gradient updates per environment step the agent should run (both variants: 1; the authors'
    code runs one ``update`` per step, which with ``update_order="authors"`` is two batches, critic
    and aux each twice; with ``one_backward``, 2 gives as many batches); passed on by
    :meth:`agent_overrides` to the learner's ``agent.updates_per_step`` where that is left
    unset (``None``)."""

    def check_rules(self) -> None:
        """The explicit options agree with each other and with the variant's (:meth:`resolved`)."""
        self.resolved()

    def resolved(self) -> SAROptions:
        """The concrete options: variant defaults, explicit fields override (module docstring).
        Returns ``self`` when every option is already concrete."""
        vals = {
            k: (getattr(self, k) if getattr(self, k) is not None else v)
            for k, v in VARIANTS[self.variant].items()
        }
        if self.top_k is None and self.num_heads is not None:
            vals["top_k"] = self.num_heads
        if vals["theta_mode"] == "projected":
            vals["projection_dim"] = self.projection_dim if self.projection_dim is not None else 5
        elif self.projection_dim is not None:
            raise ValueError(
                "method_options.projection_dim is set but theta_mode is 'per_coordinate'; "
                "set theta_mode='projected' or drop projection_dim"
            )
        else:
            vals["projection_dim"] = None
        if self.aux_policy_step is None and vals["update_order"] != "authors":
            vals["aux_policy_step"] = "skip"  # no aux step of its own: nothing to step
        if vals["aux_policy_step"] == "momentum" and vals["update_order"] != "authors":
            raise ValueError(
                "method_options.aux_policy_step='momentum' needs the authors' auxiliary step: set "
                "update_order='authors', or aux_policy_step='skip'"
            )
        if all(getattr(self, k) == v for k, v in vals.items()):
            top_k, num_heads = vals["top_k"], vals["num_heads"]  # = self.top_k, self.num_heads
            if not 1 <= top_k <= num_heads:
                raise ValueError(f"method_options.top_k={top_k} must be in [1, num_heads={num_heads}]")
            return typing.cast("SAROptions", self)
        return typing.cast("SAROptions", dataclasses.replace(self, **vals))  # (constructing it checks it)

    def agent_overrides(self) -> dict[str, Any]:
        """``{"updates_per_step": n}`` when the options ask for more than one update per step."""
        n = self.resolved().updates_per_step
        return {"updates_per_step": n} if n != 1 else {}


class SAROptions(typing.Protocol):
    """Every SAR option with a concrete value: what :meth:`SARConfig.resolved` returns (a
    :class:`SARConfig` whose *variant* fields are filled in), kept as ``SAR.options``. The same
    fields as :class:`SARConfig` (a test checks it), without the ``None`` of an unresolved
    *variant* field."""

    prefix: str
    seq_len: int
    num_theta: int
    hidden_dim: int
    depth: int
    activation: Activation
    theta_std: float
    temperature: float
    weight: float
    lr: float | None
    variant: Literal["paper", "reference"]
    action_mode: Literal["sample", "mean"]
    theta_mode: Literal["per_coordinate", "projected"]
    projection_dim: int | None  # set with theta_mode="projected" only
    target_detach: bool
    target_scale: float
    learn_mu: bool
    num_heads: int
    top_k: int
    cosine_loss: SARCosine
    head_rank: HeadRank
    aux_copies: int
    infonce_rows: InfoNCERows
    aux_trains_actor_trunk: bool
    aux_actor_layer: Literal["projection", "first_layer"]
    reward_discount: float
    head_select: HeadSelect
    update_order: Literal["one_backward", "authors"]
    aux_policy_step: Literal["skip", "momentum"]
    updates_per_step: int


#: The per-variant defaults of the *variant* options (the table in docs/methods/sar.md), read from
#: the fields of :class:`SARConfig`.
VARIANTS: dict[str, dict[str, Any]] = {
    v: {f.name: f.metadata[v] for f in dataclasses.fields(SARConfig) if v in f.metadata}
    for v in typing.get_args(typing.get_type_hints(SARConfig)["variant"])
}


declare(MethodSpec("sar", SARConfig, table_rank=4, headline=True))
