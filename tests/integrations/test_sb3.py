"""sarl.integrations.sb3: SAR's windows over SB3's replay buffer, SAR's gradient inside SB3's SAC
step on a registered id, SAC still training actor and critic, save/load keeping SAR's state."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3", reason="the sb3 extra is not installed (pip install 'sarl[sb3]')")

import gymnasium  # noqa: E402
from gymnasium import spaces  # noqa: E402
from stable_baselines3.common.buffers import ReplayBuffer  # noqa: E402

import sarl  # noqa: E402, F401
from sarl.integrations.sb3 import SARSAC, sample_windows, valid_window_starts, windows_batch  # noqa: E402

SAR_SMALL = {"hidden_dim": 32, "num_theta": 16}
POLICY_SMALL = {"net_arch": [32, 32], "features_extractor_kwargs": {"features_dim": 32}}


# ------------------------------------------------------------------ the window sampler
def _filled_buffer(size: int = 12, steps: int = 20):
    """Two envs, episodes of known lengths (some ending by time-out); each observation holds
    (episode id, step) of its env. Returns the buffer and, per slot and env, what it holds."""
    obs_space = spaces.Box(0, 255, (2, 1, 1), np.uint8)
    buf = ReplayBuffer(size * 2, obs_space, spaces.Box(-1, 1, (1,), np.float32), n_envs=2)
    lengths = {0: [3, 7, 2, 4, 9], 1: [5, 1, 6, 8]}
    episode, step, ep_index = {0: 0, 1: 0}, {0: 0, 1: 0}, {0: 0, 1: 0}
    held: dict[tuple[int, int], tuple[int, int, int]] = {}  # (slot, env) -> (time, episode, step)
    for t in range(steps):
        obs = np.zeros((2, 2, 1, 1), np.uint8)
        done = np.zeros(2, bool)
        infos = []
        for e in (0, 1):
            obs[e, :, 0, 0] = (episode[e], step[e])
            end = step[e] + 1 == lengths[e][ep_index[e]]
            done[e] = end
            infos.append({"TimeLimit.truncated": bool(end and e == 1)})
            held[(buf.pos, e)] = (t, episode[e], step[e])
        reward = obs[:, 0, 0, 0] * 100.0 + obs[:, 1, 0, 0]
        buf.add(obs, obs, np.zeros((2, 1), np.float32), reward, done, infos)
        for e in (0, 1):
            step[e] += 1
            if done[e]:
                episode[e] += 1
                ep_index[e] += 1
                step[e] = 0
    return buf, held


def test_window_starts_are_exactly_the_windows_inside_one_episode_after_the_ring_wraps():
    buf, held = _filled_buffer()
    assert buf.full  # 20 steps in 12 slots: the oldest 8 were overwritten
    t = 3
    expected = set()
    for (slot, e), (time, ep, _) in held.items():
        steps = [held[((slot + k) % 12, e)] for k in range(t)]
        if all(s[0] == time + k and s[1] == ep for k, s in enumerate(steps)):
            expected.add((slot, e))
    slots, envs = valid_window_starts(buf, t)
    assert set(zip(slots.tolist(), envs.tolist(), strict=True)) == expected
    assert 0 < len(expected) < 24


def test_windows_batch_holds_consecutive_steps_of_one_episode():
    buf, _ = _filled_buffer()
    slots, envs = sample_windows(buf, 64, 3, np.random.default_rng(0))
    batch = windows_batch(buf, slots, envs, 3, "cpu")
    assert batch.seq_obs.shape == (64, 3, 2, 1, 1) and batch.seq_obs.dtype == torch.uint8
    ep, step = batch.seq_obs[:, :, 0, 0, 0].long(), batch.seq_obs[:, :, 1, 0, 0].long()
    assert (ep == ep[:, :1]).all()
    assert (step == step[:, :1] + torch.arange(3)).all()
    torch.testing.assert_close(batch.seq_reward, (ep * 100 + step).float())
    torch.testing.assert_close(batch.obs, batch.seq_obs[:, 0])
    assert (
        batch.seq_index == torch.as_tensor((slots[:, None] + np.arange(3)) % 12 * 2 + envs[:, None])
    ).all()


def test_no_window_long_enough_is_a_clear_error():
    buf, _ = _filled_buffer()
    with pytest.raises(ValueError, match="SAR needs windows of 10 steps inside one episode"):
        sample_windows(buf, 4, 10, np.random.default_rng(0))


# ------------------------------------------------------------------ SARSAC on a registered id
def _q_params(model: SARSAC) -> list[torch.Tensor]:
    return [p for q in model.critic.q_networks for p in q.parameters()]


@pytest.fixture(scope="module")
def trained():
    torch.manual_seed(0)
    env = gymnasium.make("sarl/cartpole-swingup-v0", image_size=48, render_quality="draft")
    model = SARSAC(
        "CnnPolicy",
        env,
        buffer_size=500,
        learning_starts=20,
        batch_size=8,
        seed=0,
        sar_options=SAR_SMALL,
        policy_kwargs=POLICY_SMALL,
    )
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    sar_before = {k: v.clone() for k, v in model.sar.state_dict().items()}
    ext = model.critic.features_extractor
    records: list[dict[str, list[torch.Tensor]]] = []
    sar_loss = model.sar_loss

    def spy():  # runs inside SARSAC's pre-step hook, before SAR's backward
        records.append({"before": [p.grad.clone() for p in ext.parameters()]})
        records[-1]["q_before"] = [p.grad.clone() for p in _q_params(model)]
        return sar_loss()

    def after(optimizer, args, kwargs):  # registered after SARSAC's hook: sees SAR's gradient added
        records[-1]["after"] = [p.grad.clone() for p in ext.parameters()]
        records[-1]["q_after"] = [p.grad.clone() for p in _q_params(model)]

    model.sar_loss = spy
    handle = model.critic.optimizer.register_step_pre_hook(after)
    model.learn(total_timesteps=30)
    handle.remove()
    del model.sar_loss
    yield model, env, before, sar_before, records
    env.close()


def test_sar_steps_once_per_sac_update_and_adds_its_gradient_to_the_extractors_step(trained):
    model, _, _, _, records = trained
    assert model._n_updates == 10 and model.sar_updates == 10 and len(records) == 10
    for r in records:
        added = [(a - b).abs().sum().item() for a, b in zip(r["after"], r["before"], strict=True)]
        assert all(x > 0 for x in added)  # SAR's gradient reaches every weight of the extractor
        assert all(torch.equal(a, b) for a, b in zip(r["q_after"], r["q_before"], strict=True))
    assert {"mse", "cs", "loss"} <= set(model.sar_metrics)
    assert all(np.isfinite(v) for v in model.sar_metrics.values())


def test_sac_still_trains_actor_and_critic_and_sar_trains_its_heads(trained):
    model, _, before, sar_before, _ = trained
    after = model.policy.state_dict()

    def changed(prefix: str) -> bool:
        keys = [k for k in after if k.startswith(prefix)]
        assert keys, prefix
        return all(not torch.equal(after[k], before[k]) for k in keys if after[k].is_floating_point())

    assert changed("actor.mu.") and changed("actor.latent_pi.") and changed("actor.features_extractor.")
    assert changed("critic.qf0.") and changed("critic.qf1.") and changed("critic.features_extractor.")
    trainable = [n for n, p in model.sar.named_parameters() if p.requires_grad]
    assert any(n.startswith("predictor.") for n in trainable)
    assert all(not torch.equal(model.sar.state_dict()[n], sar_before[n]) for n in trainable)


@pytest.mark.parametrize("which", ["critic", "actor"])
def test_sar_loss_reaches_the_chosen_extractor_only(trained, which):
    model, env, _, _, _ = trained
    if which == "actor":
        model = SARSAC(
            "CnnPolicy",
            env,
            buffer_size=500,
            sar_options=SAR_SMALL,
            policy_kwargs=POLICY_SMALL,
            sar_extractor=which,
        )
        model.replay_buffer = trained[0].replay_buffer
    model.policy.zero_grad(set_to_none=True)
    model.sar.zero_grad(set_to_none=True)
    loss, _ = model.sar_loss()
    loss.backward()
    chosen = model.critic if which == "critic" else model.actor
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in chosen.features_extractor.parameters())
    heads = [*model.actor.latent_pi.parameters(), *model.actor.mu.parameters(), *_q_params(model)]
    assert all(p.grad is None for p in heads)  # paper variant: the actions carry no gradient
    other = model.actor if which == "critic" else model.critic
    assert all(p.grad is None for p in other.features_extractor.parameters())
    assert all(p.grad is not None for p in model.sar.predictor.parameters())


def test_save_and_load_keep_sars_parameters_and_its_step(trained, tmp_path):
    model, env, _, _, _ = trained
    path = tmp_path / "sarsac.zip"
    model.save(path)
    loaded = SARSAC.load(path, env=env)
    assert loaded.sar_options == SAR_SMALL and loaded.sar_extractor == "critic" and loaded.sar_updates == 10
    for k, v in model.sar.state_dict().items():
        assert torch.equal(loaded.sar.state_dict()[k], v), k
    s0, s1 = model.sar_optimizer.state_dict()["state"], loaded.sar_optimizer.state_dict()["state"]
    assert s0.keys() == s1.keys() and all(torch.equal(s0[i]["exp_avg"], s1[i]["exp_avg"]) for i in s0)
    loaded.learn(total_timesteps=23)  # 20 random steps into the fresh buffer, then 3 updates
    assert loaded.sar_updates == 13


def test_bad_arguments_name_what_is_valid():
    env = gymnasium.make("sarl/cartpole-swingup-v0", image_size=48, render_quality="draft")
    with pytest.raises(
        ValueError, match=r"sar_extractor='encoder' is not valid; valid: \['critic', 'actor'\]"
    ):
        SARSAC("CnnPolicy", env, sar_extractor="encoder")
    with pytest.raises(ValueError, match="method_options.top_k=3 must be in"):
        SARSAC("CnnPolicy", env, buffer_size=10, sar_options={"num_heads": 2, "top_k": 3})
    env.close()


def test_example_runs_at_a_small_budget(capsys):
    from conftest import example_module

    mod = example_module("sb3_sar")
    out = mod.main(["--steps", "30", "--learning-starts", "25"])
    assert out["sac_updates"] == out["sar_updates"] == 5
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == out


def test_update_cost_benchmark_prints_one_json_line(capsys):
    from conftest import benchmark_module

    bench = benchmark_module("sb3_update_cost")
    argv = ["--image-size", "40", "--batch", "4", "--num-theta", "4", "--transitions", "140"]
    out = bench.main([*argv, "--rounds", "2", "--updates", "1"])
    printed = capsys.readouterr().out.strip().splitlines()
    assert json.loads(printed[-1]) == out
    for k in ("sac", "sac_with_sar"):
        assert 0 < out[k]["p25_ms"] <= out[k]["median_ms"] <= out[k]["p75_ms"]
    assert out["ratio_median"] > 0 and out["cpu"] and out["torch_threads"] == 1
