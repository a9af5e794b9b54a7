"""CRESP's options (its paper and its authors' code; the objective is :mod:`sarl.objectives.cresp`,
whose docstring says what each variant trains)."""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from typing import Any, Literal

from ..fields import setting
from .cf import CFOptions, by_variant
from .registry import MethodSpec, declare


@dataclass(frozen=True)
class CRESPConfig(CFOptions):
    """CRESP's hyperparameters (its paper and its authors' code, MIRALab-USTC/RL-CRESP). Fields
    marked *variant* default to ``None`` = the variant's value (:data:`VARIANTS`)."""

    # A *variant* field narrows CFOptions' type once resolved(): None until then.
    num_theta: int | None = by_variant(256, 32, at_least=1)  # type: ignore[assignment]
    """*variant*. S, frequency vectors theta drawn per update (paper variant: 256, the CRESP code's
    ``omega_num_sample`` default; reference: 32, its run.sh)."""
    # A *variant* field narrows CFOptions' type once resolved(): None until then.
    temperature: float | None = by_variant(0.1, 0.01, above=0.0)  # type: ignore[assignment]
    """*variant*. InfoNCE temperature, with ``cosine_loss="infonce"`` (paper variant: 0.1, the
    CRESP code's ``cf_temp`` default; reference: 0.01, its run.sh)."""
    variant: Literal["paper", "reference"] = "paper"
    """``paper`` (its paper's loss) or ``reference`` (the authors' code as its run.sh runs it);
    only sets the defaults of the *variant* fields."""
    reward_discount: float = setting(0.9, at_least=0.0, at_most=1.0)
    """gamma_r, the reward sequence is weighted gamma_r^k (CRESP code: ``rsd_discount`` 0.9)."""
    learn_mu: bool | None = by_variant(False, True)
    """*variant*. Learn the mean mu of theta by the same loss (reference: run.sh's
    ``omega_cf_output_mode=min_mu``, sigma fixed at 1) instead of the fixed N(0, I) (paper; the
    code's default)."""
    target_scale: float | None = by_variant(1.0, math.pi / 2)
    """*variant*. Multiplier of both target parts (paper: 1; CRESP code: pi/2, ``calc_psi``)."""
    num_heads: int | None = by_variant(1, 7, at_least=1)
    """*variant*. (cos, sin) output pairs (paper: 1; CRESP code: ``cf_output_dim`` 7)."""
    top_k: int | None = by_variant(None, 5, at_least=1)
    """*variant*. Heads whose losses count, the best (``None`` = all: the paper variant; CRESP
    code: ``cf_elite_num`` 5 of 7). Unset with an explicit ``num_heads``: all heads."""
    cosine_loss: Literal["none", "infonce"] | None = by_variant("none", "infonce")
    """*variant*. Extra term: ``none`` (the paper's MSE only) or the CRESP code's InfoNCE over the
    batch (``compute_ce_loss``)."""
    head_rank: Literal["loss", "surrogate"] = "surrogate"
    """What ranks the InfoNCE heads for ``top_k``: the CRESP code's stand-in value (cross-entropy
    minus the mean softmax entropy, ``surrogate``; same gradient per head) or the cross-entropy
    itself (``loss``). Matters only with ``cosine_loss="infonce"`` and ``top_k < num_heads``."""
    aux_copies: int | None = by_variant(1, 2, at_least=1)
    """*variant*. Augmented copies of each state the loss runs on (1: the learner's first
    augmentation; CRESP code: 2, ``obs1`` and ``obs2``). Each copy chooses its own heads and the
    copies' losses are summed, as the CRESP code."""
    predictor_input: Literal["encoder", "embed_state"] | None = by_variant("encoder", "embed_state")
    """*variant*. The state part of the predictor's input: ``encoder``, the encoder's features
    (Linear, LayerNorm, tanh of the conv maps: the critic's projection); ``embed_state`` (CRESP
    code, ``Encoder.embed_state``): tanh(LayerNorm(W h + b)) of the conv maps h with W, b the
    actor's own projection Linear (``Actor.head.fc``, tied: the CF optimizer steps it too, with
    moments of its own) and a LayerNorm of CRESP's own. Needs ``agent.actor_head="own"``."""
    updates_per_step: int | None = by_variant(1, 2, at_least=1)
    """*variant*. Gradient updates per environment step the agent should run (paper: 1; CRESP
    run.sh: ``critic_update_times=2``, two critic and two CF updates per step); passed on to the
    learner's ``agent.updates_per_step`` where that is left unset."""
    cf_update: Literal["fresh_batch", "critic_batch", "critic_loss"] = "fresh_batch"
    """How the loss trains: ``fresh_batch``, an update of its own after the actor step on a batch
    of its own (the second half of what the agent samples) with fresh augmentations, its own
    backward and a step of the CF optimizer alone, which then holds the encoder too (CRESP code);
    ``critic_batch``, the same on the critic's batch; ``critic_loss``, added to the critic loss on
    the critic's encoder pass, one backward (the encoder stepped by the critic's optimizer)."""
    cf_update_freq: int = setting(1, at_least=1)
    """With an update of its own: run it on every n-th learner update, the first included (CRESP
    run.sh: 1, its cresp.yaml: 10); must be 1 with ``cf_update="critic_loss"``."""
    adam_beta2: float = setting(0.95, at_least=0.0, below=1.0)
    """Second-moment decay of the CF optimizer's Adam, betas (0.9, adam_beta2), in [0, 1) (CRESP
    code: AdamW (0.9, 0.95) with weight decay 0, which is Adam; 0.999: the learner's)."""
    std_weight: float = setting(0.01, at_least=0.0)
    """Weight (>= 0) of the CRESP code's spread term: per copy, the standard deviation over the S
    frequencies of the kept heads' squared errors, averaged over heads, states and (cos, sin),
    summed over the copies (CRESP code: 0.01; its paper: 0)."""

    def check_rules(self) -> None:
        """``top_k`` within ``num_heads``; ``cf_update_freq`` 1 when the loss rides on the critic's
        (on the :meth:`resolved` values)."""
        r = self.resolved()
        assert r.num_heads is not None  # resolved() fills in every variant field
        if r.top_k is not None and not 1 <= r.top_k <= r.num_heads:
            raise ValueError(f"method_options.top_k={r.top_k} must be in [1, num_heads={r.num_heads}]")
        if self.cf_update == "critic_loss" and self.cf_update_freq != 1:
            raise ValueError(
                f"method_options.cf_update_freq={self.cf_update_freq} needs an update of its own: with "
                "cf_update='critic_loss' the loss is part of every critic update; use 1 or "
                "cf_update='fresh_batch' / 'critic_batch'"
            )

    def resolved(self) -> CRESPConfig:
        """The concrete options: every *variant* field left ``None`` takes the variant's value
        (``top_k`` stays ``None``, all heads, when ``num_heads`` is set and ``top_k`` is not).
        Returns ``self`` when nothing changes."""
        preset = VARIANTS[self.variant]
        vals = {k: (getattr(self, k) if getattr(self, k) is not None else v) for k, v in preset.items()}
        if self.top_k is None and self.num_heads is not None:
            vals["top_k"] = None
        if all(getattr(self, k) == v for k, v in vals.items()):
            return self
        return dataclasses.replace(self, **vals)

    def agent_overrides(self) -> dict[str, Any]:
        """``{"updates_per_step": n}`` when the options ask for more than one update per step."""
        n = self.resolved().updates_per_step
        return {"updates_per_step": n} if n != 1 else {}


#: The per-variant defaults of CRESP's *variant* options, read from the fields of :class:`CRESPConfig`.
VARIANTS: dict[str, dict[str, Any]] = {
    v: {f.name: f.metadata[v] for f in dataclasses.fields(CRESPConfig) if v in f.metadata}
    for v in typing.get_args(typing.get_type_hints(CRESPConfig)["variant"])
}


declare(MethodSpec("cresp", CRESPConfig, table_rank=3))
