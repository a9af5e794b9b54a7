"""Building and loading agents: the agent a config describes (:func:`build_agent`), and the
agent of a run directory, from its checkpoint or its records' final weights (:func:`load_agent`)."""

from __future__ import annotations

import os
from typing import Literal

import torch

from sarl import rundir
from sarl.agent import SACAgent, resolve_device
from sarl.checkpoint import CheckpointStore
from sarl.config import TrainConfig
from sarl.objectives.base import make_objective


def build_agent(
    cfg: TrainConfig, obs_shape: tuple[int, int, int], action_dim: int, device: torch.device
) -> SACAgent:
    """The agent for ``cfg`` with the method's objective and its agent overrides applied.

    A method's overrides (e.g. SAR ``updates_per_step=2``: two updates per step) apply unless the user set
    that field away from the default explicitly.
    """
    objective = make_objective(
        cfg.method, dict(cfg.method_options), obs_shape, action_dim, cfg.agent.feature_dim
    )
    return SACAgent(obs_shape, action_dim, cfg.agent, objective, device)


def load_agent(
    run_dir: str | os.PathLike,
    device: str = "cpu",
    prefer: Literal["auto", "checkpoint", "weights"] | int = "auto",
) -> tuple[SACAgent, TrainConfig]:
    """The agent of ``run_dir`` and the run's config (for eval and analysis).

    ``prefer``: ``auto``, the newest usable checkpoint when the run has one, else the final
    weights its records keep (:data:`sarl.weights.WEIGHTS`, float16: a records folder works on
    its own); ``checkpoint``, the newest usable checkpoint; ``weights``, the weights file; an
    int, the checkpoint at that agent step.

    Raises:
        FileNotFoundError: what ``prefer`` asks for is not there.
        sarl.checkpoint.CheckpointError: no usable checkpoint (or none at that step).
    """
    from sarl.weights import WEIGHTS, load_weights

    rd = rundir.RunDir(run_dir)
    cfg = rd.read_config()
    dev = resolve_device(device)
    store = CheckpointStore(rd.checkpoints)
    weights = rd.path / WEIGHTS
    use_weights = prefer == "weights" or (prefer == "auto" and not store.has_checkpoint())
    if use_weights:
        if not weights.is_file():
            raise FileNotFoundError(
                f"{rd.path} has no {'checkpoint and no ' if prefer == 'auto' else ''}{WEIGHTS}: "
                f"nothing to load (sarl records writes {WEIGHTS} into a run's records from its checkpoint)"
            )
        agent = load_weights(weights, lambda shape, adim: build_agent(cfg, shape, adim, dev), dev)
    else:
        if isinstance(prefer, int):
            state = store.state_at(prefer, map_location=dev)
        else:
            state = store.latest_state(map_location=dev)
        agent = build_agent(cfg, tuple(state["obs_shape"]), int(state["action_dim"]), dev)
        agent.load_full_state_dict(state["agent"])
    agent.eval()
    return agent, cfg
