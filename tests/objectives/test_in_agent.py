"""Every objective inside the real learner (sarl.agent.SACAgent) on a tiny replay buffer."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from conftest import benchmark_module
from helpers.authors import SMALL
from helpers.objectives import OBS, A, tiny_buffer
from sarl.agent import SACAgent
from sarl.build import build_agent
from sarl.config import AgentConfig, TrainConfig
from sarl.objectives.base import UpdateContext, make_objective
from sarl.objectives.cf import CFPredictor

TINY = AgentConfig(hidden_dim=16, num_filters=4, feature_dim=8, batch_size=6)
CASES = {
    "sar-paper": ("sar", {"hidden_dim": 16, "num_theta": 8}),
    "sar-reference": ("sar", {"variant": "reference", "hidden_dim": 16, "num_theta": 8}),
    "cresp": ("cresp", {"hidden_dim": 16, "num_theta": 8}),
    "curl": ("curl", {}),
    "dbc": ("dbc", {"transition_width": 16, "reward_width": 16}),
}


def _agent(method: str, options: dict) -> SACAgent:
    torch.manual_seed(0)
    obj = make_objective(method, options, OBS, A, TINY.feature_dim)
    return SACAgent(OBS, A, TINY, obj)


@pytest.mark.parametrize("case", sorted(CASES))
def test_one_update_with_each_method(case):
    method, options = CASES[case]
    agent = _agent(method, options)
    buf = tiny_buffer()
    # The agent's own sampling: windows carry only the observation stacks the objective declares
    # it reads (window_obs), so an objective reading another one would fail here.
    batch = agent.sample(buf)
    want = {"sar": ("seq_obs",), "cresp": (), "curl": (), "dbc": ()}[method]
    assert agent.window_obs == want
    for name in ("seq_obs", "seq_next_obs"):
        assert (getattr(batch, name) is not None) == (name in want), name
    own = [p.detach().clone() for p in agent.objective.parameters() if p.requires_grad]
    enc = [p.detach().clone() for p in agent.encoder.parameters()]
    metrics = agent.update(batch)
    keys = [k for k in metrics if k.startswith(f"aux/{method}/")]
    assert f"aux/{method}/loss" in keys and len(keys) > 1
    assert all(math.isfinite(v) for v in metrics.values())
    assert all(
        not torch.equal(a, p)
        for a, p in zip(own, [p for p in agent.objective.parameters() if p.requires_grad], strict=True)
    )
    assert any(not torch.equal(a, p) for a, p in zip(enc, agent.encoder.parameters(), strict=True))
    metrics = agent.update(batch)  # second update (no actor step): still finite
    assert all(math.isfinite(v) for v in metrics.values())


def test_reference_sar_steps_the_actors_projection_through_the_aux_loss():
    agent = _agent(*CASES["sar-reference"])
    assert agent.actor.reads_maps  # agent.actor_head="own": the actor has its own projection
    agent.num_updates = 1  # odd update: no actor step, so only the aux loss moves the actor
    head = [p.detach().clone() for p in agent.actor.head.parameters()]
    trunk = [p.detach().clone() for p in agent.actor.trunk.parameters()]
    seen = {}
    orig = agent.objective.loss
    agent.objective.loss = lambda batch, ctx: seen.setdefault("ctx", ctx) and orig(batch, ctx)
    agent.update(agent.sample(tiny_buffer()))  # the authors' order: two batches
    # The conv maps of the critic's two copies, encoded again for the aux step, reach the
    # objective with their gradient; the policy MLP, never stepped yet, is left alone.
    ctx = seen["ctx"]
    assert ctx.maps_all.shape[0] == TINY.aug_m * TINY.batch_size and ctx.maps_all.requires_grad
    assert all(not torch.equal(a, p) for a, p in zip(head, agent.actor.head.parameters(), strict=True))
    assert all(torch.equal(a, p) for a, p in zip(trunk, agent.actor.trunk.parameters(), strict=True))


def test_reference_sar_first_layer_option_steps_the_actor_trunks_first_layer():
    method, options = CASES["sar-reference"]
    agent = _agent(method, {**options, "aux_actor_layer": "first_layer"})
    agent.num_updates = 1
    first = [p.detach().clone() for p in agent.actor.trunk[0].parameters()]
    rest = [p.detach().clone() for p in [*agent.actor.trunk[1:].parameters(), *agent.actor.head.parameters()]]
    agent.update(agent.sample(tiny_buffer()))
    assert all(not torch.equal(a, p) for a, p in zip(first, agent.actor.trunk[0].parameters(), strict=True))
    now = [*agent.actor.trunk[1:].parameters(), *agent.actor.head.parameters()]
    assert all(torch.equal(a, p) for a, p in zip(rest, now, strict=True))


def test_paper_sar_leaves_actor_alone_on_odd_updates():
    agent = _agent(*CASES["sar-paper"])
    agent.num_updates = 1
    before = [p.detach().clone() for p in agent.actor.parameters()]
    agent.update(tiny_buffer().sample_sequences(TINY.batch_size, 5))
    assert all(torch.equal(a, p) for a, p in zip(before, agent.actor.parameters(), strict=True))


def test_reference_override_reaches_the_agent_config_and_checkpoints_round_trip():
    method, options = CASES["sar-reference"]
    cfg = TrainConfig(agent=TINY, method=method, method_options=options)
    agent = build_agent(cfg, OBS, A, torch.device("cpu"))
    assert agent.cfg.updates_per_step == 1 and agent.objective.aux_step_batches == 2
    agent.update(agent.sample(tiny_buffer()))
    other = build_agent(cfg, OBS, A, torch.device("cpu"))
    other.load_full_state_dict(agent.full_state_dict())
    for a, b in zip(agent.state_dict().values(), other.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_every_method_runs_under_the_bf16_fast_path():
    cfg = dataclasses.replace(TINY, precision="bf16", channels_last=True)
    buf = tiny_buffer()
    for method, options in CASES.values():
        torch.manual_seed(0)
        agent = SACAgent(OBS, A, cfg, make_objective(method, options, OBS, A, cfg.feature_dim))
        metrics = agent.update(agent.sample(buf))
        assert all(math.isfinite(v) for v in metrics.values()) and f"aux/{method}/loss" in metrics


@pytest.mark.parametrize("case", ["sar-paper", "sar-reference", "cresp"])
def test_naive_path_gives_the_objective_the_same_loss_and_gradients(case):
    # benchmarks/naive.py's objectives (SAR: every window slot encoded; SAR and CRESP: the CF
    # predictor on concatenated (state, theta) pairs) against the library's, on overlapping
    # windows: the same loss and the same gradients. Mean actions: with sampled ones the naive path
    # draws one sample per occurrence of a slot, the shared one per slot.
    naive_mod = benchmark_module("naive")
    method, options = CASES[case]
    options = {**options, "action_mode": "mean"} if method == "sar" else options
    shared = _agent(method, options)
    torch.manual_seed(0)
    naive = naive_mod.NaiveSACAgent(
        OBS, A, TINY, naive_mod.make_naive_objective(method, options, OBS, A, TINY.feature_dim)
    )
    assert isinstance(naive.objective.predictor, naive_mod.NaiveCFPredictor)
    assert type(shared.objective.predictor) is CFPredictor
    # Under one seed both start from the same parameters, in the same state_dict layout.
    sd_shared, sd_naive = shared.state_dict(), naive.state_dict()
    assert list(sd_shared) == list(sd_naive)
    assert all(torch.equal(sd_shared[k], sd_naive[k]) for k in sd_shared)
    batch = tiny_buffer().sample_sequences(TINY.batch_size, 5)
    b, t = batch.seq_index.shape
    unique = batch.seq_index.unique().numel()
    assert 4 * unique <= 3 * b * t  # a quarter of the slots or more repeat: the shared path deduplicates
    results, passes = [], []
    for agent in (shared, naive):
        rows: list[int] = []
        conv_maps = agent.encoder.conv_maps
        agent.encoder.conv_maps = lambda x, f=conv_maps, rows=rows: rows.append(x.shape[0]) or f(x)
        ctx = UpdateContext(
            augment=agent.augment,
            features=agent.encoder(batch.obs),
            obs_aug=batch.obs,
            step=0,
            discount=0.99,
            policy_input=agent.policy_input,
        )
        torch.manual_seed(3)
        loss, _ = agent.objective.loss(batch, ctx)
        params = [
            p
            for p in [*agent.objective.parameters(), *agent.encoder.parameters(), *agent.actor.parameters()]
            if p.requires_grad
        ]
        results.append((loss.detach(), torch.autograd.grad(loss, params, allow_unused=True)))
        passes.append(rows)
    (ls, gs), (ln, gn) = results
    torch.testing.assert_close(ls, ln, rtol=1e-5, atol=1e-6)
    assert sum(g is not None and bool(g.abs().sum() > 0) for g in gs) > 0
    for a, g in zip(gs, gn, strict=True):
        assert (a is None) == (g is None)
        if a is not None:
            torch.testing.assert_close(a, g, rtol=1e-4, atol=1e-6)
    # The encoder passes: the features (and the copies past the first, encoded by the objective as
    # this context has no features_all; SAR reference reads the actor's projection of the copies'
    # conv maps, which this context lacks too: one pass per copy), then SAR's action
    # recomputation, on each unique window slot (shared) or on all B*T of them (naive); CRESP
    # recomputes nothing.
    opts = getattr(shared.objective, "options", shared.objective.cfg)
    maps_read = method == "sar" and opts.aux_trains_actor_trunk
    copies = [b] * (opts.aux_copies + 1 if maps_read else opts.aux_copies)
    assert passes == ([copies + [unique], copies + [b * t]] if method == "sar" else [copies, copies])


# ---------------------------------------------- against the authors' code (tests/helpers/authors.py)


def test_agent_hands_its_augmented_copies_to_the_objective():
    cfg = AgentConfig(hidden_dim=16, num_filters=4, feature_dim=8, batch_size=6)
    naive = benchmark_module("naive")  # and so does benchmarks/naive.py's baseline agent
    # one backward: the critic's own pass; the authors' order (two batches): the aux step's pass
    orders = [({"update_order": "one_backward", "aux_policy_step": "skip"}, 6), ({}, 12)]
    cases = [
        (m, c, o, n)
        for m, c in ((make_objective, SACAgent), (naive.make_naive_objective, naive.NaiveSACAgent))
        for o, n in orders
    ]
    for make, agent_cls, order, rows in cases:
        torch.manual_seed(0)
        obj = make("sar", {**SMALL, "variant": "reference", **order}, OBS, 2, cfg.feature_dim)
        agent = agent_cls(OBS, 2, cfg, obj)
        seen = {}
        orig = obj.loss

        def spy(batch, ctx, orig=orig, seen=seen):
            seen["ctx"] = ctx
            return orig(batch, ctx)

        obj.loss = spy
        metrics = agent.update(tiny_buffer().sample_sequences(rows, 5))
        ctx = seen["ctx"]
        assert ctx.features_all.shape == (cfg.aug_m * 6, cfg.feature_dim)
        torch.testing.assert_close(ctx.features_all[:6], ctx.features)
        assert math.isfinite(float(metrics["aux/sar/mse"]))
