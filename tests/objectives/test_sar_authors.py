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
from sarl.agent import SACAgent
from sarl.augment import random_shift
from sarl.config import AgentConfig
from sarl.objectives.base import make_objective
from sarl.replay import Batch

# Test sizes: 24x24 frames stacked 3 (9 channels), 8 filters (3,528 conv features), feature_dim
# 50, hidden 32 for actor and critic, predictor hidden 16, 7 heads (the worst 5: opt_mode max),
# T = 5, a 5-d action projection, B = 4 states per batch, S = 8 thetas: seconds per run. (The
# same check at the authors' widths, 84x84 frames, 32 filters, hidden 1024, B = 8, S = 32, takes
# about a minute here; docs/methods/sar.md gives its numbers.)
OBS, A, T = (9, 24, 24), 6, 5
B, S = 4, 8
CFG = AgentConfig(batch_size=B, num_filters=8, hidden_dim=32)
OPTIONS = {"variant": "reference", "num_theta": S, "hidden_dim": 16}


# ---------------------------------------------------------------------------------- the reference
def leaf(t: torch.Tensor) -> torch.Tensor:
    return t.detach().clone().requires_grad_(True)


class Learner:
    """The learner of the authors' agent: extractor convolutions, a critic with its own projection
    and two Q MLPs, an actor with its own projection and a policy MLP, the temperature, one Adam
    each (``zero_grad`` leaving zero tensors), the targets; ``_update`` runs one critic step, the
    actor step and the target update where due."""

    def __init__(self, agent: SACAgent):
        enc, tenc, act = agent.encoder, agent.target_encoder, agent.actor
        self.convs = [(leaf(c.weight), leaf(c.bias)) for c in enc.convs[0::2]]
        self.critic_proj = [leaf(p) for p in (enc.fc.weight, enc.fc.bias, enc.ln.weight, enc.ln.bias)]
        self.q = [[leaf(p) for p in q.parameters()] for q in (agent.critic.q1, agent.critic.q2)]
        h = act.head
        self.actor_proj = [leaf(p) for p in (h.fc.weight, h.fc.bias, h.ln.weight, h.ln.bias)]
        self.pi = [leaf(p) for p in act.trunk.parameters()]
        self.log_alpha = leaf(agent.log_alpha)
        # sarl's target structure (the authors' --targ_extr 0 reads the online convolutions): an EMA
        # encoder (convolutions and projection) and EMA Q heads.
        self.t_convs = [(c.weight.detach().clone(), c.bias.detach().clone()) for c in tenc.convs[0::2]]
        self.t_proj = [
            p.detach().clone() for p in (tenc.fc.weight, tenc.fc.bias, tenc.ln.weight, tenc.ln.bias)
        ]
        self.t_q = [
            [p.detach().clone() for p in q.parameters()]
            for q in (agent.critic_target.q1, agent.critic_target.q2)
        ]
        cfg = agent.cfg
        lr, betas = cfg.lr, (0.9, 0.999)
        self.opt_e = torch.optim.Adam([t for c in self.convs for t in c], lr=lr, betas=betas)
        self.opt_q = torch.optim.Adam(self.critic_proj + [t for q in self.q for t in q], lr=lr, betas=betas)
        self.opt_pi = torch.optim.Adam(self.actor_proj + self.pi, lr=lr, betas=betas)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr, betas=(cfg.alpha_beta1, 0.999))
        self.cfg, self.steps = cfg, 0

    # -- networks, from their weights
    @staticmethod
    def conv(obs, convs):
        # Their obs / 255 is applied as sarl applies it, folded into the first weight
        # ((W / 255) x = W (x / 255)): the same maths, rounded as sarl rounds it. At the authors'
        # widths the other rounding alone moves Adam's first steps (docs/methods/sar.md).
        x = obs.float()
        for i, (w, b) in enumerate(convs):
            x = F.relu(F.conv2d(x, w * (1.0 / 255.0) if i == 0 else w, b, stride=2 if i == 0 else 1))
        return x.flatten(1)

    @staticmethod
    def proj(x, p):
        return torch.tanh(F.layer_norm(F.linear(x, p[0], p[1]), (p[0].shape[0],), p[2], p[3]))

    @staticmethod
    def mlp(x, ps, act=F.relu):
        for i in range(0, len(ps) - 2, 2):
            x = act(F.linear(x, ps[i], ps[i + 1]))
        return F.linear(x, ps[-2], ps[-1])

    def policy(self, conv_out, noise):
        mu, log_std = self.mlp(self.proj(conv_out, self.actor_proj), self.pi).chunk(2, -1)
        lo, hi = self.cfg.log_std_min, self.cfg.log_std_max
        log_std = lo + 0.5 * (hi - lo) * (torch.tanh(log_std) + 1)
        pre = mu + noise * log_std.exp()
        # the Gaussian's density and tanh's exact log-Jacobian (theirs adds 1e-6 inside the log)
        logp = (-0.5 * noise.pow(2) - log_std).sum(-1) - 0.5 * math.log(2 * math.pi) * noise.shape[-1]
        logp = logp - (2 * (math.log(2) - pre - F.softplus(-2 * pre))).sum(-1)
        return torch.tanh(pre), logp

    def q_values(self, s, a, qs):
        x = torch.cat([s, a], -1)
        return [self.mlp(x, q).squeeze(-1) for q in qs]

    def _update(self, h):
        """Critic step, actor step where due, target update where due."""
        self._critic_and_actor(h)
        self._targets()

    def _critic_and_actor(self, h):
        cfg = self.cfg
        aug_o, aug_o2 = torch.cat(h["obs_aug"]), torch.cat(h["next_aug"])
        with torch.no_grad():
            s2 = self.proj(self.conv(aug_o2, self.t_convs), self.t_proj)
            a2, logp2 = self.policy(self.conv(aug_o2, self.convs), h["eps_next"])
            tq = torch.min(*self.q_values(s2, a2, self.t_q))
            y = h["reward"].repeat(2) + cfg.discount * h["not_done"].repeat(2) * (
                tq - self.log_alpha.exp() * logp2
            )
            y = y.view(2, B).mean(0)
        s = self.proj(self.conv(aug_o, self.convs), self.critic_proj)
        q1, q2 = (q.view(2, B) for q in self.q_values(s, h["action"].repeat(2, 1), self.q))
        # their loss sums the two copies; sarl's averages them (Adam divides the factor 2 out)
        loss_q = ((q1 - y).pow(2).mean(-1) + (q2 - y).pow(2).mean(-1)).mean()
        for opt in (self.opt_q, self.opt_e):
            opt.zero_grad(set_to_none=False)
        loss_q.backward()
        self.opt_q.step()
        self.opt_e.step()
        if self.steps % cfg.actor_update_freq == 0:
            # sarl's actor step (theirs: both copies summed, the temperature stepped first): the
            # first copy encoded again, mean over the batch, then the temperature
            conv = self.conv(h["obs_aug"][0], self.convs).detach()
            s0 = self.proj(conv, self.critic_proj).detach()
            a, logp = self.policy(conv, h["eps_actor"])
            q = torch.min(*self.q_values(s0, a, self.q))
            loss_pi = (self.log_alpha.exp().detach() * logp - q).mean()
            self.opt_pi.zero_grad(set_to_none=False)
            loss_pi.backward()
            self.opt_pi.step()
            loss_alpha = (self.log_alpha.exp() * (-logp - (-A)).detach()).mean()
            self.opt_alpha.zero_grad(set_to_none=False)
            loss_alpha.backward()
            self.opt_alpha.step()

    def _targets(self):
        cfg = self.cfg
        if self.steps % cfg.critic_target_update_freq == 0:
            with torch.no_grad():
                online = [t for c in self.convs for t in c] + self.critic_proj
                target = [t for c in self.t_convs for t in c] + self.t_proj
                for tp, p in zip(target, online, strict=True):
                    tp.copy_(cfg.encoder_tau * p + (1 - cfg.encoder_tau) * tp)
                for tq_, q in zip(self.t_q, self.q, strict=True):
                    for tp, p in zip(tq_, q, strict=True):
                        tp.copy_(cfg.critic_tau * p + (1 - cfg.critic_tau) * tp)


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


