"""SAR: option resolution, current-policy targets, gradient isolation per variant; its loss,
targets and predictor input against the authors' formula (tests/helpers/authors.py)."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
import torch.nn.functional as F

import sarl.objectives.sar as sar_mod
from helpers.authors import (
    B6,
    SAR_REF,
    _capture,
    _ctx,
    _grads,
    _infonce_heads,
    _max_diff,
    _sar_case,
    _trained,
    sar_authors,
)
from helpers.objectives import (
    FEAT,
    OBS,
    A,
    B,
    T,
    World,
    build,
    grads_all_nonzero,
    losses_around_actor_change,
    make_batch,
    make_ctx,
    make_world,
)
from sarl.nets import Actor
from sarl.objectives.base import UpdateContext, make_objective
from sarl.objectives.sar import VARIANTS, SARConfig, recompute_actions, sar_loss

SMALL = {"hidden_dim": 16, "num_theta": 8}


# ------------------------------------------------------------------------------ option resolution
def test_variant_defaults_are_the_spec_table():
    p = SARConfig().resolved()
    assert (p.theta_mode, p.target_detach, p.target_scale, p.learn_mu) == ("per_coordinate", True, 1.0, False)
    assert (p.num_heads, p.top_k, p.cosine_loss, p.aux_trains_actor_trunk) == (1, 1, "cosine", False)
    assert (p.updates_per_step, p.projection_dim, p.seq_len, p.num_theta) == (1, None, 5, 256)
    r = SARConfig(variant="reference").resolved()
    assert (r.theta_mode, r.projection_dim, r.target_detach, r.learn_mu) == ("projected", 5, False, True)
    assert r.target_scale == pytest.approx(math.pi / 2)
    assert (r.num_heads, r.top_k, r.cosine_loss, r.temperature) == (7, 5, "infonce", 0.1)
    assert (r.aux_trains_actor_trunk, r.updates_per_step, r.update_order) == (True, 1, "authors")
    assert (p.update_order, p.aux_policy_step, r.aux_policy_step) == ("one_backward", "skip", "momentum")
    assert (p.head_select, r.head_select) == ("min", "max")  # run.sh: --opt_mode max
    one = SARConfig(variant="reference", update_order="one_backward").resolved()
    assert one.aux_policy_step == "skip"  # no aux step of its own: the dependent default
    assert (p.head_rank, p.aux_copies, r.head_rank, r.aux_copies) == ("loss", 1, "surrogate", 2)
    assert r.reward_discount == pytest.approx(0.792)
    assert set(VARIANTS["paper"]) == set(VARIANTS["reference"])


def test_options_are_defined_once_as_config_fields():
    # The per-variant table is read from the fields: every variant field defaults to None and
    # carries both values; resolving fills exactly those fields (and projection_dim).
    fields = {f.name: f for f in dataclasses.fields(SARConfig)}
    variant_fields = {n for n, f in fields.items() if "paper" in f.metadata}
    assert variant_fields == set(VARIANTS["paper"])
    assert {"head_rank", "aux_copies", "theta_mode", "top_k", "head_select", "update_order"} <= variant_fields
    for n in variant_fields:
        assert fields[n].default is None
        assert VARIANTS["reference"][n] == fields[n].metadata["reference"]
    r = SARConfig(variant="reference").resolved()
    assert isinstance(r, SARConfig)
    assert r.resolved() is r  # already concrete: resolving again is the identity
    assert all(getattr(r, n) is not None for n in fields if n not in ("lr", "projection_dim"))
    assert (
        SARConfig(head_rank="loss", aux_copies=3).resolved()
        == SARConfig(head_rank="loss", aux_copies=3, variant="paper").resolved()
    )


def test_explicit_options_override_the_variant():
    o = SARConfig(variant="paper", cosine_loss="infonce", num_heads=3).resolved()
    assert o.cosine_loss == "infonce" and o.theta_mode == "per_coordinate"
    assert o.num_heads == 3 and o.top_k == 3  # own num_heads without top_k: all heads count
    o = SARConfig(variant="reference", target_detach=True, aux_trains_actor_trunk=False, top_k=2).resolved()
    assert o.target_detach and not o.aux_trains_actor_trunk and (o.num_heads, o.top_k) == (7, 2)
    o = SARConfig(theta_mode="projected").resolved()
    assert o.projection_dim == 5 and o.target_detach  # paper's detach kept, projection added
    assert SARConfig(theta_mode="projected", projection_dim=3).resolved().projection_dim == 3


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"variant": "authors"}, "variant"),
        ({"theta_mode": "flat"}, "theta_mode"),
        ({"projection_dim": 4}, "projection_dim"),
        ({"num_heads": 2, "top_k": 3}, "top_k"),
        ({"cosine_loss": "l2"}, "cosine_loss"),
        ({"reward_discount": 1.5}, "reward_discount"),
        ({"head_rank": "entropy"}, "head_rank"),
        ({"aux_copies": 0}, "aux_copies"),
        ({"action_mode": "greedy"}, "action_mode"),
    ],
)
def test_bad_options_fail_at_construction(bad, match):
    with pytest.raises(ValueError, match=match):
        SARConfig(**bad)


def test_agent_overrides_follow_the_options():
    w = make_world()
    assert build("sar", SMALL, w).agent_overrides() == {}
    # the reference variant's two batches are one update of the authors' order (aux_step_batches)
    reference = build("sar", {**SMALL, "variant": "reference"}, w)
    assert reference.agent_overrides() == {} and reference.aux_step_batches == 2
    two = build("sar", {**SMALL, "variant": "reference", "updates_per_step": 2}, w)
    assert two.agent_overrides() == {"updates_per_step": 2}


# ------------------------------------------------------------------------------ target
def _constant_policy(actor, value: torch.Tensor) -> None:
    """Make the actor's mean action tanh(mu) = ``value`` whatever the state."""
    last = actor.trunk[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias[:A] = torch.atanh(value)
        last.bias[A:] = 0.0


def test_recompute_actions_encodes_each_unique_slot_once():
    w = make_world()
    batch = make_batch(overlapping=True)
    rows = []
    hook = w.encoder.register_forward_hook(lambda m, i, o: rows.append(o.shape[0]))
    got = recompute_actions(w.encoder, w.actor, batch.seq_obs, batch.seq_index, deterministic=True)
    hook.remove()
    assert rows == [B + T - 1]  # 8 unique slots, not B * T = 20
    naive = recompute_actions(w.encoder, w.actor, batch.seq_obs, None, deterministic=True)
    torch.testing.assert_close(got, naive)
    assert got.shape == (B, T, A) and not got.requires_grad


def test_recompute_actions_skips_the_gather_when_few_slots_repeat():
    w = make_world()
    batch = make_batch()
    batch.seq_index[1, 0] = batch.seq_index[0, 1]  # one repeat in B * T = 20 slots: under a quarter
    rows = []
    hook = w.encoder.register_forward_hook(lambda m, i, o: rows.append(o.shape[0]))
    recompute_actions(w.encoder, w.actor, batch.seq_obs, batch.seq_index, deterministic=True)
    hook.remove()
    assert rows == [B * T]


def test_sampled_actions_agree_on_shared_slots():
    w = make_world()
    batch = make_batch(overlapping=True)
    a = recompute_actions(w.encoder, w.actor, batch.seq_obs, batch.seq_index, deterministic=False)
    assert torch.equal(a[0, 1], a[1, 0])  # slot 1 appears in two windows: one action for it
    assert (a.abs() < 1).all()


def test_target_is_cf_of_the_current_policys_actions():
    w = make_world()
    obj = build("sar", {**SMALL, "action_mode": "mean", "num_theta": 16}, w)
    batch = make_batch()
    act = torch.tensor([0.5, -0.25])
    _constant_policy(w.actor, act)
    ctx = make_ctx(w, batch)
    torch.manual_seed(3)
    _, m = obj.loss(batch, ctx)
    # By hand: every window's a^s is (0.5, -0.25) repeated T times, theta ~ N(0, 1) of T*|A| dims
    # is the first draw after the seed (the mean action uses no randomness).
    torch.manual_seed(3)
    theta = torch.randn(16, T * A)
    expected = torch.cos(theta @ act.repeat(T)).mean()
    assert float(m["target_cos_mean"]) == pytest.approx(float(expected), rel=1e-5)
    # The stored actions play no part; the policy does.
    batch.seq_action.uniform_(-1, 1)
    torch.manual_seed(3)
    _, m2 = obj.loss(batch, ctx)
    assert float(m2["target_cos_mean"]) == pytest.approx(float(m["target_cos_mean"]), rel=1e-6)
    _constant_policy(w.actor, torch.tensor([-0.9, 0.3]))
    torch.manual_seed(3)
    _, m3 = obj.loss(batch, ctx)
    assert abs(float(m3["target_cos_mean"]) - float(m["target_cos_mean"])) > 1e-3


def test_changing_actor_weights_changes_the_target_and_the_loss():
    (l1, m1), (l2, m2) = losses_around_actor_change("sar", SMALL, seed=5, scale=0.5)
    assert float(m1["target_cos_mean"]) != pytest.approx(float(m2["target_cos_mean"]), abs=1e-4)
    assert l1.item() != pytest.approx(l2.item(), abs=1e-5)


def test_zero_predictor_gives_hand_computed_paper_loss():
    # G == 0: MSE_cos + MSE_sin = mean(cos^2 + sin^2) = 1, and cos_sim(0, Y) = 0 -> L_CS = 1.
    w = make_world()
    obj = build("sar", SMALL, w)
    with torch.no_grad():
        obj.predictor.rest[-1].weight.zero_()
        obj.predictor.rest[-1].bias.zero_()
    batch = make_batch()
    loss, m = obj.loss(batch, make_ctx(w, batch))
    assert loss.item() == pytest.approx(2.0, abs=1e-5)
    assert float(m["mse"]) == pytest.approx(1.0, abs=1e-5) and float(m["cs"]) == pytest.approx(1.0, abs=1e-5)
    # Reference scale: MSE = (pi/2)^2 per head and copy, 5 heads counted, summed over 2 copies.
    ref = build("sar", {**SMALL, "variant": "reference", "target_detach": True}, w)
    with torch.no_grad():
        ref.predictor.rest[-1].weight.zero_()
        ref.predictor.rest[-1].bias.zero_()
    _, mr = ref.loss(batch, make_ctx(w, batch))
    assert mr["mse"] == pytest.approx(2 * 5 * (math.pi / 2) ** 2, rel=1e-5)
    one = build("sar", {**SMALL, "variant": "reference", "target_detach": True, "aux_copies": 1}, w)
    one.load_state_dict(ref.state_dict())
    _, m1 = one.loss(batch, make_ctx(w, batch))
    assert m1["mse"] == pytest.approx(5 * (math.pi / 2) ** 2, rel=1e-5)


def test_sar_loss_is_the_cf_loss_on_the_toy():
    pc = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    tc = torch.tensor([[1.0, 0.0], [1.0, -1.0]])
    loss, _ = sar_loss(pc, torch.zeros(2, 2), tc, torch.tensor([[1.0, 0.0], [0.0, 1.0]]))
    torch.testing.assert_close(loss, torch.tensor(2.0))  # 1 + 0.5 (MSE) + 0.5 (eq 12)


def test_masked_steps_do_not_matter():
    w = make_world()
    obj = build("sar", SMALL, w)
    batch = make_batch()
    batch.seq_mask[:, 3:] = False
    ctx = make_ctx(w, batch)
    torch.manual_seed(1)
    l1, _ = obj.loss(batch, ctx)
    batch.seq_reward[:, 3:] = 100.0
    batch.seq_obs[:, 3:] = 0
    torch.manual_seed(1)
    l2, _ = obj.loss(batch, ctx)
    assert l1.item() == pytest.approx(l2.item(), rel=1e-6)


# ------------------------------------------------------------------------------ gradients
def _backward(obj, w, batch):
    for m in (w.encoder, w.target_encoder, w.actor, w.critic, obj):
        m.zero_grad(set_to_none=True)
    loss, _ = obj.loss(batch, make_ctx(w, batch))
    loss.backward()


def test_paper_gradients_reach_encoder_and_own_heads_only():
    w = make_world()
    obj = build("sar", SMALL, w)
    _backward(obj, w, make_batch())
    assert grads_all_nonzero(w.encoder.parameters())
    assert grads_all_nonzero(obj.predictor.parameters())
    assert grads_all_nonzero([*obj.theta_embed.parameters(), *obj.reward_embed.parameters()])
    assert obj.theta_mu.grad is None and not obj.theta_mu.requires_grad  # theta ~ N(0, 1), fixed
    assert obj.action_proj is None
    for m in (w.actor, w.critic, w.target_encoder):
        assert all(p.grad is None for p in m.parameters())
    opt_params = {id(p) for g in obj.make_optimizer(5e-4).param_groups for p in g["params"]}
    assert opt_params.isdisjoint(id(p) for p in w.actor.parameters())


def test_reference_gradients_reach_actor_trunk_projection_and_mu():
    w = make_world()
    opts = {**SMALL, "variant": "reference", "aux_actor_layer": "first_layer", "update_order": "one_backward"}
    obj = build("sar", {**opts, "aux_policy_step": "skip"}, w)
    assert obj.predictor.state_dim == w.actor.trunk[0].out_features + T  # reads the actor trunk
    _backward(obj, w, make_batch())
    assert grads_all_nonzero(w.encoder.parameters())
    assert grads_all_nonzero(obj.predictor.parameters())
    assert grads_all_nonzero(w.actor.trunk[0].parameters())
    assert grads_all_nonzero(obj.action_proj.parameters())  # target not detached
    assert obj.theta_mu.grad is not None and obj.theta_mu.grad.abs().sum() > 0  # mu learned
    assert all(p.grad is None for p in w.actor.trunk[1:].parameters())
    assert all(p.grad is None for p in w.critic.parameters())
    assert all(p.grad is None for p in w.target_encoder.parameters())
    opt_params = {id(p) for g in obj.make_optimizer(5e-4).param_groups for p in g["params"]}
    assert {id(p) for p in w.actor.trunk[0].parameters()} <= opt_params
    assert not any(k.startswith("_agent_modules") or "actor" in k for k in obj.state_dict())


def _own_head_world() -> tuple:
    """The tiny world with the actor's own projection on the conv maps (``actor_head="own"``)."""
    w = make_world()
    torch.manual_seed(5)
    w.actor = Actor(FEAT, A, hidden_dim=16, repr_dim=w.encoder.repr_dim)
    return w


def _maps_ctx(w, batch):
    ctx = make_ctx(w, batch)
    ctx.policy_input = w.encoder.conv_maps
    return ctx


def test_reference_reads_the_actors_own_projection_and_trains_it():
    w = _own_head_world()
    # one backward: SAR's optimizer holds the actor's projection (the authors' order: the actor's)
    one = {"aux_copies": 1, "update_order": "one_backward", "aux_policy_step": "skip"}
    obj = build("sar", {**SMALL, "variant": "reference", **one}, w)
    assert obj.options.aux_actor_layer == "projection"
    assert obj.predictor.state_dim == FEAT + T  # the actor's feature_dim-wide projection
    batch = make_batch()
    for m in (w.encoder, w.actor, w.critic, obj):
        m.zero_grad(set_to_none=True)
    obj.loss(batch, _maps_ctx(w, batch))[0].backward()
    assert grads_all_nonzero([*w.encoder.convs.parameters(), *w.actor.head.parameters()])
    # The encoder's own head (the critic's projection) and the policy MLP get nothing.
    assert all(p.grad is None for p in [*w.encoder.fc.parameters(), *w.encoder.ln.parameters()])
    assert all(p.grad is None for p in w.actor.trunk.parameters())
    opt_params = {id(p) for g in obj.make_optimizer(5e-4).param_groups for p in g["params"]}
    assert {id(p) for p in w.actor.head.parameters()} <= opt_params
    assert opt_params.isdisjoint(id(p) for p in w.actor.trunk.parameters())
    assert not any("actor" in k for k in obj.state_dict())
    authors = build("sar", {**SMALL, "variant": "reference", "aux_copies": 1}, w)
    opt_params = {id(p) for g in authors.make_optimizer(5e-4).param_groups for p in g["params"]}
    assert opt_params.isdisjoint(id(p) for p in w.actor.parameters())


def test_projection_without_an_actor_projection_reads_the_features():
    w = make_world()  # a shared actor head: the policy MLP reads the encoder's features
    obj = build("sar", {**SMALL, "variant": "reference"}, w)
    assert obj.predictor.state_dim == FEAT + T
    _backward(obj, w, make_batch())
    assert grads_all_nonzero(w.encoder.parameters())
    assert all(p.grad is None for p in w.actor.parameters())


def test_mixed_projection_with_detached_target_trains_no_projection():
    w = make_world()
    obj = build("sar", {**SMALL, "theta_mode": "projected"}, w)
    _backward(obj, w, make_batch())
    assert all(p.grad is None for p in obj.action_proj.parameters())
    assert grads_all_nonzero(w.encoder.parameters())
    assert all(p.grad is None for p in w.actor.parameters())


def test_reference_heads_and_infonce_metrics():
    w = make_world()
    obj = build("sar", {**SMALL, "variant": "reference"}, w)
    assert obj.predictor.rest[-1].out_features == 14  # 7 (cos, sin) pairs
    batch = make_batch()
    loss, m = obj.loss(batch, make_ctx(w, batch))
    assert torch.isfinite(loss) and {"mse", "infonce", "infonce_acc", "theta_mu_norm"} <= set(m)
    assert 0.0 <= m["infonce_acc"] <= 1.0


def test_needs_windows_and_bind():
    w = make_world()
    obj = build("sar", SMALL, w)
    batch = make_batch()
    batch.seq_obs = None
    with pytest.raises(ValueError, match="sample_sequences"):
        obj.loss(batch, make_ctx(w, make_batch()))
    one = {"update_order": "one_backward", "aux_policy_step": "skip"}
    unbound = make_objective("sar", {**SMALL, "variant": "reference", **one}, OBS, A, FEAT)
    with pytest.raises(RuntimeError, match="bind"):
        unbound.make_optimizer(1e-3)


# ---------------------------------------------- against the authors' code (tests/helpers/authors.py)


def test_sar_reference_keeps_the_authors_infonce_heads_and_their_gradients(monkeypatch):
    obj, w, batch, ctx, seed, (loss, _, pc, ps, tc, ts) = _sar_case(monkeypatch, SAR_REF, 1, want_differ=True)
    assert obj.options.head_rank == "surrogate"
    authors = sar_authors(pc, ps, tc, ts, copies=1, k=5, temperature=0.1)
    by_ce = sar_authors(pc, ps, tc, ts, copies=1, k=5, temperature=0.1, rank="ce")
    assert authors.cl_heads != by_ce.cl_heads  # the batch separates the two rankings
    # Which heads each setting keeps (read off the InfoNCE gradient, not from a returned index).
    assert _infonce_heads(pc, ps, tc, ts, 1, top_k=5, head_rank="surrogate") == authors.cl_heads
    assert _infonce_heads(pc, ps, tc, ts, 1, top_k=5, head_rank="loss") == by_ce.cl_heads
    # Gradients on the encoder features and on everything the aux optimizer steps.
    inputs = [ctx.features, *_trained(obj, w)]
    got = _grads(loss, inputs)
    assert _max_diff(got, _grads(authors.loss, inputs)) < 1e-6
    # sarl's loss value: their MSE plus the cross-entropy their stand-in is the gradient of.
    assert abs(loss.item() - authors.loss_ce.item()) < 1e-5
    # The paper variant's ranking on the same batch keeps other heads: other encoder gradients.
    ce_obj = build("sar", {**SAR_REF, "aux_copies": 1, "head_rank": "loss"}, w)
    ce_obj.load_state_dict(obj.state_dict())
    torch.manual_seed(seed)
    ce_loss, _ = ce_obj.loss(batch, ctx)
    ce_inputs = [ctx.features, *_trained(ce_obj, w)]
    assert _max_diff(_grads(ce_loss, ce_inputs), _grads(by_ce.loss, inputs)) < 1e-6
    assert float((_grads(ce_loss, [ctx.features])[0] - got[0]).abs().max()) > 1e-4


def test_sar_reference_two_copies_is_the_authors_update(monkeypatch):
    obj, w, batch, ctx, seed, (loss, metrics, pc, ps, tc, ts) = _sar_case(
        monkeypatch, SAR_REF, 2, want_differ=True
    )
    assert obj.options.aux_copies == 2 and obj.options.infonce_rows == "authors" and pc.shape[0] == 2 * B6
    authors = sar_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1)
    # The MSE term: their sum over both copies (num_aug times the mean over 2B rows), heads ranked once.
    assert float(metrics["mse"]) == pytest.approx(float(authors.mse.detach()), rel=1e-6)
    one = sar_authors(pc[:B6], ps[:B6], tc, ts, copies=1, k=5, temperature=0.1)
    assert 1.5 < float(authors.mse.detach()) / float(one.mse.detach()) < 2.5  # about twice one copy's
    # Their InfoNCE rows: the kept heads, the loss value and the gradients.
    kw = {"top_k": 5, "head_rank": "surrogate", "infonce_rows": "authors"}
    assert _infonce_heads(pc, ps, tc, ts, 2, **kw)[:1] == authors.cl_heads
    assert abs(loss.item() - authors.loss_ce.item()) < 1e-5
    inputs = [ctx.features_all, *_trained(obj, w)]
    got = _grads(loss, inputs)
    assert _max_diff(got, _grads(authors.loss, inputs)) < 1e-6
    # Both copies reach the encoder: the second copy's rows get gradient too.
    assert float(got[0][B6:].abs().sum()) > 0


