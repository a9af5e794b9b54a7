"""DBC's options (the objective is :mod:`sarl.objectives.dbc`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..fields import setting
from .registry import MethodOptions, MethodSpec, declare


@dataclass(frozen=True)
class DBCConfig(MethodOptions):
    """DBC's hyperparameters (its paper and code, facebookresearch/deep_bisim4control)."""

    bisim_coef: float = setting(0.5, at_least=0.0)
    """Coefficient of the bisimulation loss (DBC: 0.5)."""
    distance: Literal["code", "paper"] = "code"
    """``code``: DBC code's element-wise smooth-L1 / element-wise W2 form; ``paper``: the paper's
    L1 norm / |r| / W2 over all latent dimensions (:mod:`sarl.objectives.dbc`)."""
    transition_width: int = setting(512, at_least=1)
    """Hidden width of the transition model Linear -> LayerNorm -> ReLU (DBC code: 512)."""
    reward_width: int = setting(512, at_least=1)
    """Hidden width of the reward decoder Linear -> LayerNorm -> ReLU -> Linear (DBC code: 512)."""
    min_sigma: float = setting(1e-4, above=0.0)
    """Lower bound of the predicted std (DBC code: 1e-4)."""
    max_sigma: float = setting(10.0, above=0.0)
    """Upper bound of the predicted std (DBC code: 10)."""
    next_encoder: Literal["online", "target"] = "online"
    """Encoder of the next observation for the transition target (no gradient): ``online``
    (DBC code: the critic's encoder, detached) or ``target`` (the EMA encoder)."""
    augment_next: bool = True
    """Encode ``aug(next_obs)`` (the learner only ever encodes augmented frames) instead of the raw
    next observation (DBC itself uses no augmentation)."""
    discount: float | None = setting(None, at_least=0.0, at_most=1.0)
    """gamma of the bisimulation target; ``None`` = the learner's discount (DBC: 0.99)."""
    weight: float = setting(1.0, at_least=0.0)
    """Multiplier of the total DBC loss in the encoder's total loss."""
    lr: float | None = setting(1e-3, above=0.0)
    """Adam learning rate of the transition model and reward decoder (DBC code: ``decoder_lr``
    1e-3); ``None`` = the learner's. The encoder keeps the learner's lr."""

    def check_rules(self) -> None:
        """The predicted spread's bounds in order."""
        if self.min_sigma > self.max_sigma:
            raise ValueError(
                f"method_options.min_sigma={self.min_sigma} must be at most max_sigma={self.max_sigma}"
            )


declare(MethodSpec("dbc", DBCConfig, table_rank=1))