def pairs_learner(agent: SACAgent, ref: Learner):
    """(name, sarl tensor, reference tensor) for every learned tensor of the learner."""
    enc, tenc = agent.encoder, agent.target_encoder
    for i, c in enumerate(enc.convs[0::2]):
        yield f"conv{i}.weight", c.weight, ref.convs[i][0]
        yield f"conv{i}.bias", c.bias, ref.convs[i][1]
    for i, c in enumerate(tenc.convs[0::2]):
        yield f"target_conv{i}.weight", c.weight, ref.t_convs[i][0]
    for m, r, name in ((enc, ref.critic_proj, "encoder"), (tenc, ref.t_proj, "target_encoder")):
        for k, p in enumerate((m.fc.weight, m.fc.bias, m.ln.weight, m.ln.bias)):
            yield f"{name}.head{k}", p, r[k]
    for qname, q, rq in (("q1", agent.critic.q1, ref.q[0]), ("q2", agent.critic.q2, ref.q[1])):
        for k, p in enumerate(q.parameters()):
            yield f"critic.{qname}.{k}", p, rq[k]
    for qname, q, rq in (
        ("q1", agent.critic_target.q1, ref.t_q[0]),
        ("q2", agent.critic_target.q2, ref.t_q[1]),
    ):
        for k, p in enumerate(q.parameters()):
            yield f"critic_target.{qname}.{k}", p, rq[k]
    h = agent.actor.head
    for k, p in enumerate((h.fc.weight, h.fc.bias, h.ln.weight, h.ln.bias)):
        yield f"actor.head{k}", p, ref.actor_proj[k]
    for k, p in enumerate(agent.actor.trunk.parameters()):
        yield f"actor.trunk.{k}", p, ref.pi[k]
    yield "log_alpha", agent.log_alpha, ref.log_alpha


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

            def shifted(x):
                return random_shift(x, 4, shifts=torch.randint(-4, 5, (B, 2), generator=g))

            halves.append(
                {
                    "obs_aug": [shifted(batch.obs[rows]), shifted(batch.obs[rows])],
                    "next_aug": [shifted(batch.next_obs[rows]), shifted(batch.next_obs[rows])],
                    "eps_next": torch.randn(2 * B, A, generator=g),
                    "eps_actor": torch.randn(B, A, generator=g),
                    "action": batch.action[rows],
                    "reward": batch.reward[rows],
                    "not_done": batch.not_done[rows],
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
