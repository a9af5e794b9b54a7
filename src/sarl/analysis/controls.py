"""The known-answer controls of ``sarl tsne --controls`` (docs/analysis.md, "Does the measure
measure?"): encoders and inputs whose invariance score and probe are known before they are
measured, against which a run's numbers are read.

* ``random``: a freshly initialised encoder of the first run's config.
* ``masked``: every encoder on the same views with every pixel where a background can show set
  to one grey (:func:`masked_views`): invariance ~0 by construction.
* ``clean``: every encoder on the states rendered without a background: the probe only.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sarl.analysis.collect import Views
from sarl.analysis.invariance import Scores, analyse_latents, encode_observations
from sarl.config import TrainConfig

#: The known-answer controls of ``--controls`` (docs/analysis.md, "Does the measure measure?").
CONTROLS: tuple[str, ...] = ("random", "masked", "clean")

#: The grey that ``masked`` puts on every pixel where a background can show.
MASK_VALUE = 128


def masked_views(obs: np.ndarray, state_ids: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """``obs`` (rows as from :func:`~sarl.analysis.collect.render_views`) with every pixel where
    a background can show set to :data:`MASK_VALUE`: ``masks[state, frame]`` (per frame of each
    state's stack: from :func:`~sarl.analysis.collect.control_inputs`) on all three channels of
    that frame. The renderings of one state are then the same image: an input
    background-invariant by construction."""
    n, c, h, w = obs.shape
    frames = c // 3
    out = obs.copy().reshape(n, frames, 3, h, w)
    m = np.broadcast_to(masks[state_ids][:, :, None], out.shape)
    out[m] = MASK_VALUE
    return out.reshape(n, c, h, w)


@dataclass(frozen=True)
class ControlAnalysis:
    """One control's row: an encoder on one input.

    Attributes:
        encoder: ``<method> seed <N>`` of a run's encoder, or ``random``.
        run_dir: the run's directory (None: the random encoder).
        input: ``unseen`` (the views), ``masked`` or ``clean``.
        scores: its invariance score and probe.
    """

    encoder: str
    run_dir: str | None
    input: str
    scores: Scores

    def to_dict(self) -> dict[str, Any]:
        """The row as ``<out>.json``'s ``controls`` holds it."""
        return {
            "encoder": self.encoder,
            "run_dir": self.run_dir,
            "input": self.input,
            **self.scores.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ControlAnalysis:
        """Inverse of :meth:`to_dict`."""
        return cls(str(d["encoder"]), d["run_dir"], str(d["input"]), Scores.from_dict(d))


def measure_controls(
    controls: Sequence[str],
    loaded: Sequence[tuple[Path, Any, TrainConfig]],
    views: Views,
    seed: int = 0,
    device: str = "cpu",
) -> list[ControlAnalysis]:
    """The ``controls`` rows: each encoder (the ``loaded`` runs' ``(run_dir, agent, config)``,
    and a random one with ``random``) on each input (the unseen views, and the masked and clean
    ones when asked), but the runs' own encoders on the unseen views (their results)."""
    import torch

    from sarl.build import build_agent

    states, obs, sid, extras = views.states, views.obs, views.state_ids, views.control_inputs
    inputs: dict[str, tuple[np.ndarray, np.ndarray]] = {"unseen": (obs, sid)}
    if "masks" in extras:
        inputs["masked"] = (masked_views(obs, sid, extras["masks"]), sid)
    if "clean" in extras:
        inputs["clean"] = (extras["clean"], np.arange(len(states.stacks)))
    # (label, run directory (None: the random encoder), encoder)
    encoders: list[tuple[str, str | None, Callable[[Any], Any]]] = [
        (f"{cfg.method} seed {cfg.seed}", str(d), agent.encode) for d, agent, cfg in loaded
    ]
    if "random" in controls:
        _, first, cfg = loaded[0]
        torch.manual_seed(seed)
        fresh = build_agent(cfg, first.obs_shape, first.action_dim, torch.device(device))
        encoders.append(("random", None, fresh.encode))
    rows = []
    for label, run_dir, encoder in encoders:
        for name, (rows_in, ids) in inputs.items():
            if name == "unseen" and run_dir is not None:
                continue  # a run's own result
            latents = encode_observations(encoder, rows_in, device=device)
            res = analyse_latents(latents, ids, states.true_states, states.episodes, seed=seed)
            rows.append(ControlAnalysis(label, run_dir, name, res))
    return rows
