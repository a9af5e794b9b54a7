"""Synthetic views and hand-made encoders whose invariance score and probe are known
(tests/analysis/, tests/report/test_report_tsne.py).

Synthetic observations: a white 4x4 square at the state's position drawn over one of several
noise backgrounds (values <= 200, so never white, and never in the top-left corner). Two
hand-made encoders: one reads only the square (ignores the background), one reads only the
corner (only the background).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

SIZE = 32


class SquareEncoder(nn.Module):
    """Centroid of the white pixels: ignores the background by construction."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        white = (obs == 255).all(dim=1).float()  # (N, H, W)
        ys, xs = torch.meshgrid(
            torch.arange(SIZE, dtype=torch.float32), torch.arange(SIZE, dtype=torch.float32), indexing="ij"
        )
        n = white.sum(dim=(1, 2))
        return torch.stack([(white * xs).sum(dim=(1, 2)) / n, (white * ys).sum(dim=(1, 2)) / n], dim=1) / SIZE


class CornerEncoder(nn.Module):
    """Mean colour of the top-left 6x6 corner, where the square never is: reads only the background."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs[:, :, :6, :6].float().mean(dim=(2, 3)) / 255.0


def synthetic(num_states: int = 40, num_backgrounds: int = 3, seed: int = 0):
    """``(obs (N, 3, S, S) uint8, state_ids, bg_ids, positions (num_states, 2))``, state-major rows."""
    rng = np.random.default_rng(seed)
    backgrounds = rng.integers(0, 201, size=(num_backgrounds, 3, SIZE, SIZE), dtype=np.uint8)
    positions = rng.integers(8, SIZE - 4, size=(num_states, 2))
    obs, sid, bid = [], [], []
    for i, (x, y) in enumerate(positions):
        for b in range(num_backgrounds):
            img = backgrounds[b].copy()
            img[:, y : y + 4, x : x + 4] = 255
            obs.append(img)
            sid.append(i)
            bid.append(b)
    return np.stack(obs), np.array(sid), np.array(bid), positions.astype(np.float64)
