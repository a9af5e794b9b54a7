"""The objective registry and the shared objective helpers of ``conftest.py`` themselves."""

from __future__ import annotations

import torch

from conftest import FEAT, OBS, A, B, T, make_batch
from sarl.objectives.base import available_methods, make_objective


def test_registry_lists_every_method():
    assert available_methods() == ["drq", "cresp", "curl", "dbc", "sar"]
    assert make_objective("drq", {}, OBS, A, FEAT) is None


def test_unknown_option_names_the_valid_fields():
    try:
        make_objective("sar", {"num_thetas": 3}, OBS, A, FEAT)
    except ValueError as e:
        assert "num_thetas" in str(e) and "num_theta" in str(e)
    else:  # pragma: no cover
        raise AssertionError("unknown option accepted")


def test_helper_batch_overlapping_windows_share_slots():
    b = make_batch(overlapping=True)
    assert torch.equal(b.seq_obs[0, 1], b.seq_obs[1, 0])
    assert b.seq_index.unique().numel() == B + T - 1
