"""DrQ's random shift as one batched op on uint8 (docs/methods/drq.md).

Replicate-pad by ``pad`` then crop back to the original size at a random integer offset per
sample. Implemented as a clamped-index gather instead of materialising the padded tensor or
calling ``grid_sample`` (same result for integer shifts; ~3 ms vs ~66 ms per 256-batch on CPU).
Works for any H, W (84x84 DMC, 84x420 driving).
"""

from __future__ import annotations

import torch


def random_shift(
    x: torch.Tensor,
    pad: int = 4,
    generator: torch.Generator | None = None,
    shifts: torch.Tensor | None = None,
) -> torch.Tensor:
    """Randomly shift each image of ``x`` by up to ``pad`` pixels, replicating the border.

    Args:
        x: ``(N, C, H, W)`` any dtype (uint8 in the learner).
        pad: maximum shift in pixels (DrQ: 4, i.e. pad 4 then random-crop back).
        generator: optional torch generator for the offsets.
        shifts: optional explicit ``(N, 2)`` int64 offsets ``(dy, dx)`` in ``[-pad, pad]`` (tests).

    Returns:
        ``(N, C, H, W)`` same dtype: ``out[n, c, i, j] = x[n, c, clip(i + dy_n), clip(j + dx_n)]``,
        in ``x``'s memory format: a channels_last ``x`` (the learner's fast path) is shifted as
        rows of ``C`` values per pixel (one ``index_select``) and the result stays channels_last,
        so the encoder's cast to bf16 needs no transpose.
    """
    n, c, h, w = x.shape
    if pad == 0:
        return x
    if shifts is None:
        shifts = torch.randint(-pad, pad + 1, (n, 2), device=x.device, generator=generator)
    rows = (torch.arange(h, device=x.device)[None, :] + shifts[:, :1]).clamp_(0, h - 1)  # (N, H)
    cols = (torch.arange(w, device=x.device)[None, :] + shifts[:, 1:]).clamp_(0, w - 1)  # (N, W)
    # One gather over the flattened image with a per-sample (H*W) source index, broadcast over
    # channels (an expanded view, not a copy): ~2.5x faster than a row gather then a column gather.
    flat = (rows[:, :, None] * w + cols[:, None, :]).view(n, 1, h * w)
    if c > 1 and not x.is_contiguous() and x.is_contiguous(memory_format=torch.channels_last):
        src = (flat.view(n, h * w) + torch.arange(n, device=x.device)[:, None] * (h * w)).view(-1)
        pixels = x.permute(0, 2, 3, 1).reshape(n * h * w, c)  # a view: (pixel, channel) rows
        return pixels.index_select(0, src).view(n, h, w, c).permute(0, 3, 1, 2)
    return x.reshape(n, c, h * w).gather(2, flat.expand(n, c, h * w)).view(n, c, h, w)
