"""A run's final networks as one small file: ``weights.safetensors`` in its records.

Checkpoints (hundreds of MB with the replay buffer and optimizer state) stay with the run; the
records keep only what evaluation and analysis need: the encoder, actor and critic
``state_dict`` in half precision (float16; integers as they are), with the observation shape,
action dimension and update count in the file's metadata. ``sarl records`` writes it from the
run's newest checkpoint; :func:`load_weights` rebuilds an agent from it, so ``sarl eval`` and
``sarl tsne`` work on a records folder on any machine. At sarl's defaults (84 px, 32 filters,
feature 50, hidden 1024) that is 7.26 M parameters, 14.5 MB: the encoder's and the actor's
61,250 x 50 projections are 3.9 M of them.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from sarl.rundir import WEIGHTS as WEIGHTS  # (the file's name in a run directory or its records)

if TYPE_CHECKING:
    from sarl.agent import SACAgent

#: The agent's modules kept (what acting and encoding read).
MODULES: tuple[str, ...] = ("encoder", "actor", "critic")


def weights_bytes(agent: SACAgent, obs_shape: tuple[int, ...], action_dim: int) -> bytes:
    """The safetensors bytes of ``agent``'s :data:`MODULES` in float16 (deterministic for the
    same weights)."""
    from safetensors.torch import save

    tensors = {}
    for name in MODULES:
        for key, value in getattr(agent, name).state_dict().items():
            t = value.detach().cpu()
            tensors[f"{name}.{key}"] = (t.half() if t.is_floating_point() else t).contiguous()
    meta = {
        "obs_shape": [int(x) for x in obs_shape],
        "action_dim": int(action_dim),
        "num_updates": int(agent.num_updates),
        "dtype": "float16",
    }
    # One metadata key: safetensors writes several in no fixed order, and the bytes must repeat.
    return save(tensors, metadata={"sarl": json.dumps(meta, sort_keys=True)})


def read_metadata(path: str | os.PathLike) -> dict[str, object]:
    """The metadata :func:`weights_bytes` wrote (obs_shape, action_dim, num_updates, dtype)."""
    from safetensors import SafetensorError
    from safetensors.torch import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get("sarl")
    except (SafetensorError, OSError) as e:
        raise ValueError(f"{path} is not a readable safetensors file: {e}") from e
    if raw is None:
        raise ValueError(f"{path} is not a sarl weights file (no 'sarl' metadata)")
    return json.loads(raw)


def load_weights(
    path: str | os.PathLike, build: Callable[[tuple[int, int, int], int], SACAgent], device: torch.device
) -> SACAgent:
    """An agent from a weights file: ``build(obs_shape, action_dim)`` makes it, the kept modules
    are loaded (upcast to each parameter's dtype), the rest stays as built.

    Raises:
        ValueError: the file is not a sarl weights file (its metadata included) or does not fit
            the agent built.
    """
    from safetensors.torch import load_file

    path = Path(path)
    meta = read_metadata(path)
    shape, action_dim, updates = meta.get("obs_shape"), meta.get("action_dim"), meta.get("num_updates", 0)
    if not (
        isinstance(shape, list)
        and len(shape) == 3
        and all(isinstance(x, int) for x in shape)
        and isinstance(action_dim, int)
        and isinstance(updates, int)
    ):
        raise ValueError(
            f"{path} has malformed sarl metadata (obs_shape three ints, action_dim and "
            f"num_updates ints): {meta}"
        )
    tensors = load_file(str(path), device=str(device))
    c, h, w = shape
    agent = build((c, h, w), action_dim)
    for name in MODULES:
        module = getattr(agent, name)
        own = module.state_dict()
        prefix = f"{name}."
        given = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        if set(given) != set(own):
            raise ValueError(
                f"{path} does not fit this run's {name}: keys differ ({sorted(set(given) ^ set(own))[:4]}...)"
            )
        module.load_state_dict({k: given[k].to(own[k].dtype) for k in own})
    agent.num_updates = updates
    return agent
