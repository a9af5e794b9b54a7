"""How background-invariant a learned latent space is: two numbers computed from arrays.

Inputs are the latents of renderings of the same physical states over several backgrounds:
``latents (N, D)``, ``state_ids (N,)`` (which state each rendering shows) and, for the probe,
``targets (N, K)`` true physical states (``env.true_state()``: the task's state observation).

- **Invariance score** = mean Euclidean distance between renderings of the SAME state (over
  different backgrounds) / mean distance between renderings of DIFFERENT states. 0 = the
  background is ignored entirely; ~1 = the background moves a latent as much as changing the
  state does; > 1 = the background dominates. Lower is more invariant. Dividing by the
  different-state distance makes the score scale-free (a latent space shrunk to a point cannot
  score well by shrinking alone).
- **Linear probe R^2**: ridge regression of the standardised true state from the standardised
  latent, cross-validated over folds of states (given ``groups`` = episode ids, of episodes):
  all renderings of a held-out state are held out together, so a test state is never seen
  under another background, and the ridge penalty is chosen by the same folds one level down
  (nested). R^2 of every row's out-of-fold prediction, per state dimension and averaged
  uniformly over them.

:func:`analyse_latents` computes both for one encoder's latents of a set of views
(:class:`Scores`). Definitions are repeated in ``docs/analysis.md``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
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
#: Folds of the probe's cross-validation (fewer when there are fewer hold-out units).
PROBE_FOLDS = 5


def _ridge_fit_predict(x: np.ndarray, y: np.ndarray, x_test: np.ndarray, alpha: float) -> np.ndarray:
    """Ridge regression with an unpenalised intercept, fitted on ``(x, y)``, predicting ``x_test``."""
    xm, ym = x.mean(axis=0), y.mean(axis=0)
    xc = x - xm
    w = np.linalg.solve(xc.T @ xc + alpha * np.eye(x.shape[1]), xc.T @ (y - ym))
    return (x_test - xm) @ w + ym


def _choose_alpha(x: np.ndarray, y: np.ndarray, fold: np.ndarray, alphas: Sequence[float]) -> float:
    """The penalty of ``alphas`` with the least squared error over ``fold``'s folds, each predicted
    by a ridge fitted on the others (the smallest such penalty on a tie). With one fold only, the
    rows' efficient leave-one-out error (``RidgeCV``) decides instead."""
    folds = np.unique(fold)
    if folds.size < 2:
        from sklearn.linear_model import RidgeCV

        return float(RidgeCV(alphas=alphas).fit(x, y).alpha_)
    errors = []
    for a in alphas:
        sse = 0.0
        for f in folds:
            held = fold == f
            sse += float(((_ridge_fit_predict(x[~held], y[~held], x[held], a) - y[held]) ** 2).sum())
        errors.append(sse)
    return float(alphas[int(np.argmin(errors))])