def test_sar_per_copy_infonce_rows_option(monkeypatch):
    obj, w, batch, ctx, seed, (loss, metrics, pc, ps, tc, ts) = _sar_case(
        monkeypatch, {**SAR_REF, "infonce_rows": "per_copy"}, 2, want_differ=True
    )
    assert obj.options.infonce_rows == "per_copy"
    per_copy = sar_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1, rows="per_copy")
    authors = sar_authors(pc, ps, tc, ts, copies=2, k=5, temperature=0.1)
    inputs = [ctx.features_all, *_trained(obj, w)]
    got = _grads(loss, inputs)
    assert abs(loss.item() - per_copy.loss_ce.item()) < 1e-5
    assert _max_diff(got, _grads(per_copy.loss, inputs)) < 1e-6
    # The two row sets give other feature gradients on this batch.
    assert float((got[0] - _grads(authors.loss, inputs)[0]).abs().max()) > 1e-4
    # With one copy both settings are the same rows.
    assert sar_mod.SARConfig(variant="paper").resolved().infonce_rows == "per_copy"
    with pytest.raises(ValueError, match=r"infonce_rows='mixed' is not valid; valid: \['per_copy'"):
        sar_mod.SARConfig(infonce_rows="mixed")


def _their_actor_state(w: World, views: list[torch.Tensor]) -> torch.Tensor:
    """DMU-XMU/SAR ``actor.forward_trunk(extr(aug_o))`` from the weights: the encoder's four
    convolutions (ReLU, the first on obs / 255), flattened, then the actor's Linear, LayerNorm,
    tanh. ``views`` stacked augmentation-major."""
    x = torch.cat(views).float() / 255.0
    for conv in w.encoder.convs[0::2]:
        x = torch.relu(F.conv2d(x, conv.weight, conv.bias, conv.stride))
    fc, ln = w.actor.head.fc, w.actor.head.ln
    return torch.tanh(
        F.layer_norm(F.linear(x.flatten(1), fc.weight, fc.bias), (fc.out_features,), ln.weight, ln.bias)
    )


