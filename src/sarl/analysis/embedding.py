"""The 2-D t-SNE embedding of one run's latents, the points of its panel in ``sarl tsne``'s
figure (:func:`sarl.report.tsne.tsne_png` draws them)."""

from __future__ import annotations

import numpy as np


def tsne_embed(latents: np.ndarray, seed: int = 0, perplexity: float = 30.0) -> np.ndarray:
    """2-D t-SNE embedding of ``latents (N, D)`` -> ``(N, 2)`` (sklearn, PCA init, seeded).

    ``perplexity`` is lowered to ``(N - 1) / 3`` for small N (t-SNE needs perplexity < N).
    """
    from sklearn.manifold import TSNE

    x = np.asarray(latents, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 3:
        raise ValueError(f"t-SNE needs latents (N, D) with N >= 3, got shape {x.shape}")
    perp = float(min(perplexity, max(1.0, (x.shape[0] - 1) / 3.0)))
    tsne = TSNE(n_components=2, perplexity=perp, init="pca", random_state=seed, learning_rate="auto")
    return tsne.fit_transform(x).astype(np.float64)
