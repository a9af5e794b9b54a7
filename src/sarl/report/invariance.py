"""How background-invariant a learned latent space is: two numbers computed from arrays.

Inputs are the latents of renderings of the same physical states over several backgrounds:
``latents (N, D)``, ``state_ids (N,)`` (which state each rendering shows) and, for the probe,
``targets (N, K)`` true physical states (``env.true_state()``: qpos, qvel).

- **Invariance score** = mean Euclidean distance between renderings of the SAME state (over
  different backgrounds) / mean distance between renderings of DIFFERENT states. 0 = the
  background is ignored entirely; ~1 = the background moves a latent as much as changing the
  state does; > 1 = the background dominates. Lower is more invariant. Dividing by the
  different-state distance makes the score scale-free (a latent space shrunk to a point cannot
  score well by shrinking alone).
- **Linear probe R^2**: ridge regression of the standardised true state from the standardised latent, fitted
  on some states and scored (R^2, averaged uniformly over the state's dimensions) on held-out
  ones; all renderings of a held-out state (and, given ``groups`` = episode ids, all states of a
  held-out episode) are held out together, so a test state is never seen under another background.

Definitions are repeated in ``docs/analysis.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def _pair_means(
    latents: np.ndarray, state_ids: np.ndarray, chunk: int = 1024
) -> tuple[float, float, int, int]:
    """Mean distance of same-state and different-state pairs (i < j), in row chunks (O(N * chunk) memory)."""
    x = np.asarray(latents, dtype=np.float64)
    ids = np.asarray(state_ids)
    n = x.shape[0]
    sq = np.einsum("ij,ij->i", x, x)
    same_sum = diff_sum = 0.0
    same_n = diff_n = 0
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        d2 = sq[a:b, None] + sq[None, :] - 2.0 * x[a:b] @ x.T
        d = np.sqrt(np.maximum(d2, 0.0))
        upper = np.arange(a, b)[:, None] < np.arange(n)[None, :]  # each pair once, no diagonal
        same = (ids[a:b, None] == ids[None, :]) & upper
        diff = (ids[a:b, None] != ids[None, :]) & upper
        same_sum += float(d[same].sum())
        diff_sum += float(d[diff].sum())
        same_n += int(same.sum())
        diff_n += int(diff.sum())
    same_mean = same_sum / same_n if same_n else float("nan")
    diff_mean = diff_sum / diff_n if diff_n else float("nan")
    return same_mean, diff_mean, same_n, diff_n


def invariance_score(latents: np.ndarray, state_ids: np.ndarray) -> dict[str, float]:
    """Background-invariance score of latents (lower = more invariant).

    Args:
        latents: ``(N, D)`` float, one row per rendering.
        state_ids: ``(N,)`` int, the physical state each rendering shows; a state appears under
            several backgrounds.

    Returns:
        ``{"score", "same_state_distance", "different_state_distance", "same_pairs",
        "different_pairs"}``; ``score`` = same / different mean distance (NaN if either pair set is
        empty or all latents coincide).

    Raises:
        ValueError: shapes disagree.
    """
    x = np.asarray(latents, dtype=np.float64)
    ids = np.asarray(state_ids)
    if x.ndim != 2 or ids.shape != (x.shape[0],):
        raise ValueError(f"latents must be (N, D) and state_ids (N,), got {x.shape} and {ids.shape}")
    same, diff, same_n, diff_n = _pair_means(x, ids)
    score = same / diff if same_n and diff_n and diff > 0 else float("nan")
    return {
        "score": float(score),
        "same_state_distance": same,
        "different_state_distance": diff,
        "same_pairs": same_n,
        "different_pairs": diff_n,
    }


#: Ridge penalties the probe chooses from (on standardised latents) when ``alpha`` is None.
PROBE_ALPHAS: tuple[float, ...] = tuple(float(a) for a in np.logspace(-3, 3, 13))


def linear_probe_r2(
    latents: np.ndarray,
    targets: np.ndarray,
    state_ids: np.ndarray,
    groups: np.ndarray | None = None,
    test_fraction: float = 0.25,
    alpha: float | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Held-out R^2 of a ridge regression from latent to true physical state.

    The split unit is a group (``groups``, e.g. episode ids, when there are at least 2) or else a
    state id: ``ceil(test_fraction * units)`` units, drawn with ``seed``, form the test set. Latents
    and targets are standardised with the training rows' mean/std; dimensions constant on the
    training rows (e.g. a fixed joint, a dead latent unit) are dropped. The ridge penalty is
    ``alpha``, or, when None, chosen among :data:`PROBE_ALPHAS` by efficient leave-one-out on the
    training rows (``RidgeCV``). R^2 is ``sklearn.metrics.r2_score`` averaged uniformly over the
    remaining target dimensions.

    Args:
        latents: ``(N, D)`` float.
        targets: ``(N, K)`` float true states (one per rendering; equal across a state's renderings).
        state_ids: ``(N,)`` int.
        groups: ``(N,)`` int or None, coarser hold-out units (episodes).
        test_fraction: share of units held out.
        alpha: ridge penalty (None: cross-validated).
        seed: seed of the split.

    Returns:
        ``{"r2", "split", "train_rows", "test_rows", "dims", "alpha"}``.
    """
    from sklearn.linear_model import Ridge, RidgeCV
    from sklearn.metrics import r2_score

    x = np.asarray(latents, dtype=np.float64)
    y = np.asarray(targets, dtype=np.float64)
    if y.ndim == 1:
        y = y[:, None]
    ids = np.asarray(state_ids)
    if x.shape[0] != y.shape[0] or ids.shape != (x.shape[0],):
        raise ValueError(f"latents {x.shape}, targets {y.shape} and state_ids {ids.shape} must have N rows")
    split = "state"
    units = ids
    if groups is not None and np.unique(groups).size >= 2:
        units, split = np.asarray(groups), "episode"
    uniq = np.unique(units)
    if uniq.size < 2:
        raise ValueError("the linear probe needs at least 2 distinct states to hold some out")
    rng = np.random.default_rng(seed)
    n_test = min(uniq.size - 1, max(1, int(np.ceil(test_fraction * uniq.size))))
    test_units = rng.choice(uniq, size=n_test, replace=False)
    test = np.isin(units, test_units)
    train = ~test
    info = {"split": split, "train_rows": int(train.sum()), "test_rows": int(test.sum())}
    mu, sd = y[train].mean(axis=0), y[train].std(axis=0)
    keep = sd > 1e-8
    xmu, xsd = x[train].mean(axis=0), x[train].std(axis=0)
    xkeep = xsd > 1e-8
    if not keep.any() or not xkeep.any():
        return {"r2": float("nan"), **info, "dims": int(keep.sum()), "alpha": float("nan")}
    yz = (y[:, keep] - mu[keep]) / sd[keep]
    xz = (x[:, xkeep] - xmu[xkeep]) / xsd[xkeep]
    model = (RidgeCV(alphas=PROBE_ALPHAS) if alpha is None else Ridge(alpha=alpha)).fit(xz[train], yz[train])
    r2 = r2_score(yz[test], model.predict(xz[test]), multioutput="uniform_average")
    chosen = float(model.alpha_) if alpha is None else float(alpha)
    return {"r2": float(r2), **info, "dims": int(keep.sum()), "alpha": chosen}


def encode_observations(
    encoder: Callable[[Any], Any], obs: np.ndarray, batch_size: int = 256, device: str = "cpu"
) -> np.ndarray:
    """Latents of observations with ``encoder`` (a torch module), without gradients.

    Args:
        encoder: maps ``(B, C, H, W)`` uint8 tensor -> ``(B, D)`` float tensor.
        obs: ``(N, C, H, W)`` uint8.
        batch_size: rows per forward pass.
        device: where the batches go.

    Returns:
        ``(N, D)`` float32.
    """
    import torch

    out = []
    was_training = getattr(encoder, "training", None)
    if was_training:
        encoder.eval()
    try:
        with torch.no_grad():
            for a in range(0, len(obs), batch_size):
                batch = torch.as_tensor(np.ascontiguousarray(obs[a : a + batch_size]), device=device)
                out.append(encoder(batch).float().cpu().numpy())
    finally:
        if was_training:
            encoder.train()
    return np.concatenate(out, axis=0) if out else np.zeros((0, 0), dtype=np.float32)