@pytest.mark.parametrize("copies", [1, 2])
def test_sar_reference_predictor_reads_the_actors_projection_as_the_authors(monkeypatch, copies):
    w = make_world(3)
    torch.manual_seed(7)
    w.actor = Actor(w.actor.trunk[0].in_features, A, hidden_dim=16, repr_dim=w.encoder.repr_dim)
    obj = build("sar", {**SAR_REF, "aux_copies": copies}, w)
    assert obj.options.aux_trains_actor_trunk and obj.options.aux_actor_layer == "projection"
    batch = make_batch(b=B6, seed=3)
    views = [batch.obs, torch.flip(batch.obs, dims=[-1])][:copies]
    maps = w.encoder.conv_maps(torch.cat(views))
    feats = w.encoder.head(maps)
    ctx = UpdateContext(
        augment=lambda x: x,
        features=feats[:B6],
        obs_aug=batch.obs,
        step=0,
        discount=0.99,
        policy_input=w.encoder.conv_maps,
        features_all=feats,
        maps_all=maps,
    )
    seen_loss = _capture(monkeypatch, sar_mod, "sar_loss")
    seen_pred: dict = {}
    forward = obj.predictor.forward
    monkeypatch.setattr(obj.predictor, "forward", lambda *a: seen_pred.setdefault("args", a) and forward(*a))
    torch.manual_seed(1)
    loss, _ = obj.loss(batch, ctx)
    state_in, theta_in = seen_pred["args"]
    _, _, tc, ts = seen_loss["args"]
    theirs = _their_actor_state(w, views)  # (C*B, feature_dim)
    assert theirs.shape[1] == w.actor.head.fc.out_features
    assert float((state_in[:, : theirs.shape[1]] - theirs).detach().abs().max()) < 1e-5  # (fp32 conv orders)
    # Their loss on their actor state: the same predictor, reward embedding, theta and targets.
    pc, ps = forward(torch.cat([theirs, state_in[:, theirs.shape[1] :]], -1), theta_in)
    authors = sar_authors(pc, ps, tc, ts, copies=copies, k=5, temperature=0.1)
    trained = [*w.encoder.convs.parameters(), *w.actor.head.parameters(), *obj.predictor.parameters()]
    got = _grads(loss, trained)
    # 1e-5, not 1e-6: the two conv stacks round differently (sarl folds 1/255 into the first
    # weight, theirs divides the observation), and the conv weights' gradients sum many terms.
    assert _max_diff(got, _grads(authors.loss, trained)) < 1e-5
    assert abs(loss.item() - authors.loss_ce.item()) < 1e-5
    # Their aux step trains the convolutions and the actor's projection, not the critic's.
    untouched = [*w.encoder.fc.parameters(), *w.encoder.ln.parameters(), *w.actor.trunk.parameters()]
    assert all(g is None for g in _grads(loss, untouched))