def linear_probe_r2(
    latents: np.ndarray,
    targets: np.ndarray,
    state_ids: np.ndarray,
    groups: np.ndarray | None = None,
    folds: int = PROBE_FOLDS,
    alpha: float | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Cross-validated R^2 of a ridge regression from latent to true physical state.

    The hold-out unit is a group (``groups``, e.g. episode ids, when there are at least 2) or
    else a state id. The units, shuffled with ``seed``, are dealt into ``k = min(folds, units)``
    folds, and each fold's rows are predicted by a ridge fitted on the other folds' rows: latents
    and targets standardised with those rows' mean/std (latent dimensions constant there are
    dropped), the penalty ``alpha`` or, when None, chosen among :data:`PROBE_ALPHAS` the same way
    one level down (nested): each of the other folds held out in turn, the penalty with the least
    squared error over them. So every row is predicted once, by a model that never saw its state
    (nor, with groups, its episode) under any background, with a penalty chosen without it too.
    (Leaving out one row at a time to choose it would not do: a state's other renderings, nearly
    the same latent and the same target, stay in, and the smallest penalty wins.) R^2 is
    ``sklearn.metrics.r2_score`` of all rows' out-of-fold predictions, per target dimension that
    varies and their mean: each dimension's variance is taken over all rows, so a held-out
    episode that barely moves one dimension (a pole left hanging) does not swamp the score, as an
    R^2 on one held-out quarter of the episodes did (-34 on one dimension of a real run).

    Args:
        latents: ``(N, D)`` float.
        targets: ``(N, K)`` float true states (one per rendering; equal across a state's renderings).
        state_ids: ``(N,)`` int.
        groups: ``(N,)`` int or None, coarser hold-out units (episodes).
        folds: the most folds (at least 2).
        alpha: ridge penalty (None: chosen by the nested cross-validation above).
        seed: seed of the fold assignment.

    Returns:
        ``{"r2", "r2_dims", "split", "folds", "rows", "dims", "alpha"}``; ``r2_dims`` holds the
        R^2 of each target dimension that varies, ``r2`` their mean; ``alpha`` is the median of
        the folds' penalties.
    """
    from sklearn.metrics import r2_score

    x = np.asarray(latents, dtype=np.float64)
    y = np.asarray(targets, dtype=np.float64)
    if y.ndim == 1:
        y = y[:, None]
    ids = np.asarray(state_ids)
    if x.shape[0] != y.shape[0] or ids.shape != (x.shape[0],):
        raise ValueError(f"latents {x.shape}, targets {y.shape} and state_ids {ids.shape} must have N rows")
    if folds < 2:
        raise ValueError(f"the linear probe needs at least 2 folds, got folds={folds}")
    split = "state"
    units = ids
    if groups is not None and np.unique(groups).size >= 2:
        units, split = np.asarray(groups), "episode"
    fold, k = _deal_folds(units, folds, seed)
    keep = y.std(axis=0) > 1e-8
    info = {"split": split, "folds": int(k), "rows": int(x.shape[0]), "dims": int(keep.sum())}
    if not keep.any():
        return {"r2": float("nan"), "r2_dims": [], **info, "alpha": float("nan")}
    y = y[:, keep]
    pred, alphas = _out_of_fold(x, y, fold, k, alpha)
    dims = r2_score(y, pred, multioutput="raw_values")
    return {
        "r2": float(np.mean(dims)),
        "r2_dims": [float(v) for v in dims],
        **info,
        "alpha": float(np.median(alphas)) if alphas else float("nan"),
    }


def _deal_folds(units: np.ndarray, folds: int, seed: int) -> tuple[np.ndarray, int]:
    """Each row's fold: the distinct ``units``, shuffled with ``seed``, dealt into ``k = min(folds,
    units)`` folds; returns the rows' folds and ``k``."""
    uniq = np.unique(units)
    if uniq.size < 2:
        raise ValueError("the linear probe needs at least 2 distinct states to hold some out")
    k = min(folds, uniq.size)
    order = np.random.default_rng(seed).permutation(uniq)
    fold_of = dict(zip(order.tolist(), (np.arange(uniq.size) % k).tolist(), strict=True))
    return np.array([fold_of[u] for u in units.tolist()]), int(k)


def _out_of_fold(
    x: np.ndarray, y: np.ndarray, fold: np.ndarray, k: int, alpha: float | None
) -> tuple[np.ndarray, list[float]]:
    """Every row of ``y`` predicted by a ridge fitted on the other folds' rows (standardised with
    their mean/std, constant latent dimensions dropped), its penalty ``alpha`` or chosen one level
    down (:func:`_choose_alpha`); returns the predictions and the folds' penalties."""
    pred = np.empty_like(y)
    alphas = []
    for f in range(k):
        test, train = fold == f, fold != f
        mu, sd = y[train].mean(axis=0), y[train].std(axis=0)
        sd = np.where(sd > 1e-8, sd, 1.0)  # constant on these rows: predicted as that constant
        xmu, xsd = x[train].mean(axis=0), x[train].std(axis=0)
        xkeep = xsd > 1e-8
        if not xkeep.any():
            pred[test] = mu
            continue
        xz = (x[:, xkeep] - xmu[xkeep]) / xsd[xkeep]
        yz = (y[train] - mu) / sd
        a = _choose_alpha(xz[train], yz, fold[train], PROBE_ALPHAS) if alpha is None else float(alpha)
        pred[test] = _ridge_fit_predict(xz[train], yz, xz[test], a) * sd + mu
        alphas.append(a)
    return pred, alphas


