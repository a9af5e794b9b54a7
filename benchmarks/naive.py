"""The naive baseline of the benchmarks: sarl's learner with every pass done the authors' way.

``benchmarks/throughput.py`` sets its ``naive`` path against this (and so does any speed-up it
reports). The maths is the library learner's (``sarl.agent.SACAgent`` with the same objectives):
the same losses and gradients (``tests/test_agent.py``, ``tests/objectives/test_in_agent.py``);
only the passes differ, as in the authors' code (DMU-XMU/SAR):

* :class:`NaiveSACAgent`: one online-encoder call per augmentation for the critic, another pass
  of the first augmentation for the objective's features, the actor's input encoded again after
  the critic step, twice, for features and for maps (the authors' order: the actor reads the
  just-updated encoder; the library's default, ``agent.actor_features="after_critic_step"``,
  does so in one pass), and one critic-target call per next-observation augmentation;
* :class:`NaiveSAR`: every window slot encoded for the action recomputation (no deduplication of
  slots shared by overlapping windows), the CF predictor on the concatenated
  ``(B, S, state + theta)`` input;
* :class:`NaiveCRESP`: its CF predictor on the concatenated input;
* :class:`NaiveCFPredictor`: that concat predictor, with the library predictor's parameters.

CURL and DBC have no naive form of their own: their objective work is the library's, inside the
naive agent. Not a package: the benchmark scripts import it from their own folder (``import
naive``), tests by path.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
import torch.nn.functional as F

from sarl.agent import EncoderPass, SACAgent
from sarl.config import TrainConfig
from sarl.config.methods import method_options
from sarl.objectives.base import Objective, UpdateContext, make_objective
from sarl.objectives.cf import CFPredictor
from sarl.objectives.cresp import CRESP
from sarl.objectives.sar import SAR
from sarl.replay import Batch


class NaiveCFPredictor(CFPredictor):
    """:class:`~sarl.objectives.cf.CFPredictor` evaluated the plain way: every (state, theta) pair
    concatenated, ``(B, S, state_dim + theta_dim)``, then the unsplit MLP with
    ``W = [W_s W_t]`` (:meth:`~sarl.objectives.cf.CFPredictor.concat_weight`, built from the same
    parameters, so gradients reach them). Same parameters, state_dict and initialisation as the
    split predictor, same outputs; ``S`` times its first-layer cost."""

    def forward(self, state_in: torch.Tensor, theta_in: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, state_dim)``, ``(S, theta_dim)`` float -> ``(cos, sin)`` each ``(B, S, H)`` float."""
        b, s = state_in.shape[0], theta_in.shape[0]
        x = torch.cat([state_in[:, None, :].expand(b, s, -1), theta_in[None, :, :].expand(b, s, -1)], -1)
        out = self.rest(F.linear(x, self.concat_weight(), self.state_fc.bias))
        return out[..., : self.num_heads], out[..., self.num_heads :]


class NaiveSAR(SAR):
    """:class:`~sarl.objectives.sar.SAR` with the authors' passes: the policy re-run on all
    ``B*T`` window slots and the predictor on concatenated pairs (:class:`NaiveCFPredictor`)."""

    def _make_predictor(self, state_dim: int) -> CFPredictor:
        o = self.options
        return NaiveCFPredictor(state_dim, self.theta_dim, o.hidden_dim, o.depth, o.num_heads, o.activation)

    def loss(self, batch: Batch, ctx: UpdateContext) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """SAR's loss without the buffer slots of the windows (``seq_index``), which is what lets
        the library encode each unique slot once."""
        return super().loss(dataclasses.replace(batch, seq_index=None), ctx)


class NaiveCRESP(CRESP):
    """:class:`~sarl.objectives.cresp.CRESP` with its predictor on concatenated pairs."""

    def _make_predictor(self, state_dim: int, theta_dim: int) -> CFPredictor:
        c = self.cfg
        return NaiveCFPredictor(state_dim, theta_dim, c.hidden_dim, c.depth, c.num_heads, c.activation)


#: The objectives whose work has a naive form, by method name.
NAIVE_OBJECTIVES: dict[str, type[Objective]] = {"sar": NaiveSAR, "cresp": NaiveCRESP}


def make_naive_objective(
    method: str, options: dict[str, Any], obs_shape: tuple[int, ...], action_dim: int, feature_dim: int
) -> Objective | None:
    """As :func:`sarl.objectives.base.make_objective`, with :data:`NAIVE_OBJECTIVES` in place of
    the library's SAR and CRESP. Consumes the same random numbers, so under one seed it starts
    from the same parameters as the library's objective."""
    if method not in NAIVE_OBJECTIVES:
        return make_objective(method, options, obs_shape, action_dim, feature_dim)
    return NAIVE_OBJECTIVES[method](method_options(method, options), obs_shape, action_dim, feature_dim)


class NaiveSACAgent(SACAgent):
    """:class:`~sarl.agent.SACAgent` with the authors' separate encoder passes (module docstring).
    Give it a naive objective (:func:`make_naive_objective`) for the objective's work to be naive
    too; :func:`build_naive_agent` does both."""

    def _critic_features(self, obs_aug: tuple[torch.Tensor, ...]) -> EncoderPass:
        """One encoder call per augmentation, and with an objective one more on the first
        augmentation for the objective's features (no conv maps kept for the actor)."""
        b = obs_aug[0].shape[0]
        with self._autocast():
            h_all = torch.cat([self.encoder(o).float() for o in obs_aug])
            features = self.encoder(obs_aug[0]).float() if self.objective is not None else h_all[:b]
        return EncoderPass(obs_aug, features=features, features_all=h_all)

    def _actor_features(self, enc: EncoderPass) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The first augmented batch encoded again, after the critic step (and its conv maps once
        more when the actor reads maps)."""
        obs0 = enc.obs_aug[0]
        h = self.encode(obs0)
        with torch.no_grad(), self._autocast():
            maps = self.encoder.conv_maps(obs0) if self.actor.reads_maps else None
        return h, maps

    @torch.no_grad()
    def target_q(self, reward: torch.Tensor, not_done: torch.Tensor, next_aug: torch.Tensor) -> torch.Tensor:
        """:meth:`SACAgent.target_q` once per augmentation of the next observation, averaged."""
        one = super().target_q
        k = next_aug.shape[0] // reward.shape[0]
        if k == 1:
            return one(reward, not_done, next_aug)
        return torch.stack([one(reward, not_done, x) for x in next_aug.chunk(k)]).mean(0)


def build_naive_agent(
    cfg: TrainConfig, obs_shape: tuple[int, int, int], action_dim: int, device: torch.device
) -> NaiveSACAgent:
    """As :func:`sarl.build.build_agent` (the method's agent overrides included), naive: a
    :class:`NaiveSACAgent` with :func:`make_naive_objective`'s objective. Under one seed it starts
    from the same parameters as ``build_agent``'s agent."""
    objective = make_naive_objective(
        cfg.method, dict(cfg.method_options), obs_shape, action_dim, cfg.agent.feature_dim
    )
    return NaiveSACAgent(obs_shape, action_dim, cfg.agent, objective, device)
