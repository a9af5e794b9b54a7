"""Checkpoints: state_dicts + counters + RNG states, never a pickled agent.

``checkpoints/latest.pt`` loads with ``torch.load(path, weights_only=True)``; the replay buffer
sits beside it as ``replay.safetensors``. Both are written to a temporary name and renamed, so a
crash mid-write leaves the previous checkpoint intact.
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import torch

CHECKPOINT_NAME = "latest.pt"
REPLAY_NAME = "replay.safetensors"
FORMAT_VERSION = 1


def rng_state() -> dict[str, Any]:
    """Global RNG states of torch (CPU and CUDA) and Python's ``random``.

    sarl draws numpy randomness only from its own seeded ``np.random.Generator`` objects (replay
    sampling, environments), which are saved with their owners, not from numpy's global RNG.
    """
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "python": _python_state_to_list(random.getstate()),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`rng_state`."""
    torch.set_rng_state(state["torch"])
    random.setstate(_python_state_from_list(state["python"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _python_state_to_list(s: tuple) -> list:
    version, internal, gauss = s
    return [version, list(internal), gauss]


def _python_state_from_list(s: list) -> tuple:
    version, internal, gauss = s
    return (version, tuple(internal), gauss)


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    """Write ``payload`` (tensors, dicts, lists, numbers, strings) to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format_version": FORMAT_VERSION, **payload}, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; clear errors for missing or corrupt files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises several types for truncated / foreign files
        raise ValueError(
            f"checkpoint {path} is corrupt or not a sarl checkpoint ({type(e).__name__}: {e})"
        ) from e
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"checkpoint {path} is not a sarl checkpoint of format {FORMAT_VERSION}")
    return state