def test_second_copy_comes_from_the_agents_pass_or_is_encoded_once(monkeypatch):
    w = make_world()
    obj = build("sar", {**SMALL, "variant": "reference"}, w)
    batch = make_batch()
    calls: list[int] = []
    hook = w.encoder.register_forward_hook(lambda m, i, o: calls.append(o.shape[0]))
    ctx = _ctx(w, batch, 2)
    calls.clear()
    obj.loss(batch, ctx)
    with_all = list(calls)
    ctx.features_all = None
    calls.clear()
    obj.loss(batch, ctx)
    hook.remove()
    t = batch.seq_obs.shape[1]
    # Action recomputation encodes the B*T window slots either way; only the fallback adds one pass.
    assert with_all == [batch.obs.shape[0] * t]
    assert sorted(calls) == sorted([batch.obs.shape[0], batch.obs.shape[0] * t])


def test_sar_paper_form_is_eqs_11_12(monkeypatch):
    seen = _capture(monkeypatch, sar_mod, "sar_loss")
    w = make_world()
    obj = build("sar", SMALL, w)
    batch = make_batch(b=B6)
    ctx = _ctx(w, batch, 1)
    loss, _ = obj.loss(batch, ctx)
    pc, ps, tc, ts = (x[..., 0] if x.ndim == 3 else x for x in seen["args"])
    mse = ((pc - tc) ** 2).mean() + ((ps - ts) ** 2).mean()  # eq 11
    cs = 1 - (pc * tc).sum(1).div(pc.norm(dim=1) * tc.norm(dim=1)).mean()  # eq 12
    assert abs(loss.item() - (mse + cs).item()) < 1e-6
    inputs = [ctx.features, *_trained(obj, w)]
    assert _max_diff(_grads(loss, inputs), _grads(mse + cs, inputs)) < 1e-6


