"""The options SAR and CRESP declare alike: those of the characteristic-function predictor and
its loss (:class:`CFOptions`, which each method's options extend), the choices of its loss
(``Literal`` types) and the *variant* field (:func:`by_variant`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from ..fields import setting
from .registry import MethodOptions

Activation = Literal["swish", "relu"]
CosineLoss = Literal["none", "cosine", "infonce"]
HeadSelect = Literal["min", "max"]
HeadRank = Literal["loss", "surrogate"]
CopyHeads = Literal["joint", "per_copy"]
CopyReduce = Literal["sum", "mean"]
InfoNCERows = Literal["per_copy", "authors"]


@dataclass(frozen=True)
class CFOptions(MethodOptions):
    """The options of the characteristic-function predictor and its loss that SAR and CRESP
    declare alike; :class:`~sarl.config.methods.sar.SARConfig` and
    :class:`~sarl.config.methods.cresp.CRESPConfig` extend it with their own."""

    seq_len: int = setting(5, at_least=1)
    """T, steps of the sequence whose characteristic function is predicted (SAR: the actions,
    paper Table 2; CRESP: the rewards; both 5)."""
    num_theta: int = setting(256, at_least=1)
    """S, frequency vectors theta drawn per update (256 in SAR's DMC runs and in the CRESP code,
    ``omega_num_sample``)."""
    hidden_dim: int = setting(1024, at_least=1)
    """Width of the predictor's hidden layers (both authors' code: 1024; the SAR paper is silent)."""
    depth: int = setting(2, at_least=1)
    """Hidden layers of the predictor (both authors' code: 2)."""
    activation: Activation = "swish"
    """Predictor non-linearity (both authors' code: Swish; the SAR paper is silent)."""
    theta_std: float = setting(1.0, above=0.0)
    """sigma of theta ~ N(mu, sigma^2 I) (SAR paper: N(0, I); both authors' code: fixed at 1)."""
    head_select: HeadSelect = "min"
    """Which ``top_k`` heads count: the best (``min`` loss; the authors' default ``opt_mode``) or
    the worst (``max``; SAR's run.sh passes ``--opt_mode max``)."""
    temperature: float = setting(0.1, above=0.0)
    """InfoNCE temperature, where the loss has the InfoNCE term (SAR code: 0.1; CRESP code:
    ``cf_temp`` 0.1, its run.sh 0.01)."""
    weight: float = setting(1.0, at_least=0.0)
    """Multiplier of this loss in the encoder's total loss (SAR paper: L = L_MSE + L_CS + ...;
    CRESP: ``cf_weight`` 1)."""
    lr: float | None = setting(None, above=0.0)
    """Adam learning rate of the method's optimizer (the predictor and its other parameters);
    ``None`` = the learner's (5e-4, as SAR's ``extr_lr``)."""

    def window_length(self) -> int:
        """T = ``seq_len``: windows of the T steps (actions, rewards) that follow each state."""
        return self.seq_len


def by_variant(
    paper: Any,
    reference: Any,
    *,
    at_least: float | None = None,
    above: float | None = None,
    at_most: float | None = None,
    below: float | None = None,
) -> Any:
    """A *variant* field of a method's ``Config``: default ``None`` = the variant's value; both
    values live in its metadata beside its range (``bounds``, as :func:`sarl.config.setting`)."""
    bounds = setting(None, at_least=at_least, above=above, at_most=at_most, below=below)
    meta = {**bounds.metadata, "paper": paper, "reference": reference}
    return dataclasses.field(default=None, metadata=meta)
