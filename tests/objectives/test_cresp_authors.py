"""CRESP's ``reference`` variant against the CRESP authors' CF update written out by hand, inside
whole learner updates (docs/methods/cresp.md, "The reference variant").

The reference restates MIRALab-USTC/RL-CRESP ``VRL/cresp.py`` (``Agent.update``,
``Agent.update_extr``, ``CFPredictor``, ``Encoder.embed_state``) with its ``run.sh`` values: per
environment step two critic updates (``critic_update_times=2``), each followed by a CF update on a
batch of its own (``cf_update_freq=1``); the CF update encodes two fresh augmentations through
``embed_state`` (the extractor's convolutions, then a Linear tied to the actor's projection Linear,
a LayerNorm of its own, tanh), predicts the characteristic function of the 0.9-discounted reward
sequence at 32 frequencies with a learned mean, keeps each copy's 5 best of 7 heads for the MSE and
for the InfoNCE (temperature 0.01), adds 0.01 times the spread term, and steps their CF optimizer
(AdamW, betas (0.9, 0.95), no weight decay) over the convolutions, the tied Linear, the
LayerNorm, the predictor and the mean: one set of moments of its own for each. The learner around
it (critic, actor, targets) is the one of tests/helpers/authors_learner.py, in sarl's form, where
the CRESP authors' learner differs (docs/methods/cresp.md lists how).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

import sarl.objectives.cresp as cresp_mod
from helpers.authors_learner import CFG, OBS, A, B, Learner, T, leaf, learner_draws, pairs_learner, shifted
from sarl.agent import SACAgent
from sarl.objectives.base import make_objective
from sarl.replay import Batch

S = 32  # the preset's frequencies (run.sh omega_num_sample=32)
OPTIONS = {"variant": "reference", "hidden_dim": 16}


class Authors(Learner):
    """The learner, CRESP's ``CFPredictor`` (its encoder's ``embed_state`` LayerNorm, the
    predictor MLP, the mean of omega) and their CF optimizer."""

    def __init__(self, agent: SACAgent):
        super().__init__(agent)
        cresp = agent.objective
        p = cresp.predictor
        rest = [m for m in p.rest if isinstance(m, torch.nn.Linear)]
        self.embed_ln = [leaf(cresp.embed_ln.weight), leaf(cresp.embed_ln.bias)]
        self.mu = leaf(cresp.theta_mu)
        w = torch.cat([p.state_fc.weight, p.theta_fc.weight], 1)  # one Linear over [h; a; omega]
        self.mlp_p = [leaf(w), leaf(p.state_fc.bias)] + [leaf(t) for m in rest for t in (m.weight, m.bias)]
        # configure_optimizers: every cfpred parameter (the encoder's convolutions, embed_state with
        # the actor's Linear, the predictor, omega's mean); AdamW with weight decay 0
        params = (
            [t for c in self.convs for t in c] + self.actor_proj[:2] + self.embed_ln + self.mlp_p + [self.mu]
        )
        self.opt_cf = torch.optim.AdamW(params, lr=agent.cfg.lr, betas=(0.9, 0.95), weight_decay=0.0)

    def embed_state(self, obs):
        h = F.linear(self.conv(obs, self.convs), self.actor_proj[0], self.actor_proj[1])
        return torch.tanh(F.layer_norm(h, (h.shape[-1],), *self.embed_ln))

    def update_extr(self, c):
        r = c["seq_reward"] * 0.9 ** torch.arange(T, dtype=torch.float32)
        obs1, obs2 = self.embed_state(c["obs_aug"][0]), self.embed_state(c["obs_aug"][1])
        w = self.mu + c["theta_eps"]  # (S, T), sigma 1 (min_mu)
        inner = w @ r.t()
        targ = torch.stack([math.pi / 2 * torch.cos(inner), math.pi / 2 * torch.sin(inner)], -1)  # (S, B, 2)

        def psi(z):
            x = torch.cat([z, c["seq_action"].flatten(1)], -1)[None].expand(S, -1, -1)
            x = torch.cat([x, w[:, None].expand(-1, B, -1)], -1)
            out = self.mlp(x, self.mlp_p, act=F.silu)  # (S, B, 14)
            return torch.stack(out.chunk(2, -1), 0).transpose(0, -1)  # (7, S, B, 2)

        p1, p2 = psi(obs1), psi(obs2)
        e1, e2 = (p1 - targ[None]).pow(2), (p2 - targ[None]).pow(2)
        e1 = e1[e1.mean([1, 2, 3]).detach().argsort()[:5]]  # elite_rank: the 5 best
        e2 = e2[e2.mean([1, 2, 3]).detach().argsort()[:5]]
        mse = (e1 + e2).sum(0).sum(-1).mean()
        std = e1.std(1).mean() + e2.std(1).mean()
        ce_targ = F.normalize(targ.permute(1, 0, 2).reshape(B, -1), dim=-1)

        def ce(p):
            z = F.normalize(p.permute(0, 2, 1, 3).reshape(7, B, -1), dim=-1)
            sim = z @ ce_targ.t() / 0.01
            with torch.no_grad():
                diff = torch.softmax(sim, -1) - torch.eye(B)
            loss = (sim * diff).sum(-1).mean(-1)  # compute_ce_loss: (7,)
            return loss[loss.detach().argsort()[:5]]

        loss = mse + 0.01 * std + (ce(p1) + ce(p2)).sum()
        self.opt_cf.zero_grad(set_to_none=True)  # their update_params: set_to_none=True
        loss.backward()
        self.opt_cf.step()

    def update(self, h, c):
        """One of the two updates of an environment step: critic and actor, the CF update on its
        own batch, the targets (sarl's learner order around their CF step)."""
        self._critic_and_actor(h)
        self.update_extr(c)
        self._targets()
        self.steps += 1


def run_both(updates: int, monkeypatch):
    torch.manual_seed(0)
    agent = SACAgent(OBS, A, CFG, make_objective("cresp", dict(OPTIONS), OBS, A, CFG.feature_dim))
    assert agent.cfg.updates_per_step == 2  # critic_update_times=2: two CF updates per step
    ref = Authors(agent)
    for name, p, rp in pairs(agent, ref):
        assert torch.equal(p, rp), name
    g = torch.Generator().manual_seed(3)
    for _ in range(updates):
        n = 2 * B  # the critic's batch, then the CF update's own
        batch = Batch(
            obs=torch.randint(0, 256, (n, *OBS), dtype=torch.uint8, generator=g),
            action=torch.rand(n, A, generator=g) * 2 - 1,
            reward=torch.rand(n, generator=g),
            not_done=(torch.rand(n, generator=g) > 0.2).float(),
            next_obs=torch.randint(0, 256, (n, *OBS), dtype=torch.uint8, generator=g),
            index=torch.arange(n),
            seq_action=torch.rand(n, T, A, generator=g) * 2 - 1,
            seq_reward=torch.rand(n, T, generator=g),
        )

        crit, cf = slice(0, B), slice(B, n)
        h = learner_draws(batch, crit, g)
        c = {
            "obs_aug": [shifted(batch.obs[cf], g), shifted(batch.obs[cf], g)],
            "seq_action": batch.seq_action[cf],
            "seq_reward": batch.seq_reward[cf],
            "theta_eps": torch.randn(S, T, generator=g),
        }
        actor_due = agent.num_updates % CFG.actor_update_freq == 0
        augs = [*h["obs_aug"], *h["next_aug"], *c["obs_aug"]]
        noise = [h["eps_next"]] + ([h["eps_actor"]] if actor_due else [])
        thetas = [c["theta_eps"]]
        monkeypatch.setattr(agent, "augment", lambda x, augs=augs: augs.pop(0))
        monkeypatch.setattr(torch, "randn_like", lambda t, noise=noise: noise.pop(0))
        monkeypatch.setattr(
            cresp_mod, "sample_theta", lambda num, mu, std=1.0, thetas=thetas: mu + std * thetas.pop(0)
        )
        agent.update(batch)
        monkeypatch.undo()
        assert not augs and not noise and not thetas
        ref.update(h, c)
    return agent, ref


def pairs(agent: SACAgent, ref: Authors):
    yield from pairs_learner(agent, ref)
    cresp = agent.objective
    yield "embed_ln.weight", cresp.embed_ln.weight, ref.embed_ln[0]
    yield "embed_ln.bias", cresp.embed_ln.bias, ref.embed_ln[1]
    yield "theta_mu", cresp.theta_mu, ref.mu
    p = cresp.predictor
    yield "predictor.first", torch.cat([p.state_fc.weight, p.theta_fc.weight], 1), ref.mlp_p[0]
    rest = [t for m in p.rest if isinstance(m, torch.nn.Linear) for t in (m.weight, m.bias)]
    for k, t in enumerate(rest):
        yield f"predictor.rest{k}", t, ref.mlp_p[2 + k]


def test_reference_cresp_runs_the_authors_cf_updates(monkeypatch):
    # Four updates, two environment steps: four critic and four CF updates (the tied Linear
    # stepped by the actor's optimizer and by the CF optimizer, each with its own moments), two
    # actor and target steps. Measured: at most 5.8e-7 (the tied Linear); bound 2e-6.
    agent, ref = run_both(4, monkeypatch)
    for name, p, rp in pairs(agent, ref):
        d = (p.detach() - rp.detach()).abs().max().item()
        assert d <= 2e-6, (name, d)
    torch.manual_seed(0)
    start = SACAgent(OBS, A, CFG, make_objective("cresp", dict(OPTIONS), OBS, A, CFG.feature_dim))
    moved = [
        not torch.equal(p, p0)
        for (_, p, _), (_, p0, _) in zip(pairs(agent, ref), pairs(start, Authors(start)), strict=True)
    ]
    assert all(moved)


def test_the_preset_is_the_authors_run_sh_and_the_paper_stays_the_default():
    r = cresp_mod.CRESPConfig(variant="reference").resolved()
    assert (r.num_heads, r.top_k, r.cosine_loss, r.temperature, r.aux_copies) == (7, 5, "infonce", 0.01, 2)
    assert (r.num_theta, r.learn_mu, r.target_scale, r.predictor_input) == (
        32,
        True,
        math.pi / 2,
        "embed_state",
    )
    assert r.updates_per_step == 2 and r.agent_overrides() == {"updates_per_step": 2}
    p = cresp_mod.CRESPConfig().resolved()
    assert (p.num_heads, p.top_k, p.cosine_loss, p.aux_copies, p.num_theta) == (1, None, "none", 1, 256)
    assert (p.learn_mu, p.target_scale, p.predictor_input, p.updates_per_step) == (False, 1.0, "encoder", 1)
    mixed = cresp_mod.CRESPConfig(variant="reference", num_heads=3).resolved()
    assert mixed.top_k is None  # an explicit num_heads without top_k: all heads count


def test_embed_state_needs_the_actors_own_projection():
    import dataclasses

    import pytest

    shared = dataclasses.replace(CFG, actor_head="shared")
    with pytest.raises(ValueError, match=r"predictor_input='embed_state'.*actor_head='own'"):
        SACAgent(OBS, A, shared, make_objective("cresp", dict(OPTIONS), OBS, A, CFG.feature_dim))
