"""The learner of the authors' agents, written out by hand with plain torch: SAR's
(DMU-XMU/SAR ``DrQAgent._update``) and the learner the CRESP authors' CF update runs inside, in
sarl's form where they differ (docs/methods/sar.md, "The update, step by step"). Shared by
tests/objectives/test_sar_authors.py and test_cresp_authors.py: the sizes, the :class:`Learner`,
its tensors beside sarl's (:func:`pairs_learner`) and one learner step's draws
(:func:`learner_draws`)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from sarl.agent import SACAgent
from sarl.augment import random_shift
from sarl.config import AgentConfig
from sarl.replay import Batch

# Test sizes: 24x24 frames stacked 3 (9 channels), 8 filters (3,528 conv features), feature_dim
# 50, hidden 32 for actor and critic, T = 5 steps per window, B = 4 states per batch: seconds per
# run. (The SAR check at the authors' widths, 84x84 frames, 32 filters, hidden 1024, B = 8, takes
# about a minute here; docs/methods/sar.md gives its numbers.)
OBS, A, T = (9, 24, 24), 6, 5
B = 4
CFG = AgentConfig(batch_size=B, num_filters=8, hidden_dim=32)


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


def shifted(x: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """A random shift of ``B`` observations, its shifts drawn from ``g``."""
    return random_shift(x, 4, shifts=torch.randint(-4, 5, (B, 2), generator=g))


def learner_draws(batch: Batch, rows: slice, g: torch.Generator) -> dict[str, object]:
    """One learner step's draws for ``rows`` of ``batch``, in sarl's order: the critic's
    augmentations (observation twice, next observation twice), the target's policy noise and the
    actor step's; with the rows' action, reward and not-done."""
    return {
        "obs_aug": [shifted(batch.obs[rows], g), shifted(batch.obs[rows], g)],
        "next_aug": [shifted(batch.next_obs[rows], g), shifted(batch.next_obs[rows], g)],
        "eps_next": torch.randn(2 * B, A, generator=g),
        "eps_actor": torch.randn(B, A, generator=g),
        "action": batch.action[rows],
        "reward": batch.reward[rows],
        "not_done": batch.not_done[rows],
    }
