"""The learner against DrQ's update written out by hand (docs/methods/drq.md, "Checked against
DrQ's code").

The reference below is DrQ's algorithm in DrQ's own structure, written for this test from the
DrQ paper's equations and the order of its released code: an actor and a critic that each hold an
encoder, the actor's convolutions tied to the critic's, a critic target that is a copy of the
whole critic, two separate policy samples for the two augmented next observations, the critic
loss summed over both augmentations, the actor re-encoding the observation after the critic step
and detaching the conv output, one soft-update rate for the whole critic, and torch.distributions
for the log-probability. sarl's learner is a different program for the same algorithm (one
encoder module, batched passes, a fused Adam, its own log-probability); given the same weights,
batch, augmentations and policy noise, both must end with the same parameters.
"""

from __future__ import annotations

import copy
import dataclasses

import pytest
import torch
import torch.nn.functional as F
from torch import nn
from torch.distributions import Normal
from torch.distributions.transforms import TanhTransform

from sarl.agent import SACAgent
from sarl.augment import random_shift
from sarl.config import AgentConfig
from sarl.replay import Batch

OBS = (9, 24, 24)
A = 2
B = 16
# DrQ's settings for cartpole (its config file), at test size: lr 1e-3 for all three optimizers
# (Adam's default betas for the temperature too), one soft-update rate 0.01 for the whole critic,
# log-std bounds [-10, 2].
DRQ = AgentConfig(
    feature_dim=10,
    num_filters=8,
    hidden_dim=32,
    batch_size=B,
    lr=1e-3,
    alpha_lr=1e-3,
    alpha_beta1=0.9,
    critic_tau=0.01,
    encoder_tau=0.01,
    log_std_min=-10.0,
    log_std_max=2.0,
    actor_head="own",
)


# ---------------------------------------------------------------------------------- the reference
def mlp(i: int, h: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, o))