def test_sar_targets_are_the_authors_calc_psi(monkeypatch):
    seen = _capture(monkeypatch, sar_mod, "sar_loss")
    w = make_world(1)
    obj = build("sar", {**SAR_REF, "aux_copies": 1}, w)
    batch = make_batch(b=B6)
    torch.manual_seed(4)
    obj.loss(batch, _ctx(w, batch, 1))
    _, _, t_cos, t_sin = seen["args"]
    # By hand: the policy's mean actions on every window slot, their learned projection, theta drawn
    # first (mu + N(0, 1) noise), then pi/2 (cos, sin) of the (S, B) inner products.
    with torch.no_grad():
        b, t = batch.seq_obs.shape[:2]
        mu, _ = w.actor(w.encoder(batch.seq_obs.flatten(0, 1)))
        a_seq = torch.tanh(mu).view(b, t, -1)
        torch.manual_seed(4)
        omega = obj.theta_mu + torch.randn(8, obj.theta_dim)
        inner = omega @ obj.action_proj(a_seq.view(b, -1)).t()
    assert float((t_cos.detach().t() - math.pi / 2 * torch.cos(inner)).abs().max()) < 1e-6
    assert float((t_sin.detach().t() - math.pi / 2 * torch.sin(inner)).abs().max()) < 1e-6


def test_the_resolved_options_type_names_every_sar_option_and_fills_in_the_variant_fields():
    """``SAROptions`` (what ``resolved()`` returns, to the type checker) declares exactly
    SARConfig's fields (and the class's ``prefix``), and a *variant* field's type there has no
    ``None``."""
    declared = sar_mod.SAROptions.__annotations__
    fields = {f.name: f.type for f in dataclasses.fields(SARConfig)}
    assert set(declared) == set(fields) | {"prefix"}
    for name in VARIANTS["paper"]:
        assert "None" in fields[name], name
        assert "None" not in declared[name] or name == "projection_dim", name
    r = SARConfig().resolved()
    assert all(getattr(r, name) is not None for name in VARIANTS["paper"] if name != "projection_dim")
