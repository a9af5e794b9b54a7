"""Objectives that need T-step windows refuse transition batches with a clear message."""

from __future__ import annotations

import pytest
import torch

from sarl.objectives.base import make_objective
from sarl.replay import Batch


def _transitions(b: int = 4) -> Batch:
    return Batch(
        obs=torch.zeros(b, 9, 16, 16, dtype=torch.uint8),
        action=torch.zeros(b, 2),
        reward=torch.zeros(b),
        not_done=torch.ones(b),
        next_obs=torch.zeros(b, 9, 16, 16, dtype=torch.uint8),
        index=torch.arange(b),
    )


@pytest.mark.parametrize("method", ["sar", "cresp"])
def test_window_objectives_reject_transition_batches(method):
    obj = make_objective(method, {}, (9, 16, 16), 2, 50)
    msg = r"needs T-step windows: sample with replay.sample_sequences\(B, 5\)"
    with pytest.raises(ValueError, match=msg):
        obj.loss(_transitions(), None)  # the check comes before anything reads the context


def test_window_length_mismatch_is_named():
    obj = make_objective("sar", {}, (9, 16, 16), 2, 50)
    b = _transitions()
    b.seq_obs = torch.zeros(4, 3, 9, 16, 16, dtype=torch.uint8)
    b.seq_reward = torch.zeros(4, 3)
    with pytest.raises(ValueError, match="expects windows of T=5 steps, got 3"):
        obj.loss(b, None)
