"""CURL's options (the objective is :mod:`sarl.objectives.curl`)."""

from __future__ import annotations

from dataclasses import dataclass

from ..fields import setting
from .registry import MethodOptions, MethodSpec, declare


@dataclass(frozen=True)
class CURLConfig(MethodOptions):
    """CURL's hyperparameters (CURL's paper and code, MishaLaskin/curl)."""

    weight: float = setting(1.0, at_least=0.0)
    """Multiplier of the contrastive loss in the encoder's total loss (CURL: 1)."""
    lr: float | None = setting(1e-3, above=0.0)
    """Adam learning rate of ``W`` (CURL code: its contrastive optimizer uses ``encoder_lr`` 1e-3);
    ``None`` = the learner's. The encoder itself keeps the learner's lr (see docs/methods/curl.md)."""


declare(MethodSpec("curl", CURLConfig, table_rank=0))
