"""The learner: augmentation, DrQ target, gradient isolation, save/load, NaN handling, its config."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from conftest import benchmark_module
from sarl.agent import NonFiniteLossError, SACAgent, check_finite_losses, native_bf16, resolve_precision
from sarl.augment import random_shift
from sarl.checkpoint import load_checkpoint, save_checkpoint
from sarl.config import (
    AgentConfig,
    DMCEnvConfig,
    TrainConfig,
    apply_overrides,
    to_dict,
    train_config_from_dict,
)
from sarl.logger import MetricMeans
from sarl.replay import Batch
from sarl.rundir import RunDir, resume_conflicts

OBS = (9, 20, 20)
A = 2
SMALL = AgentConfig(hidden_dim=32, batch_size=8, num_filters=8)


def make_batch(b: int = 8, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randint(0, 256, (b, *OBS), dtype=torch.uint8, generator=g),
        action=torch.rand(b, A, generator=g) * 2 - 1,
        reward=torch.rand(b, generator=g),
        not_done=torch.ones(b),
        next_obs=torch.randint(0, 256, (b, *OBS), dtype=torch.uint8, generator=g),
        index=torch.arange(b),
    )


def test_random_shift_equals_replicate_pad_and_crop():
    x = torch.randint(0, 256, (5, 3, 7, 9), dtype=torch.uint8)
    shifts = torch.tensor([[-4, 0], [4, 4], [0, -3], [2, -4], [0, 0]])
    out = random_shift(x, 4, shifts=shifts)
    padded = F.pad(x.float(), (4, 4, 4, 4), mode="replicate")
    for n, (dy, dx) in enumerate(shifts.tolist()):
        crop = padded[n, :, 4 + dy : 4 + dy + 7, 4 + dx : 4 + dx + 9]
        assert torch.equal(out[n].float(), crop)
    assert out.dtype == torch.uint8
    # random offsets stay within the pad: every output row/col exists in the padded image.
    r = random_shift(x, 2)
    assert r.shape == x.shape
    # channels_last input (the fast path): same values, and the result stays channels_last.
    out_cl = random_shift(x.contiguous(memory_format=torch.channels_last), 4, shifts=shifts)
    assert torch.equal(out_cl, out)
    assert out_cl.is_contiguous(memory_format=torch.channels_last) and not out_cl.is_contiguous()


def test_drq_target_averages_over_augmentations():
    torch.manual_seed(0)
    agent = SACAgent(OBS, A, AgentConfig(hidden_dim=32, num_filters=8, log_std_min=-30.0, log_std_max=-30.0))
    with torch.no_grad():
        agent.log_alpha.fill_(-200.0)  # alpha ~ 0 and std ~ 0: the target is deterministic
    b = make_batch()
    aug1 = random_shift(b.next_obs, 4, shifts=torch.full((8, 2), 3))
    aug2 = random_shift(b.next_obs, 4, shifts=torch.full((8, 2), -3))

    def v(obs):
        with torch.no_grad():
            a = torch.tanh(agent.actor(agent.policy_input(obs))[0])  # the policy on the online encoder
            q1, q2 = agent.critic_target(agent.target_encoder(obs), a)
            return torch.min(q1, q2).squeeze(1)

    y = agent.target_q(b.reward, b.not_done, torch.cat([aug1, aug2]))
    expected = b.reward + 0.99 * (v(aug1) + v(aug2)) / 2
    torch.testing.assert_close(y, expected, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(y, b.reward + 0.99 * v(aug1))  # the second view matters
    # not_done = 0 leaves the reward only
    y0 = agent.target_q(b.reward, torch.zeros(8), torch.cat([aug1, aug2]))
    torch.testing.assert_close(y0, b.reward)


def _params(m):
    return [p.detach().clone() for p in m.parameters()]


def _changed(before, m):
    return [not torch.equal(a, p) for a, p in zip(before, m.parameters(), strict=True)]


def test_actor_loss_reaches_neither_encoder_nor_critic():
    torch.manual_seed(1)
    agent = SACAgent(OBS, A, dataclasses.replace(SMALL, actor_head="shared"))  # "own": test below
    h = agent.encode(make_batch().obs).detach().requires_grad_(False)
    enc, cri, act = _params(agent.encoder), _params(agent.critic), _params(agent.actor)
    agent.zero_grad(set_to_none=True)
    agent._actor_step(h)
    assert all(p.grad is None for p in agent.encoder.parameters())
    assert all(p.grad is None for p in agent.critic.parameters())
    assert not any(_changed(enc, agent.encoder)) and not any(_changed(cri, agent.critic))
    assert all(_changed(act, agent.actor))


def test_critic_loss_reaches_encoder_and_critic_not_actor():
    torch.manual_seed(2)
    agent = SACAgent(OBS, A, SMALL)
    agent.num_updates = 1  # an odd update: no actor step, no target EMA
    enc, cri, act = _params(agent.encoder), _params(agent.critic), _params(agent.actor)
    tenc = _params(agent.target_encoder)
    m = agent.update(make_batch())
    assert all(_changed(enc, agent.encoder)), "critic loss must train every encoder parameter"
    assert all(_changed(cri, agent.critic))
    assert not any(_changed(act, agent.actor))
    assert not any(_changed(tenc, agent.target_encoder))
    assert "train/actor_loss" not in m and m["train/critic_loss"] > 0
    m = agent.update(make_batch(seed=1))  # even update: actor + EMA
    assert "train/actor_loss" in m and math.isclose(m["train/alpha"], agent.alpha.item(), rel_tol=1e-6)
    assert all(_changed(act, agent.actor)) and all(_changed(tenc, agent.target_encoder))


def test_precision_auto_is_bf16_only_where_the_hardware_has_it():
    cpu = torch.device("cpu")
    assert resolve_precision("fp32", cpu) == "fp32" and resolve_precision("bf16", cpu) == "bf16"
    assert resolve_precision("auto", cpu) == ("bf16" if native_bf16(cpu) else "fp32")
    with pytest.raises(ValueError, match="unknown precision 'fp16'; use fp32, bf16 or auto"):
        resolve_precision("fp16", cpu)
    assert native_bf16(torch.device("meta")) is False
    # The learner fixes "auto" when it is built; what it computes follows from that.
    agent = SACAgent((9, 84, 84), 1, AgentConfig(hidden_dim=32, num_filters=8, precision="auto"))
    assert agent.cfg.precision == resolve_precision("auto", cpu)
    with agent._autocast():
        assert torch.is_autocast_enabled("cpu") == (agent.cfg.precision == "bf16")


def test_onednn_bf16_probe_reports_the_cpus_instruction_sets():
    """The fused conv+ReLU of the bf16 fast path is oneDNN's, which needs AVX-512 (BW, VL, DQ) or
    AVX-NE-CONVERT; elsewhere (an AVX2-only CPU) the encoder takes PyTorch's own bf16 conv, and the
    bf16 tests below run there too."""
    from sarl.nets import onednn_bf16

    cpuinfo = Path("/proc/cpuinfo")
    if not cpuinfo.exists():
        pytest.skip("no /proc/cpuinfo to compare with")
    flags = set(cpuinfo.read_text().split())
    want = {"avx512bw", "avx512vl", "avx512dq"} <= flags or "avx_ne_convert" in flags
    assert onednn_bf16() is want


def test_ema_rates():
    torch.manual_seed(3)
    agent = SACAgent(OBS, A, SMALL)
    with torch.no_grad():
        for p in agent.critic.parameters():
            p.add_(1.0)
        for p in agent.encoder.parameters():
            p.add_(1.0)
    tc, te = _params(agent.critic_target), _params(agent.target_encoder)
    from sarl.agent import soft_update

    soft_update(agent.critic_target, agent.critic, 0.01)
    soft_update(agent.target_encoder, agent.encoder, 0.05)
    for old, p, src in zip(tc, agent.critic_target.parameters(), agent.critic.parameters(), strict=True):
        torch.testing.assert_close(p, 0.99 * old + 0.01 * src)
    for old, p, src in zip(te, agent.target_encoder.parameters(), agent.encoder.parameters(), strict=True):
        torch.testing.assert_close(p, 0.95 * old + 0.05 * src)


def test_own_actor_head_is_trained_by_the_actor_loss_only():
    """actor_head="own" (DrQ's layout): the actor reads the detached conv maps through its own
    Linear + LayerNorm; the critic loss never reaches that projection, the actor loss never
    reaches the encoder, and acting/targets use it."""
    torch.manual_seed(5)
    agent = SACAgent(OBS, A, AgentConfig(hidden_dim=32, batch_size=8, num_filters=8, actor_head="own"))
    assert agent.actor.reads_maps and agent.actor.head.fc.in_features == agent.encoder.repr_dim
    head = _params(agent.actor.head)
    agent.num_updates = 1  # odd: critic only
    agent.update(make_batch())
    assert not any(_changed(head, agent.actor.head))
    m = agent.update(make_batch(seed=1))  # even: actor too
    assert "train/actor_loss" in m and all(_changed(head, agent.actor.head))
    # The actor step alone: it moves the actor's projection, and nothing of encoder or critic.
    obs = make_batch().obs
    maps = agent.encoder.conv_maps(obs).detach()
    enc, cri, head = _params(agent.encoder), _params(agent.critic), _params(agent.actor.head)
    agent.zero_grad(set_to_none=True)
    agent._actor_step(agent.encode(obs), maps)
    assert all(p.grad is None for p in agent.encoder.parameters())
    assert all(p.grad is None for p in agent.critic.parameters())
    assert not any(_changed(enc, agent.encoder)) and not any(_changed(cri, agent.critic))
    assert all(_changed(head, agent.actor.head))
    # Acting reads the maps through the actor's projection.
    obs = make_batch().obs[:1]
    with torch.no_grad():
        mu = torch.tanh(agent.actor.trunk(agent.actor.head(agent.encoder.conv_maps(obs))).chunk(2, -1)[0])
    torch.testing.assert_close(torch.as_tensor(agent.act(obs[0].numpy(), deterministic=True)), mu[0])
    with pytest.raises(ValueError, match="actor_head"):
        SACAgent(OBS, A, AgentConfig(hidden_dim=32, num_filters=8, actor_head="mine"))


def test_save_load_same_actions_and_same_next_update(tmp_path):
    torch.manual_seed(4)
    a = SACAgent(OBS, A, SMALL)
    for i in range(3):
        a.update(make_batch(seed=i))
    save_checkpoint(tmp_path / "c.pt", {"agent": a.full_state_dict()})
    torch.manual_seed(123)
    b = SACAgent(OBS, A, SMALL)
    b.load_full_state_dict(load_checkpoint(tmp_path / "c.pt")["agent"])
    obs = make_batch(seed=9).obs[0].numpy()
    assert (a.act(obs, deterministic=True) == b.act(obs, deterministic=True)).all()
    batch = make_batch(seed=10)
    torch.manual_seed(7)
    ma = a.update(batch)
    torch.manual_seed(7)
    mb = b.update(batch)
    assert ma == mb
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)
    # optimizer state restored too (Adam step counts)
    assert a.critic_opt.state_dict()["state"][0]["step"] == b.critic_opt.state_dict()["state"][0]["step"]


def test_checkpoint_loads_with_weights_only_and_rejects_garbage(tmp_path):
    a = SACAgent(OBS, A, SMALL)
    save_checkpoint(tmp_path / "c.pt", {"agent": a.full_state_dict()})
    torch.load(tmp_path / "c.pt", weights_only=True)
    (tmp_path / "bad.pt").write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="corrupt"):
        load_checkpoint(tmp_path / "bad.pt")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "none.pt")


def test_a_nan_loss_is_found_in_the_metrics_and_in_their_means_without_a_wait_per_update():
    """``update`` reads nothing back (no host sync); a NaN reward makes the critic loss NaN, which
    :func:`check_finite_losses` finds in that update's metrics and in their means over several
    updates (as the trainer's log row holds them). Finite losses pass; other keys are not losses."""
    agent = SACAgent(OBS, A, SMALL)
    means = MetricMeans()
    good = agent.update(make_batch())
    check_finite_losses(good)
    means.add(good)
    b = make_batch()
    b.reward[0] = float("nan")
    bad = agent.update(b)
    assert agent.num_updates == 2
    with pytest.raises(NonFiniteLossError, match=r"non-finite loss \{'train/critic_loss': nan.* at step 9"):
        check_finite_losses(bad, " at step 9")
    means.add(bad)
    means.add(good)
    with pytest.raises(NonFiniteLossError, match="train/critic_loss"):
        check_finite_losses(means.peek())
    check_finite_losses({"train/q": float("inf"), "train/critic_loss": 1.0})


def test_bf16_fast_path_matches_fp32_losses():
    torch.manual_seed(5)
    exact = SACAgent(OBS, A, SMALL)
    fast = SACAgent(
        OBS, A, AgentConfig(hidden_dim=32, batch_size=8, num_filters=8, precision="bf16", channels_last=True)
    )
    fast.load_full_state_dict(exact.full_state_dict())
    b = make_batch()
    torch.manual_seed(8)
    me = exact.update(b)
    torch.manual_seed(8)
    mf = fast.update(b)
    for k in ("train/critic_loss", "train/actor_loss", "train/q"):
        assert math.isclose(me[k], mf[k], rel_tol=0.05, abs_tol=0.02), (k, me[k], mf[k])


@pytest.mark.parametrize("actor_features", ["after_critic_step", "critic_pass"])
def test_naive_separate_passes_compute_the_same_update(actor_features):
    # benchmarks/naive.py's baseline (one encoder pass per use, as the authors' code) against the
    # learner's shared passes. std ~ 0 and alpha ~ 0 make the update deterministic given the
    # augmentations.
    naive_mod = benchmark_module("naive")
    kw = dict(hidden_dim=32, batch_size=8, num_filters=8, log_std_min=-30.0, log_std_max=-30.0)
    torch.manual_seed(6)
    shared = SACAgent(OBS, A, AgentConfig(**kw, actor_features=actor_features))
    naive = naive_mod.NaiveSACAgent(OBS, A, AgentConfig(**kw))
    naive.load_full_state_dict(shared.full_state_dict())
    passes: dict[str, list[int]] = {}
    for name, ag in (("shared", shared), ("naive", naive)):
        with torch.no_grad():
            ag.log_alpha.fill_(-200.0)
        rows = passes[name] = []
        conv_maps = ag.encoder.conv_maps
        ag.encoder.conv_maps = lambda x, f=conv_maps, rows=rows: rows.append(x.shape[0]) or f(x)
    b = make_batch()
    torch.manual_seed(9)
    ms = shared.update(b)
    torch.manual_seed(9)
    mn = naive.update(b)
    for k in ("train/critic_loss", "train/q"):
        assert math.isclose(ms[k], mn[k], rel_tol=1e-4, abs_tol=1e-5), (k, ms[k], mn[k])
    for mod in ("encoder", "critic"):
        for ps, pn in zip(getattr(shared, mod).parameters(), getattr(naive, mod).parameters(), strict=True):
            torch.testing.assert_close(ps, pn, rtol=1e-4, atol=1e-5)
    # The actor: the naive path encodes obs again AFTER the critic step (the authors' order), as the
    # default does; critic_pass reuses the critic's pass from before the step, and differs.
    same_actor = all(
        torch.allclose(ps, pn, rtol=1e-4, atol=1e-5)
        for ps, pn in zip(shared.actor.parameters(), naive.actor.parameters(), strict=True)
    )
    assert same_actor == (actor_features == "after_critic_step")
    # What differs is the passes of the online encoder: shared, one over the K next-observation
    # augmentations (the policy's input for the target), one over the M augmentations and, by
    # default, one over the actor's input after the critic step; naive, one per augmentation and,
    # after the critic step, the actor's input twice (features and maps).
    again = [8] if actor_features == "after_critic_step" else []
    assert passes == {"shared": [2 * 8, 2 * 8, *again], "naive": [8] * 6}


def test_runs_written_before_actor_features_existed_load_as_they_ran(tmp_path):
    # Their config.json has no agent.actor_features: they reused the critic's pass.
    cfg = TrainConfig(agent=SMALL, method="drq")
    old = to_dict(cfg)
    del old["agent"]["actor_features"]
    (tmp_path / "config.json").write_text(json.dumps(old))
    loaded = RunDir(tmp_path).read_config()
    assert loaded.agent.actor_features == "critic_pass" and cfg.agent.actor_features == "after_critic_step"
    assert loaded == dataclasses.replace(cfg, agent=dataclasses.replace(SMALL, actor_features="critic_pass"))
    # Resuming it under today's default would change the experiment: refused, field named.
    assert resume_conflicts(loaded, cfg) == ["agent.actor_features: 'critic_pass' -> 'after_critic_step'"]


def test_committed_records_load_with_the_actor_they_ran():
    """results/anchor_shared_actor_head's configs predate agent.actor_head: its actor read the
    critic's features ("shared"); results/anchor's name "own"; neither names actor_features (the
    critic's pass)."""
    root = Path(__file__).resolve().parents[1] / "results"
    for name, head in [("anchor_shared_actor_head", "shared"), ("anchor", "own")]:
        dirs = sorted({p.parent for p in (root / name).rglob("config.json")})
        assert dirs
        for d in dirs:
            agent = RunDir(d).read_config().agent
            assert (agent.actor_head, agent.actor_features) == (head, "critic_pass"), d


def test_run_configs_written_with_the_removed_share_encoder_passes_field_still_load(tmp_path):
    # Every config.json written before the field's removal holds share_encoder_passes (true unless
    # a run asked for the naive path, now benchmarks/naive.py's): true is dropped, false refused.
    cfg = TrainConfig(agent=SMALL, method="drq")
    old = to_dict(cfg)
    old["agent"]["share_encoder_passes"] = True
    (tmp_path / "config.json").write_text(json.dumps(old))
    assert RunDir(tmp_path).read_config() == cfg
    assert resume_conflicts(RunDir(tmp_path).read_config(), cfg) == []
    old["agent"]["share_encoder_passes"] = False
    with pytest.raises(ValueError, match="passes=False is no longer supported.*benchmarks/naive.py"):
        train_config_from_dict(old)
    with pytest.raises(ValueError, match="unknown field 'share_encoder_passes'"):
        apply_overrides(cfg, ["agent.share_encoder_passes=true"])


def test_dmc_configs_written_with_the_driving_fields_of_one_shared_env_section_still_load():
    # The committed records written while one env section served both families hold the driving
    # fields, empty: they load as what they ran; a filled one is refused, naming the field.
    record = json.loads(
        (
            Path(__file__).resolve().parents[1]
            / "results/anchor_drq_order/cartpole-swingup/drq/seed4/config.json"
        ).read_text()
    )
    assert record["env"]["driving_backend"] is None and record["env"]["carla_port"] is None
    cfg = train_config_from_dict(record)
    assert isinstance(cfg.env, DMCEnvConfig) and cfg.env.task == "cartpole-swingup"
    assert "driving_backend" not in to_dict(cfg)["env"]
    record["env"]["carla_port"] = 2000
    with pytest.raises(ValueError, match="env.carla_port=2000 is no longer supported"):
        train_config_from_dict(record)


def test_channels_last_encoder_computes_the_nchw_numbers_and_gradients():
    """The fast path's layout tricks (conv+ReLU fused when no gradient is needed, the Linear on
    the (h, w, C)-ordered view with permuted weight columns) change no number: in fp32 the
    channels_last encoder matches the NCHW one, forward with and without grad, and backward."""
    from sarl.nets import Encoder

    torch.manual_seed(3)
    ref = Encoder(OBS, feature_dim=6, num_filters=8)
    fast = Encoder(OBS, feature_dim=6, num_filters=8)
    fast.load_state_dict(ref.state_dict())
    fast.to(memory_format=torch.channels_last)
    fast.channels_last = True
    obs = make_batch(5).obs
    with torch.no_grad():
        torch.testing.assert_close(fast(obs), ref(obs), rtol=1e-5, atol=1e-6)
    out_ref, out_fast = ref(obs), fast(obs)
    torch.testing.assert_close(out_fast, out_ref, rtol=1e-5, atol=1e-6)
    w = torch.randn_like(out_ref)
    (out_ref * w).sum().backward()
    (out_fast * w).sum().backward()
    for (name, pr), pf in zip(ref.named_parameters(), fast.parameters(), strict=True):
        assert pr.grad is not None and pr.grad.abs().sum() > 0, name
        torch.testing.assert_close(pf.grad, pr.grad, rtol=1e-4, atol=1e-6, msg=name)
    # Frozen weights (the target encoder) in grad mode take the fused path too and stay exact.
    for p in fast.parameters():
        p.requires_grad_(False)
    torch.testing.assert_close(fast(obs), out_ref.detach(), rtol=1e-5, atol=1e-6)


def test_adam_is_fused_and_steps_like_the_unfused_one():
    from sarl.optim import adam

    torch.manual_seed(0)
    a = [torch.nn.Parameter(torch.randn(100)) for _ in range(3)]
    b = [torch.nn.Parameter(p.detach().clone()) for p in a]
    start = [p.detach().clone() for p in a]
    fused, plain = adam(a, lr=1e-2), torch.optim.Adam(b, lr=1e-2, foreach=False)
    assert fused.param_groups[0]["fused"] is True
    for _ in range(20):
        grads = [torch.randn(100) for _ in range(3)]
        for ps, opt in ((a, fused), (b, plain)):
            for p, g in zip(ps, grads, strict=True):
                p.grad = g.clone()
            opt.step()
    for pa, pb, p0 in zip(a, b, start, strict=True):
        assert (pa - p0).abs().mean() > 5e-3  # the steps moved the values (20 steps of ~lr)
        torch.testing.assert_close(pa, pb, rtol=0, atol=1e-6)
    # every optimizer of the learner is built by it
    agent = SACAgent(OBS, A, SMALL)
    assert all(opt.param_groups[0]["fused"] for _, opt in agent.optimizers())
