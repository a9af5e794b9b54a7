"""The t-SNE embedding of a run's latents (sarl.analysis.embedding)."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.views import CornerEncoder, synthetic
from sarl.analysis.embedding import tsne_embed
from sarl.analysis.invariance import encode_observations


def test_tsne_embeds_every_view_in_two_dimensions_seeded():
    obs, sid, bid, _ = synthetic(num_states=12, num_backgrounds=2)
    lat = encode_observations(CornerEncoder(), obs)
    emb = tsne_embed(lat, seed=0, perplexity=5)
    assert emb.shape == (24, 2) and np.isfinite(emb).all()
    np.testing.assert_allclose(emb, tsne_embed(lat, seed=0, perplexity=5))  # seeded
    # the corner encoder sees only the background: its two backgrounds lie apart in the map
    a, b = emb[bid == 0].mean(axis=0), emb[bid == 1].mean(axis=0)
    spread = max(emb[bid == 0].std(axis=0).max(), emb[bid == 1].std(axis=0).max())
    assert np.linalg.norm(a - b) > spread
    with pytest.raises(ValueError, match="N >= 3"):
        tsne_embed(lat[:2])
