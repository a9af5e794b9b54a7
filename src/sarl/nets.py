"""Networks of the learner (docs/methods/drq.md): pixel encoder, squashed-Gaussian actor, twin-Q critic.

Device-agnostic: nothing here calls ``.cuda()``; move modules with ``.to(device)``.
"""

from __future__ import annotations

import functools
import math

import torch
import torch.nn.functional as F
from torch import nn


def weight_init(m: nn.Module) -> None:
    """Orthogonal init for Linear/Conv (DrQ / SAC-AE convention), zero biases."""
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight.data)
        if m.bias is not None:
            m.bias.data.fill_(0.0)
    elif isinstance(m, nn.Conv2d):
        gain = nn.init.calculate_gain("relu")
        nn.init.orthogonal_(m.weight.data, gain)
        if m.bias is not None:
            m.bias.data.fill_(0.0)


def conv_output_hw(size: tuple[int, int]) -> tuple[int, int]:
    """Spatial size after the encoder's convs (3x3, strides 2,1,1,1, no padding)."""
    h, w = size
    h, w = (h - 3) // 2 + 1, (w - 3) // 2 + 1
    for _ in range(3):
        h, w = h - 2, w - 2
    return h, w


class Encoder(nn.Module):
    """phi: 4 conv 3x3 (32 filters, strides 2,1,1,1, ReLU) -> Linear -> LayerNorm -> tanh.

    ``forward(obs)``: ``obs`` ``(N, C, H, W)`` uint8 (or float in [0, 255]) -> ``(N, feature_dim)``.
    Works for any H, W (84x84 DMC, 84x420 driving).
    """

    def __init__(self, obs_shape: tuple[int, int, int], feature_dim: int = 50, num_filters: int = 32):
        super().__init__()
        c, h, w = obs_shape
        self.obs_shape = obs_shape
        self.feature_dim = feature_dim
        #: Convert inputs to the channels_last layout (set by the agent's fast path); every caller
        #: of the encoder (critic, objectives, acting) then gets the same fast convolutions.
        self.channels_last = False
        # The ReLU modules define the architecture (and the state_dict keys); the forward pass
        # applies them through _conv_relu, in place or fused with the conv.
        self.convs = nn.Sequential(
            nn.Conv2d(c, num_filters, 3, stride=2),
            nn.ReLU(inplace=True),
            nn.Conv2d(num_filters, num_filters, 3, stride=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(num_filters, num_filters, 3, stride=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(num_filters, num_filters, 3, stride=1),
            nn.ReLU(inplace=True),
        )
        oh, ow = conv_output_hw((h, w))
        self.repr_dim = num_filters * oh * ow
        self.fc = nn.Linear(self.repr_dim, feature_dim)
        self.ln = nn.LayerNorm(feature_dim)
        self.apply(weight_init)

    def conv_maps(self, obs: torch.Tensor) -> torch.Tensor:
        """``(N, C, H, W)`` -> the last conv's ReLU output ``(N, filters, h, w)`` (channels_last
        memory on the fast path)."""
        dev = obs.device.type
        # Under autocast the first conv would cast its input to the low-precision dtype anyway:
        # convert uint8 straight to it. The /255 is folded into the first conv's weight
        # (W/255 * x = W * (x/255); integers 0..255 are exact in bf16). For channels_last, cast
        # first and transpose second: two copies, but ~1.6x faster than one casting transpose.
        dtype = torch.get_autocast_dtype(dev) if torch.is_autocast_enabled(dev) else torch.float32
        x = obs.to(dtype=dtype)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        # No gradient needed (target encoder, acting, action recomputation): on CPU the fast path
        # runs conv and ReLU as one oneDNN op (same numbers, one pass over the output less); in
        # bf16 only where oneDNN computes bf16 (see :func:`onednn_bf16`).
        fused = (
            self.channels_last
            and dev == "cpu"
            and torch.backends.mkldnn.is_available()
            and (dtype == torch.float32 or onednn_bf16())
            and not (
                torch.is_grad_enabled()
                and (obs.requires_grad or any(p.requires_grad for p in self.convs.parameters()))
            )
        )
        convs = [m for m in self.convs if isinstance(m, nn.Conv2d)]
        for i, conv in enumerate(convs):
            weight = conv.weight * (1.0 / 255.0) if i == 0 else conv.weight
            x = _conv_relu(x, weight, conv.bias, conv.stride, fused)
        return x

    def head(self, maps: torch.Tensor) -> torch.Tensor:
        """``(N, filters, h, w)`` conv maps -> ``(N, feature_dim)``: flatten, Linear, LayerNorm, tanh
        (:func:`project`)."""
        return project(maps, self.fc, self.ln)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv_maps(obs))


def project(maps: torch.Tensor, fc: nn.Linear, ln: nn.LayerNorm) -> torch.Tensor:
    """``tanh(ln(fc(flatten(maps))))`` for ``(N, C, h, w)`` conv maps.

    ``fc`` sees the maps in (C, h, w) order. channels_last maps are flattened in their memory
    order (h, w, C), a view, and the weight columns are permuted to match: the same products and
    sums without copying the activations (weight: ~2M values; activations: N x 39,200)."""
    weight = fc.weight
    if maps.is_contiguous(memory_format=torch.channels_last) and not maps.is_contiguous():
        n, c, h, w = maps.shape
        dev = maps.device.type
        if torch.is_autocast_enabled(dev):  # cast before the permute: one weight copy, not two
            weight = weight.to(torch.get_autocast_dtype(dev))
        weight = weight.view(-1, c, h, w).permute(0, 2, 3, 1).reshape(weight.shape[0], -1)
        flat = maps.permute(0, 2, 3, 1).reshape(n, -1)
    else:
        flat = maps.flatten(1)
    return torch.tanh(ln(F.linear(flat, weight, fc.bias)))


class Projection(nn.Module):
    """``(N, C, h, w)`` conv maps -> ``(N, feature_dim)``: Linear, LayerNorm, tanh (the encoder's
    head, as a module of its own: the actor's projection with ``actor_head="own"``)."""

    def __init__(self, repr_dim: int, feature_dim: int):
        super().__init__()
        self.fc = nn.Linear(repr_dim, feature_dim)
        self.ln = nn.LayerNorm(feature_dim)
        self.apply(weight_init)

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        return project(maps, self.fc, self.ln)


@functools.cache
def onednn_bf16() -> bool:
    """Whether oneDNN computes bf16 on this CPU: it needs AVX-512 (BW, VL and DQ) or AVX-NE-CONVERT
    (not, e.g., an AVX2-only AMD EPYC, where its bf16 ops raise). PyTorch's own bf16 convolution,
    which autocast reaches, does without them (tests/test_agent.py runs the bf16 path there)."""
    probe = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    return bool(probe()) if probe is not None else False


def _conv_relu(
    x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, stride: tuple[int, ...], fused: bool
) -> torch.Tensor:
    """``relu(conv2d(x, weight, bias, stride))`` (no padding); ``fused``: as one oneDNN op
    (CPU, no autograd; autocast does not reach it, so weight and bias are cast to ``x``'s dtype)."""
    if fused:
        b = bias.to(x.dtype) if bias is not None else None
        return torch.ops.mkldnn._convolution_pointwise(
            x, weight.to(x.dtype), b, [0, 0], list(stride), [1, 1], 1, "relu", [], ""
        )
    # In place: conv backward needs the conv's input, not its output.
    return F.relu(F.conv2d(x, weight, bias, stride), inplace=True)


def mlp(in_dim: int, hidden: int, out_dim: int, depth: int = 2) -> nn.Sequential:
    """``depth`` hidden ReLU layers of width ``hidden``, then a linear output. The ReLUs are
    in place (a Linear's backward needs its input, not its output)."""
    layers: list[nn.Module] = []
    d = in_dim
    for _ in range(depth):
        layers += [nn.Linear(d, hidden), nn.ReLU(inplace=True)]
        d = hidden
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Tanh-squashed Gaussian policy on encoder features.

    ``trunk``: MLP feature_dim -> 1024 -> 1024 -> 2|A|. ``forward(h) -> (mu, log_std)`` with
    ``log_std`` squashed into ``[log_std_min, log_std_max]`` by tanh (SAC-AE / DrQ convention).

    With ``repr_dim`` the actor owns a :class:`Projection` (``head``) and reads the encoder's conv
    maps ``(N, C, h, w)`` instead of its features: ``trunk(head(maps))`` (DrQ, SAC-AE and the
    SAR authors' code give the actor its own Linear + LayerNorm on the shared convolutions).
    """

    def __init__(
        self,
        feature_dim: int,
        action_dim: int,
        hidden_dim: int = 1024,
        log_std_min: float = -5.0,
        log_std_max: float = 2.0,
        repr_dim: int | None = None,
    ):
        super().__init__()
        self.action_dim = action_dim
        self.log_std_min = log_std_min
        self.log_std_max = log_std_max
        self.head = Projection(repr_dim, feature_dim) if repr_dim is not None else None
        self.trunk = mlp(feature_dim, hidden_dim, 2 * action_dim)
        self.apply(weight_init)

    @property
    def reads_maps(self) -> bool:
        """True when the actor reads conv maps (it has its own projection)."""
        return self.head is not None

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.head is not None:
            h = self.head(h)
        mu, log_std = self.trunk(h).chunk(2, dim=-1)
        log_std = torch.tanh(log_std)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (log_std + 1)
        return mu, log_std

    def sample(
        self, h: torch.Tensor, deterministic: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns ``(action, log_prob, mean_action)``: ``(N, A)``, ``(N, 1)``, ``(N, A)``.

        ``action = tanh(mu + std * eps)``; ``log_prob`` includes the tanh change of variables.
        With ``deterministic`` the action is ``tanh(mu)`` and ``log_prob`` is that of ``mu``.
        """
        mu, log_std = self(h)
        std = log_std.exp()
        noise = torch.zeros_like(mu) if deterministic else torch.randn_like(mu)
        pre = mu + noise * std
        log_prob = (-0.5 * noise.pow(2) - log_std).sum(-1, keepdim=True)
        log_prob = log_prob - 0.5 * math.log(2 * math.pi) * self.action_dim
        action = torch.tanh(pre)
        # log(1 - tanh(x)^2) computed stably: 2 * (log 2 - x - softplus(-2x)).
        log_prob = log_prob - (2 * (math.log(2) - pre - F.softplus(-2 * pre))).sum(-1, keepdim=True)
        return action, log_prob, torch.tanh(mu)


class Critic(nn.Module):
    """Two Q heads, each MLP (feature_dim + |A|) -> 1024 -> 1024 -> 1.

    ``forward(h, a) -> (q1, q2)``, each ``(N, 1)``. The encoder is NOT part of the critic: the
    agent owns one encoder shared by actor and critic.
    """

    def __init__(self, feature_dim: int, action_dim: int, hidden_dim: int = 1024):
        super().__init__()
        self.q1 = mlp(feature_dim + action_dim, hidden_dim, 1)
        self.q2 = mlp(feature_dim + action_dim, hidden_dim, 1)
        self.apply(weight_init)

    def forward(self, h: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([h, a], dim=-1)
        return self.q1(x), self.q2(x)
