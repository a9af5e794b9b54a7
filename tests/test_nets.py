"""sarl.nets on fixed inputs: output shapes and dtypes, the encoder's /255 and its channels_last
path against the layers written out, the actor's log-std bounds and log-probability, the critic's
two heads, and which parameters each network's output reaches."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch.distributions import Normal, TransformedDistribution
from torch.distributions.transforms import TanhTransform

from sarl.nets import Actor, Critic, Encoder, conv_output_hw

OBS = (9, 20, 24)  # 3 stacked RGB frames, not square: height and width kept apart


def _obs(n: int = 3, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (n, *OBS), dtype=torch.uint8, generator=g)


def _encoder(seed: int = 0) -> Encoder:
    torch.manual_seed(seed)
    return Encoder(OBS, feature_dim=8, num_filters=4)


def _by_hand(enc: Encoder, obs: torch.Tensor) -> torch.Tensor:
    """The encoder's layers written out: obs / 255, four conv + ReLU, flatten, Linear, LayerNorm,
    tanh."""
    x = obs.float() / 255.0
    for conv in enc.convs[0::2]:
        x = torch.relu(F.conv2d(x, conv.weight, conv.bias, conv.stride))
    x = F.linear(x.flatten(1), enc.fc.weight, enc.fc.bias)
    return torch.tanh(F.layer_norm(x, (enc.feature_dim,), enc.ln.weight, enc.ln.bias))


def test_conv_output_size_of_the_frame_sizes_in_use():
    assert conv_output_hw((84, 84)) == (35, 35)  # DMC
    assert conv_output_hw((48, 48)) == (17, 17)  # the test runs
    assert conv_output_hw((84, 420)) == (35, 203)  # the driving stand-in's five cameras
    assert conv_output_hw(OBS[1:]) == (3, 5)
    assert _encoder().repr_dim == 4 * 3 * 5


def test_encoder_shapes_dtypes_and_the_division_by_255():
    enc, obs = _encoder(), _obs()
    maps = enc.conv_maps(obs)
    assert maps.shape == (3, 4, 3, 5) and maps.dtype == torch.float32 and bool((maps >= 0).all())
    h = enc(obs)
    assert h.shape == (3, 8) and h.dtype == torch.float32
    torch.testing.assert_close(h, _by_hand(enc, obs), rtol=0, atol=1e-5)
    # float input in [0, 255] reads as the same image; an input already divided by 255 does not
    torch.testing.assert_close(enc(obs.float()), h, rtol=0, atol=1e-6)
    assert float((enc(obs.float() / 255.0) - h).abs().max()) > 1e-2


def test_channels_last_and_the_no_grad_path_give_the_same_features():
    enc, obs = _encoder(), _obs()
    want = _by_hand(enc, obs)
    enc.channels_last = True
    with torch.no_grad():  # on a CPU with oneDNN: conv and ReLU fused
        fast = enc(obs)
    torch.testing.assert_close(fast, want, rtol=0, atol=1e-5)
    maps = enc.conv_maps(obs)
    assert maps.is_contiguous(memory_format=torch.channels_last) and not maps.is_contiguous()
    torch.testing.assert_close(enc.head(maps), want, rtol=0, atol=1e-5)


def test_actor_log_std_lies_in_its_bounds_and_the_deterministic_log_prob_by_hand():
    torch.manual_seed(0)
    actor = Actor(8, 2, hidden_dim=16)
    last = actor.trunk[-1]
    with torch.no_grad():  # output (mu, mu, pre-log-std, pre-log-std) = (0, 0, +100, -100)
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, 0.0, 100.0, -100.0]))
    mu, log_std = actor(torch.randn(3, 8))
    assert mu.shape == log_std.shape == (3, 2)
    torch.testing.assert_close(log_std, torch.tensor([[2.0, -5.0]] * 3))  # log_std_max, log_std_min
    action, log_prob, mean = actor.sample(torch.randn(3, 8), deterministic=True)
    assert action.shape == mean.shape == (3, 2) and log_prob.shape == (3, 1)
    torch.testing.assert_close(action, torch.zeros(3, 2))
    # Gaussian at its mean: -sum(log_std) - |A|/2 log(2 pi); tanh'(0) = 1 adds nothing
    torch.testing.assert_close(log_prob, torch.full((3, 1), 3.0 - math.log(2 * math.pi)))


def test_actor_log_prob_is_the_tanh_squashed_gaussians():
    torch.manual_seed(1)
    actor = Actor(8, 3, hidden_dim=16)
    h = torch.randn(5, 8)
    torch.manual_seed(2)
    action, log_prob, mean = actor.sample(h)
    mu, log_std = actor(h)
    assert bool((action.abs() < 1).all())
    torch.testing.assert_close(mean, torch.tanh(mu))
    dist = TransformedDistribution(Normal(mu, log_std.exp()), TanhTransform())
    torch.testing.assert_close(log_prob, dist.log_prob(action).sum(-1, keepdim=True), rtol=0, atol=1e-4)
    # the noise is torch's draw after the seed: the same seed, the same action
    torch.manual_seed(2)
    torch.testing.assert_close(actor.sample(h)[0], action, rtol=0, atol=0)


def test_critic_has_two_independent_heads_on_features_and_action():
    torch.manual_seed(0)
    critic = Critic(8, 2, hidden_dim=16)
    h, a = torch.randn(4, 8), torch.rand(4, 2) * 2 - 1
    q1, q2 = critic(h, a)
    assert q1.shape == q2.shape == (4, 1)
    torch.testing.assert_close(q1, critic.q1(torch.cat([h, a], -1)))
    assert float((q1 - q2).abs().max()) > 1e-3  # two initialisations, not one head twice
    q1.sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in critic.q1.parameters())
    assert all(p.grad is None for p in critic.q2.parameters())


def test_gradients_reach_the_encoder_and_the_actors_own_projection_only_where_they_should():
    enc, obs = _encoder(), _obs()
    enc(obs).pow(2).sum().backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    enc.zero_grad(set_to_none=True)
    # The actor with its own projection reads detached conv maps: its head and trunk learn, the
    # encoder does not.
    torch.manual_seed(3)
    actor = Actor(8, 2, hidden_dim=16, repr_dim=enc.repr_dim)
    assert actor.reads_maps
    mu, _ = actor(enc.conv_maps(obs).detach())
    mu.sum().backward()
    for name, p in actor.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert all(p.grad is None for p in enc.parameters())
