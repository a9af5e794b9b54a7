"""The optimizer every sarl learner and objective uses: Adam, fused where PyTorch can fuse it."""

from __future__ import annotations

from collections.abc import Iterable

import torch


def adam(
    params: Iterable[torch.nn.Parameter], lr: float, betas: tuple[float, float] = (0.9, 0.999)
) -> torch.optim.Adam:
    """``torch.optim.Adam(params, lr, betas)``, with ``fused=True`` when every parameter is a
    floating-point tensor on CPU or CUDA (one kernel over all tensors instead of a chain of
    element-wise ops per step: ~6x faster on this project's CPU for the learner's ~5M critic
    parameters). Same algorithm and hyperparameters; results differ from the unfused step only by
    float rounding (within 1e-6 after 20 steps, tests/test_agent.py)."""
    params = list(params)
    fused = bool(params) and all(p.device.type in ("cpu", "cuda") and p.is_floating_point() for p in params)
    return torch.optim.Adam(params, lr=lr, betas=betas, fused=fused or None)
