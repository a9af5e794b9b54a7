"""SAR's ``update_order="authors"`` (the ``reference`` variant) against the SAR authors' update
written out by hand (docs/methods/sar.md, "The update, step by step").

The reference below restates, in this file's own code and with plain torch, the order of
DMU-XMU/SAR's ``AGENTBase.update`` (``agent/agent_base.py``), ``DrQAgent._update``
(``agent/drq.py``), ``SAR.update_extr`` (``auxiliary/sar.py``) and ``update_params``
(``common/utils.py``): the two batches' action sequences drawn with the weights from before the
update, the critic, actor and target steps on batch 1 and then on batch 2, then an auxiliary step
on batch 1 and on batch 2, each with its own backward and with the extractor's, the actor's and the
predictor's optimizers (``zero_grad`` leaving zero tensors, as the authors' torch 1.6: the policy
MLP, which the auxiliary loss does not reach, is moved by Adam's moments). It holds its own copies
of every tensor, one Adam per authors' optimizer (extractor convolutions; critic projection and Q
heads; actor projection and policy MLP; temperature; predictor), and writes the networks out from
their weights. Where sarl's learner differs from the authors' (module docstring of
docs/methods/sar.md, "What remains different"), the reference takes sarl's form, named at each
place. Given the same weights, batches, augmentations, policy noise and theta noise, both must end
with the same parameters.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

import sarl.objectives.sar as sar_mod
from helpers.authors_learner import CFG, OBS, A, B, Learner, T, leaf, learner_draws, pairs_learner
from sarl.agent import SACAgent
from sarl.objectives.base import make_objective
from sarl.replay import Batch

# The learner's sizes: tests/helpers/authors_learner.py. SAR's: predictor hidden 16, 7 heads (the
# worst 5: opt_mode max), a 5-d action projection, S = 8 thetas.
S = 8
OPTIONS = {"variant": "reference", "num_theta": S, "hidden_dim": 16}


class Authors(Learner):
    """The SAR authors' agent: the learner, SAR's network (``CFAPredictor``) and its Adam, and
    their ``update``."""

    def __init__(self, agent: SACAgent):
        super().__init__(agent)
        sar = agent.objective
        p = sar.predictor
        w = torch.cat([p.state_fc.weight, p.theta_fc.weight], 1)  # one Linear over [s; r; theta]
        rest = [m for m in p.rest if isinstance(m, torch.nn.Linear)]
        self.net = {
            "mu": leaf(sar.theta_mu),
            "aseq": [leaf(sar.action_proj.weight), leaf(sar.action_proj.bias)],
            "omeg": [leaf(sar.theta_embed.weight), leaf(sar.theta_embed.bias)],
            "rseq": [leaf(sar.reward_embed.weight), leaf(sar.reward_embed.bias)],
            "mlp": [leaf(w), leaf(p.state_fc.bias)] + [leaf(t) for m in rest for t in (m.weight, m.bias)],
        }
        net = [self.net["mu"], *self.net["aseq"], *self.net["omeg"], *self.net["rseq"], *self.net["mlp"]]
        self.opt_p = torch.optim.Adam(net, lr=agent.cfg.lr, betas=(0.9, 0.999))

    # -- the update
    def update(self, halves, noise_actions, theta_noise):
        with torch.no_grad():  # sample_batch_with_rs1: both batches' actions, before any step
            acts = []
            for h, eps in zip(halves, noise_actions, strict=True):
                seq = h["seq_obs"].flatten(0, 1)
                acts.append(self.policy(self.conv(seq, self.convs), eps)[0].view(B, T, A))
        for h in halves:
            self._update(h)
        for h, a, eps in zip(halves, acts, theta_noise, strict=True):
            self._aux(h, a, eps)
        self.steps += 1

    def _aux(self, h, acts, theta_eps):
        n = self.net
        aug_s = self.proj(self.conv(torch.cat(h["obs_aug"]), self.convs), self.actor_proj)  # (2B, 50)
        discount = (0.99 * 0.8) ** torch.arange(T, dtype=torch.float32)
        r_seq = (h["seq_reward"] * discount).repeat(2, 1)
        a_seq = acts.repeat(2, 1, 1)
        w = n["mu"] + theta_eps  # (S, 5), sigma 1
        inner = w @ F.linear(a_seq.flatten(1), *n["aseq"]).t()  # (S, 2B)
        targ = torch.stack([math.pi / 2 * torch.cos(inner), math.pi / 2 * torch.sin(inner)], -1)
        h_r = F.linear(r_seq, *n["rseq"])
        h_w = F.linear(w, *n["omeg"])
        x = torch.cat(
            [torch.cat([aug_s, h_r], -1)[None].expand(S, -1, -1), h_w[:, None].expand(-1, 2 * B, -1)], -1
        )
        out = self.mlp(x, n["mlp"], act=F.silu)  # (S, 2B, 14)
        psi = torch.stack(out.chunk(2, -1), 0).transpose(0, -1)  # (7, S, 2B, 2)
        err = (psi - targ[None]).pow(2)
        keep = err.mean([1, 2, 3]).detach().sort()[1][-5:]  # opt_mode max: the 5 largest
        mse = err[keep].sum(0).sum(-1).mean() * 2
        cl_targ = targ.transpose(0, 1).reshape(2 * B, -1).view(B, 2, -1)[:, 0]
        cl = psi.transpose(1, 2).reshape(7, 2 * B, -1).view(7, B, 2, -1)[:, :, 0]
        z1, z2 = F.normalize(cl, dim=-1), F.normalize(cl_targ, dim=-1)
        sim = z1 @ z2.t() / 0.1
        with torch.no_grad():
            diff = torch.softmax(sim, -1) - torch.eye(B)
        stand_in = (sim * diff).sum(-1).mean(-1)  # (7,), their InfoNCE value
        loss = mse + stand_in[stand_in.detach().sort()[1][-5:]].sum()
        for opt in (self.opt_p, self.opt_e, self.opt_pi):  # update_params: zero, backward, step
            opt.zero_grad(set_to_none=False)
        loss.backward()
        for opt in (self.opt_p, self.opt_e, self.opt_pi):
            opt.step()


def pairs(agent: SACAgent, ref: Authors):
    """(name, sarl tensor, reference tensor) for every learned tensor."""
    yield from pairs_learner(agent, ref)
    sar = agent.objective
    n = ref.net
    yield "theta_mu", sar.theta_mu, n["mu"]
    yield "action_proj.weight", sar.action_proj.weight, n["aseq"][0]
    yield "theta_embed.weight", sar.theta_embed.weight, n["omeg"][0]
    yield "reward_embed.weight", sar.reward_embed.weight, n["rseq"][0]
    p = sar.predictor
    yield "predictor.first", torch.cat([p.state_fc.weight, p.theta_fc.weight], 1), n["mlp"][0]
    rest = [t for m in p.rest if isinstance(m, torch.nn.Linear) for t in (m.weight, m.bias)]
    for k, t in enumerate(rest):
        yield f"predictor.rest{k}", t, n["mlp"][2 + k]


def run_both(updates: int, monkeypatch) -> tuple[SACAgent, Authors, SACAgent]:
    torch.manual_seed(0)
    sar = make_objective("sar", dict(OPTIONS), OBS, A, CFG.feature_dim)
    agent = SACAgent(OBS, A, CFG, sar)
    start = SACAgent(OBS, A, CFG, make_objective("sar", dict(OPTIONS), OBS, A, CFG.feature_dim))
    start.load_state_dict(agent.state_dict())
    ref = Authors(agent)
    for name, p, rp in pairs(agent, ref):
        assert torch.equal(p, rp), name  # both start from the same weights
    g = torch.Generator().manual_seed(1)
    for _ in range(updates):
        n = 2 * B
        seq_obs = torch.randint(0, 256, (n, T, *OBS), dtype=torch.uint8, generator=g)
        batch = Batch(
            obs=seq_obs[:, 0].clone(),
            action=torch.rand(n, A, generator=g) * 2 - 1,
            reward=torch.rand(n, generator=g),
            not_done=(torch.rand(n, generator=g) > 0.2).float(),
            next_obs=seq_obs[:, 1].clone(),
            index=torch.arange(n),
            seq_obs=seq_obs,
            seq_reward=torch.rand(n, T, generator=g),
        )
        halves = []
        for i in range(2):
            rows = slice(i * B, (i + 1) * B)
            halves.append(
                {
                    **learner_draws(batch, rows, g),
                    "seq_obs": batch.seq_obs[rows],
                    "seq_reward": batch.seq_reward[rows],
                }
            )
        eps_actions = [torch.randn(B * T, A, generator=g) for _ in range(2)]
        eps_theta = [torch.randn(S, 5, generator=g) for _ in range(2)]
        actor_due = agent.num_updates % CFG.actor_update_freq == 0
        # sarl's draws, in its order: both batches' action noise; then per batch the critic's
        # augmentations (observation twice, next observation twice), the target's policy noise and
        # the actor step's; then per batch the theta noise of its auxiliary step.
        augs = [t for h in halves for t in (*h["obs_aug"], *h["next_aug"])]
        noise = [*eps_actions]
        for h in halves:
            noise += [h["eps_next"]] + ([h["eps_actor"]] if actor_due else [])
        thetas = list(eps_theta)
        monkeypatch.setattr(agent, "augment", lambda x, augs=augs: augs.pop(0))
        monkeypatch.setattr(torch, "randn_like", lambda t, noise=noise: noise.pop(0))
        monkeypatch.setattr(
            sar_mod, "sample_theta", lambda num, mu, std=1.0, thetas=thetas: mu + std * thetas.pop(0)
        )
        agent.update(batch)
        monkeypatch.undo()
        assert not augs and not noise and not thetas  # sarl used every draw
        ref.update(halves, eps_actions, eps_theta)
    return agent, ref, start


def test_reference_sar_runs_the_authors_update(monkeypatch):
    # Three updates (actor and target steps on updates 0 and 2, on both batches; six auxiliary
    # steps): every parameter agrees with the authors' order at float32 rounding (measured: at
    # most 2.4e-7, the target encoder's LayerNorm).
    agent, ref, start = run_both(3, monkeypatch)
    for name, p, rp in pairs(agent, ref):
        d = (p.detach() - rp.detach()).abs().max().item()
        assert d <= 1e-6, (name, d)
    # Everything moved, the policy MLP on the auxiliary steps too.
    still = [
        n
        for (n, p, _), (_, p0, _) in zip(pairs(agent, ref), pairs(start, Authors(start)), strict=True)
        if torch.equal(p, p0)
    ]
    assert not still, still


def test_the_policy_mlp_moves_by_momentum_on_aux_steps_only_with_momentum(monkeypatch):
    # After an update with an actor step, an update without one: with aux_policy_step="momentum"
    # (the reference default) the policy MLP still moves (Adam on a zero gradient, twice); with
    # "skip" it stays where the last actor step left it, and the actor's projection moves in both.
    moved = {}
    for mode in ("momentum", "skip"):
        torch.manual_seed(0)
        agent = SACAgent(OBS, A, CFG, make_objective("sar", {**OPTIONS, "aux_policy_step": mode}, OBS, A, 50))
        g = torch.Generator().manual_seed(2)
        seq = torch.randint(0, 256, (2 * B, T, *OBS), dtype=torch.uint8, generator=g)
        batch = Batch(
            obs=seq[:, 0].clone(),
            action=torch.rand(2 * B, A, generator=g) * 2 - 1,
            reward=torch.rand(2 * B, generator=g),
            not_done=torch.ones(2 * B),
            next_obs=seq[:, 1].clone(),
            index=torch.arange(2 * B),
            seq_obs=seq,
            seq_reward=torch.rand(2 * B, T, generator=g),
        )
        agent.update(batch)  # update 0: actor steps
        trunk = [p.detach().clone() for p in agent.actor.trunk.parameters()]
        head = [p.detach().clone() for p in agent.actor.head.parameters()]
        agent.update(batch)  # update 1: no actor step
        moved[mode] = [
            not torch.equal(a, p) for a, p in zip(trunk, agent.actor.trunk.parameters(), strict=True)
        ]
        assert all(not torch.equal(a, p) for a, p in zip(head, agent.actor.head.parameters(), strict=True))
    assert all(moved["momentum"]) and not any(moved["skip"])


def test_momentum_without_the_authors_order_is_refused():
    import pytest

    with pytest.raises(ValueError, match=r"aux_policy_step='momentum' needs the authors' auxiliary step"):
        make_objective("sar", {"aux_policy_step": "momentum"}, OBS, A, 50)
    with pytest.raises(ValueError, match=r"needs 2 \* batch_size = 8 rows"):
        agent = SACAgent(OBS, A, CFG, make_objective("sar", OPTIONS, OBS, A, 50))
        agent.update(
            Batch(
                *(torch.zeros(B, *OBS, dtype=torch.uint8),) * 1,
                torch.zeros(B, A),
                torch.zeros(B),
                torch.ones(B),
                torch.zeros(B, *OBS, dtype=torch.uint8),
                torch.arange(B),
            )
        )