class RefEncoder(nn.Module):
    def __init__(self, c: int, filters: int, flat: int, feature_dim: int):
        super().__init__()
        self.convs = nn.ModuleList(
            [nn.Conv2d(c, filters, 3, stride=2)] + [nn.Conv2d(filters, filters, 3) for _ in range(3)]
        )
        self.head = nn.Sequential(nn.Linear(flat, feature_dim), nn.LayerNorm(feature_dim))

    def conv(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.float() / 255.0
        for c in self.convs:
            x = torch.relu(c(x))
        return x.view(x.size(0), -1)

    def forward(
        self, obs: torch.Tensor, detach: bool = False, conv: torch.Tensor | None = None
    ) -> torch.Tensor:
        h = self.conv(obs) if conv is None else conv
        if detach:
            h = h.detach()
        return torch.tanh(self.head(h))


class RefActor(nn.Module):
    def __init__(self, encoder: RefEncoder, feature_dim: int, hidden: int, bounds: tuple[float, float]):
        super().__init__()
        self.encoder = encoder
        self.trunk = mlp(feature_dim, hidden, 2 * A)
        self.bounds = bounds

    def forward(self, obs, detach=False, conv=None):
        mu, log_std = self.trunk(self.encoder(obs, detach, conv)).chunk(2, dim=-1)
        lo, hi = self.bounds
        log_std = lo + 0.5 * (hi - lo) * (torch.tanh(log_std) + 1)
        return mu, log_std.exp()


def rsample(actor: RefActor, obs, eps, detach=False, conv=None):
    """A squashed-Gaussian sample with the given standard-normal noise and its log-probability
    (the Gaussian's density less tanh's log-Jacobian, summed over action dimensions)."""
    mu, std = actor(obs, detach, conv)
    x = mu + std * eps
    y = torch.tanh(x)
    log_prob = Normal(mu, std).log_prob(x) - TanhTransform().log_abs_det_jacobian(x, y)
    return y, log_prob.sum(-1, keepdim=True)


class RefCritic(nn.Module):
    def __init__(self, encoder: RefEncoder, feature_dim: int, hidden: int):
        super().__init__()
        self.encoder = encoder
        self.Q1 = mlp(feature_dim + A, hidden, 1)
        self.Q2 = mlp(feature_dim + A, hidden, 1)

    def forward(self, obs, action, detach=False, features=None):
        h = self.encoder(obs, detach) if features is None else features
        h = torch.cat([h, action], dim=-1)
        return self.Q1(h), self.Q2(h)


class RefDrQ:
    """DrQ's agent. Two switches reach sarl's own choices: ``actor_reads_critic_pass``, the actor
    step reads what the critic's pass computed before the critic step (the conv output for the
    actor's head, the critic's features for its Q heads) instead of re-encoding the observation;
    ``loss_scale``, a factor on DrQ's critic loss (sarl's is DrQ's halved: a mean over the two
    augmentations where DrQ sums them)."""

    def __init__(self, agent: SACAgent, actor_reads_critic_pass: bool = False, loss_scale: float = 1.0):
        cfg = agent.cfg
        flat = agent.encoder.repr_dim
        enc_c = RefEncoder(OBS[0], cfg.num_filters, flat, cfg.feature_dim)
        enc_a = RefEncoder(OBS[0], cfg.num_filters, flat, cfg.feature_dim)
        enc_a.convs = enc_c.convs  # tied convolutions
        self.critic = RefCritic(enc_c, cfg.feature_dim, cfg.hidden_dim)
        self.actor = RefActor(enc_a, cfg.feature_dim, cfg.hidden_dim, (cfg.log_std_min, cfg.log_std_max))
        self.critic_target = RefCritic(
            RefEncoder(OBS[0], cfg.num_filters, flat, cfg.feature_dim), cfg.feature_dim, cfg.hidden_dim
        )
        with torch.no_grad():
            load_encoder(enc_c, agent.encoder.convs[0::2], agent.encoder.fc, agent.encoder.ln)
            load_head(enc_a, agent.actor.head.fc, agent.actor.head.ln)
            self.critic.Q1.load_state_dict(agent.critic.q1.state_dict())
            self.critic.Q2.load_state_dict(agent.critic.q2.state_dict())
            self.actor.trunk.load_state_dict(agent.actor.trunk.state_dict())
            t = self.critic_target
            load_encoder(
                t.encoder, agent.target_encoder.convs[0::2], agent.target_encoder.fc, agent.target_encoder.ln
            )
            t.Q1.load_state_dict(agent.critic_target.q1.state_dict())
            t.Q2.load_state_dict(agent.critic_target.q2.state_dict())
        self.log_alpha = agent.log_alpha.detach().clone().requires_grad_(True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr)
        self.discount, self.tau, self.target_entropy = cfg.discount, cfg.critic_tau, -A
        self.critic_pass = actor_reads_critic_pass
        self.loss_scale = loss_scale

    def update(
        self, obs, obs_aug, next_obs, next_obs_aug, action, reward, not_done, eps_next, eps_actor, step
    ):
        reward, not_done = reward[:, None], not_done[:, None]
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            targets = []
            for nxt, eps in ((next_obs, eps_next[0]), (next_obs_aug, eps_next[1])):
                a_next, logp = rsample(self.actor, nxt, eps)
                tq1, tq2 = self.critic_target(nxt, a_next)
                targets.append(reward + not_done * self.discount * (torch.min(tq1, tq2) - alpha * logp))
            target_q = (targets[0] + targets[1]) / 2
        conv_before = self.critic.encoder.conv(obs).detach()
        features_before = self.critic.encoder(obs).detach()
        q1, q2 = self.critic(obs, action)
        loss = F.mse_loss(q1, target_q) + F.mse_loss(q2, target_q)
        q1a, q2a = self.critic(obs_aug, action)
        loss = loss + F.mse_loss(q1a, target_q) + F.mse_loss(q2a, target_q)
        self.critic_opt.zero_grad()
        (loss * self.loss_scale).backward()
        self.critic_opt.step()
        losses = {"train/critic_loss": loss.item()}

        if step % 2 == 0:
            conv, features = (conv_before, features_before) if self.critic_pass else (None, None)
            a, logp = rsample(self.actor, obs, eps_actor, detach=True, conv=conv)
            aq1, aq2 = self.critic(obs, a, detach=True, features=features)
            actor_loss = (self.log_alpha.exp().detach() * logp - torch.min(aq1, aq2)).mean()
            self.actor_opt.zero_grad()
            actor_loss.backward()
            self.actor_opt.step()
            self.alpha_opt.zero_grad()
            alpha_loss = (self.log_alpha.exp() * (-logp - self.target_entropy).detach()).mean()
            alpha_loss.backward()
            self.alpha_opt.step()
            losses.update({"train/actor_loss": actor_loss.item(), "train/alpha_loss": alpha_loss.item()})
        if step % 2 == 0:
            with torch.no_grad():
                for p, tp in zip(self.critic.parameters(), self.critic_target.parameters(), strict=True):
                    tp.data.copy_(self.tau * p.data + (1 - self.tau) * tp.data)
        return losses


def load_head(enc: RefEncoder, fc: nn.Linear, ln: nn.LayerNorm) -> None:
    enc.head[0].load_state_dict(fc.state_dict())
    enc.head[1].load_state_dict(ln.state_dict())


def load_encoder(enc: RefEncoder, convs, fc: nn.Linear, ln: nn.LayerNorm) -> None:
    for mine, theirs in zip(enc.convs, convs, strict=True):
        mine.load_state_dict(theirs.state_dict())
    load_head(enc, fc, ln)


# -------------------------------------------------------------------------------------- the check
def pairs(agent: SACAgent, ref: RefDrQ):
    """(name, sarl parameter, reference parameter) for every learned tensor of both."""
    rc, rt, ra = ref.critic, ref.critic_target, ref.actor
    for name, enc, renc in (
        ("encoder", agent.encoder, rc.encoder),
        ("target_encoder", agent.target_encoder, rt.encoder),
    ):
        for i, (c, rconv) in enumerate(zip(enc.convs[0::2], renc.convs, strict=True)):
            yield f"{name}.conv{i}.weight", c.weight, rconv.weight
            yield f"{name}.conv{i}.bias", c.bias, rconv.bias
        for n, m, rm in (("fc", enc.fc, renc.head[0]), ("ln", enc.ln, renc.head[1])):
            yield f"{name}.{n}.weight", m.weight, rm.weight
            yield f"{name}.{n}.bias", m.bias, rm.bias
    for name, crit, rcrit in (("critic", agent.critic, rc), ("critic_target", agent.critic_target, rt)):
        for q, rq in (("q1", rcrit.Q1), ("q2", rcrit.Q2)):
            for (n, p), rp in zip(getattr(crit, q).named_parameters(), rq.parameters(), strict=True):
                yield f"{name}.{q}.{n}", p, rp
    for n, m, rm in (
        ("fc", agent.actor.head.fc, ra.encoder.head[0]),
        ("ln", agent.actor.head.ln, ra.encoder.head[1]),
    ):
        yield f"actor.head.{n}.weight", m.weight, rm.weight
        yield f"actor.head.{n}.bias", m.bias, rm.bias
    for (n, p), rp in zip(agent.actor.trunk.named_parameters(), ra.trunk.parameters(), strict=True):
        yield f"actor.trunk.{n}", p, rp
    yield "log_alpha", agent.log_alpha, ref.log_alpha


def run_both(
    cfg: AgentConfig, actor_reads_critic_pass: bool, updates: int, monkeypatch, loss_scale: float = 0.5
) -> tuple[SACAgent, RefDrQ]:
    torch.manual_seed(0)
    agent = SACAgent(OBS, A, cfg)
    ref = RefDrQ(agent, actor_reads_critic_pass, loss_scale)
    for name, p, rp in pairs(agent, ref):
        assert torch.equal(p, rp), name  # both start from the same weights
    g = torch.Generator().manual_seed(1)
    for step in range(updates):
        batch = Batch(
            obs=torch.randint(0, 256, (B, *OBS), dtype=torch.uint8, generator=g),
            action=torch.rand(B, A, generator=g) * 2 - 1,
            reward=torch.rand(B, generator=g),
            not_done=(torch.rand(B, generator=g) > 0.2).float(),
            next_obs=torch.randint(0, 256, (B, *OBS), dtype=torch.uint8, generator=g),
            index=torch.arange(B),
        )

        def shifted(x):
            return random_shift(x, 4, shifts=torch.randint(-4, 5, (B, 2), generator=g))

        obs_aug = [shifted(batch.obs), shifted(batch.obs)]
        next_aug = [shifted(batch.next_obs), shifted(batch.next_obs)]
        eps_next = [torch.randn(B, A, generator=g), torch.randn(B, A, generator=g)]
        eps_actor = torch.randn(B, A, generator=g)
        # sarl draws the augmentations (obs M times, then next_obs K times) and the policy noise
        # (the K next-observation copies at once, then the actor step, every other update) in this
        # order.
        augs = [*obs_aug, *next_aug]
        noise = [torch.cat(eps_next)] + ([eps_actor] if step % 2 == 0 else [])
        monkeypatch.setattr(agent, "augment", lambda x, augs=augs: augs.pop(0))
        monkeypatch.setattr(torch, "randn_like", lambda t, noise=noise: noise.pop(0))
        mine = agent.update(batch)
        monkeypatch.undo()
        assert not augs and not noise  # sarl used every augmentation and every noise draw
        theirs = ref.update(
            *obs_aug, *next_aug, batch.action, batch.reward, batch.not_done, eps_next, eps_actor, step
        )
        # The losses before each step: DrQ's critic loss is twice sarl's (a sum over the two
        # augmentations, not a mean); actor and temperature losses are the same quantities.
        assert set(theirs) <= set(mine)
        for k, v in theirs.items():
            want = v / 2 if k == "train/critic_loss" else v
            assert abs(float(mine[k]) - want) <= 1e-5 * max(1.0, abs(want)), (step, k, float(mine[k]), want)
    return agent, ref


ORDERS = [("after_critic_step", False), ("critic_pass", True)]


@pytest.mark.parametrize("log_std_min", [-10.0, -2.0])
@pytest.mark.parametrize(("actor_features", "critic_pass"), ORDERS)
def test_the_learner_computes_drqs_update(actor_features, critic_pass, log_std_min, monkeypatch):
    # Six updates: three actor and target updates, Adam's moments past their first step. The
    # reference's critic loss is halved (sarl's scale): what remains is float rounding (measured:
    # at most 6e-6 in one element, means under 5e-8). DrQ's log-std bounds start the policy near
    # std e^-4, where -log pi is far below the target entropy whatever its sign; bounds [-2, 2]
    # start it near std 1, where the temperature's step depends on the target entropy too.
    cfg = dataclasses.replace(DRQ, actor_features=actor_features, log_std_min=log_std_min)
    agent, ref = run_both(cfg, critic_pass, 6, monkeypatch, loss_scale=0.5)
    for name, p, rp in pairs(agent, ref):
        torch.testing.assert_close(p, rp, rtol=1e-4, atol=2e-5, msg=lambda m, name=name: f"{name}: {m}")
    # Every tensor moved (equality of two programs that change nothing would prove nothing).
    torch.manual_seed(0)
    start = SACAgent(OBS, A, DRQ)
    still = [
        n
        for (n, p, _), (_, p0, _) in zip(pairs(agent, ref), pairs(start, RefDrQ(start)), strict=True)
        if torch.equal(p, p0)
    ]
    assert not still


@pytest.mark.parametrize(("actor_features", "critic_pass"), ORDERS)
def test_drqs_summed_critic_loss_changes_only_adams_near_zero_steps(actor_features, critic_pass, monkeypatch):
    # DrQ's own scale, twice sarl's: Adam divides the scale out except against its eps (1e-8),
    # i.e. for gradients near zero. Measured: a few elements up to 1.3e-4 (13% of one step at
    # lr 1e-3), means under 1e-6; the two actor orders differ by means of 4e-5 to 3e-4.
    cfg = dataclasses.replace(DRQ, actor_features=actor_features)
    agent, ref = run_both(cfg, critic_pass, 6, monkeypatch, loss_scale=1.0)
    for name, p, rp in pairs(agent, ref):
        d = (p - rp).abs()
        assert d.max() <= 5e-4 and d.mean() <= 2e-6, (name, d.max().item(), d.mean().item())


def test_the_two_actor_orders_differ_only_in_the_actor_step(monkeypatch):
    # DrQ's order (the default) against critic_pass after one update (one actor step): encoder, critic and
    # targets are equal, the actor is not (its input is one critic step apart).
    drq_order, ref = run_both(
        dataclasses.replace(DRQ, actor_features="after_critic_step"), False, 1, monkeypatch
    )
    v2_order, _ = run_both(dataclasses.replace(DRQ, actor_features="critic_pass"), True, 1, monkeypatch)
    actor_differs = False
    for (name, p, _), (_, q, _) in zip(pairs(drq_order, ref), pairs(v2_order, ref), strict=True):
        if name.startswith("actor"):
            actor_differs |= not torch.equal(p, q)
        elif name != "log_alpha":
            assert torch.equal(p, q), name
    assert actor_differs


def test_unknown_actor_features_is_refused():
    with pytest.raises(ValueError, match=r"agent.actor_features='later' is not valid.*critic_pass"):
        SACAgent(OBS, A, dataclasses.replace(DRQ, actor_features="later"))


def test_reference_is_not_tied_to_sarl_modules():
    # The reference owns its tensors: stepping it leaves sarl's agent untouched.
    torch.manual_seed(0)
    agent = SACAgent(OBS, A, DRQ)
    snapshot = copy.deepcopy(agent.state_dict())
    ref = RefDrQ(agent)
    with torch.no_grad():
        for p in ref.critic.parameters():
            p.add_(1.0)
    for k, v in agent.state_dict().items():
        assert torch.equal(v, snapshot[k]), k