def encode_observations(
    encoder: Callable[[Any], Any], obs: np.ndarray, batch_size: int = 256, device: str = "cpu"
) -> np.ndarray:
    """Latents of observations with ``encoder``, without gradients.

    Args:
        encoder: maps ``(B, C, H, W)`` uint8 tensor -> ``(B, D)`` float tensor: an agent's
            :meth:`sarl.agent.SACAgent.encode` (its precision and memory layout, as it acts), or
            a torch module (put in eval mode for the pass).
        obs: ``(N, C, H, W)`` uint8.
        batch_size: rows per forward pass.
        device: where the batches go.

    Returns:
        ``(N, D)`` float32.
    """
    import torch

    out = []
    # A module in training mode is put in eval mode for the pass, and back afterwards.
    module = encoder if isinstance(encoder, torch.nn.Module) and encoder.training else None
    if module is not None:
        module.eval()
    try:
        with torch.no_grad():
            for a in range(0, len(obs), batch_size):
                batch = torch.as_tensor(np.ascontiguousarray(obs[a : a + batch_size]), device=device)
                out.append(encoder(batch).float().cpu().numpy())
    finally:
        if module is not None:
            module.train()
    return np.concatenate(out, axis=0) if out else np.zeros((0, 0), dtype=np.float32)


@dataclass(frozen=True)
class Scores:
    """The invariance score and linear probe of one encoder on one set of views
    (:func:`analyse_latents`).

    Attributes:
        invariance_score: :func:`invariance_score`'s ``score`` (NaN with one rendering per state).
        same_state_distance, different_state_distance: its two mean distances.
        probe_r2: :func:`linear_probe_r2`'s ``r2``.
        probe_r2_dims: its ``r2_dims``.
        probe_split, probe_folds, probe_alpha: its ``split``, ``folds`` and ``alpha``.
    """

    invariance_score: float
    same_state_distance: float
    different_state_distance: float
    probe_r2: float
    probe_r2_dims: list[float]
    probe_split: str
    probe_folds: int
    probe_alpha: float

    def to_dict(self) -> dict[str, Any]:
        """The scores under their names, in this order (the keys of a record's scores)."""
        return {
            "invariance_score": self.invariance_score,
            "same_state_distance": self.same_state_distance,
            "different_state_distance": self.different_state_distance,
            "probe_r2": self.probe_r2,
            "probe_r2_dims": self.probe_r2_dims,
            "probe_split": self.probe_split,
            "probe_folds": self.probe_folds,
            "probe_alpha": self.probe_alpha,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scores:
        """Inverse of :meth:`to_dict` (a NaN written as null reads back as NaN; a record written
        before ``probe_r2_dims`` existed reads with none)."""

        def num(key: str) -> float:
            v = d[key]
            return float("nan") if v is None else float(v)

        return cls(
            invariance_score=num("invariance_score"),
            same_state_distance=num("same_state_distance"),
            different_state_distance=num("different_state_distance"),
            probe_r2=num("probe_r2"),
            probe_r2_dims=[float(v) for v in d.get("probe_r2_dims", [])],
            probe_split=str(d["probe_split"]),
            probe_folds=int(d["probe_folds"]),
            probe_alpha=num("probe_alpha"),
        )


def analyse_latents(
    latents: np.ndarray, state_ids: np.ndarray, true_states: np.ndarray, episodes: np.ndarray, seed: int = 0
) -> Scores:
    """Invariance score and linear probe of one run's latents (rows as from
    :func:`sarl.analysis.collect.render_views`).

    ``true_states`` and ``episodes`` are per STATE (indexed by ``state_ids``).
    """
    inv = invariance_score(latents, state_ids)
    probe = linear_probe_r2(latents, true_states[state_ids], state_ids, groups=episodes[state_ids], seed=seed)
    return Scores(
        invariance_score=inv["score"],
        same_state_distance=inv["same_state_distance"],
        different_state_distance=inv["different_state_distance"],
        probe_r2=probe["r2"],
        probe_r2_dims=probe["r2_dims"],
        probe_split=probe["split"],
        probe_folds=probe["folds"],
        probe_alpha=probe["alpha"],
    )
