"""sarl.integrations.torchrl: SARLoss on T-step windows of a TensorDict, composed with TorchRL's
SACLoss (one backward: the encoder's gradient is the sum of both), its errors, its state_dict."""

from __future__ import annotations

import io

import pytest
import torch

pytest.importorskip("torchrl", reason="the torchrl extra is not installed (pip install 'sarl[torchrl]')")

from tensordict import TensorDict  # noqa: E402
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.data import Bounded  # noqa: E402
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator  # noqa: E402
from torchrl.objectives import SACLoss  # noqa: E402

from sarl.integrations.torchrl import SARLoss  # noqa: E402

B, T, C, S, A, F = 6, 5, 6, 16, 2, 8
SAR_SMALL = {"hidden_dim": 16, "num_theta": 8}


class Enc(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(C, 4, 3, stride=2), nn.ReLU(), nn.Flatten(), nn.Linear(4 * 7 * 7, F)
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        lead = obs.shape[:-3]
        return torch.tanh(self.net(obs.reshape(-1, C, S, S).float() / 255.0)).reshape(*lead, F)


class Q(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.enc, self.q = Enc(), nn.Linear(F + A, 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.q(torch.cat([self.enc(obs), action], -1))


def _world(seed: int = 0):
    torch.manual_seed(seed)
    enc = Enc()
    head = nn.Sequential(nn.Linear(F, 2 * A), NormalParamExtractor())
    actor = ProbabilisticActor(
        TensorDictSequential(
            TensorDictModule(enc, ["observation"], ["hidden"]),
            TensorDictModule(head, ["hidden"], ["loc", "scale"]),
        ),
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
    )
    critic = ValueOperator(Q(), in_keys=["observation", "action"])
    return enc, head, actor, critic


def _windows(seed: int = 0, done_at: int | None = None) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randint(0, 256, (B, T + 1, C, S, S), dtype=torch.uint8, generator=g)
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    if done_at is not None:
        done[0, done_at] = True
    nxt = {
        "observation": obs[:, 1:],
        "reward": torch.rand(B, T, 1, generator=g),
        "done": done,
        "terminated": done.clone(),
    }
    return TensorDict(
        {"observation": obs[:, :-1], "action": torch.rand(B, T, A, generator=g) * 2 - 1, "next": nxt},
        batch_size=[B, T],
    )


def test_sar_gradient_reaches_the_encoder_and_sars_heads_only():
    enc, head, actor, critic = _world()
    sar = SARLoss(enc, actor, A, F, sar_options=SAR_SMALL)
    own = {id(p) for p in sar.parameters()}
    assert own and not own & {id(p) for p in [*enc.parameters(), *head.parameters()]}
    out = sar(_windows())
    assert set(out.keys()) >= {"loss_sar", "sar_mse", "sar_cs"} and out["loss_sar"].requires_grad
    out["loss_sar"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())
    assert all(p.grad is None for p in [*head.parameters(), *critic.parameters()])
    assert all(p.grad is not None for p in sar.sar.predictor.parameters())


def _sac_and_sar(sac: SACLoss, sar: SARLoss, td: TensorDict, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    torch.manual_seed(seed)
    s = sac(td[:, 0])
    return s["loss_actor"] + s["loss_qvalue"] + s["loss_alpha"], sar(td)["loss_sar"]


def test_composes_with_sacloss_one_backward_sums_both_gradients_and_trains_everything():
    enc, head, actor, critic = _world()
    sac = SACLoss(actor, critic, action_spec=Bounded(-1.0, 1.0, shape=(A,)))
    sar = SARLoss(enc, actor, A, F, sar_options=SAR_SMALL)
    params = [*sac.parameters(), *sar.parameters()]
    assert len({id(p) for p in params}) == len(params)  # one optimizer, no parameter twice
    td = _windows()

    def grads() -> list[torch.Tensor]:
        return [p.grad.clone() for p in enc.parameters()]

    sac_l, sar_l = _sac_and_sar(sac, sar, td, seed=1)
    sac_l.backward()
    g_sac = grads()
    for p in params:
        p.grad = None
    sac_l, sar_l = _sac_and_sar(sac, sar, td, seed=1)
    sar_l.backward()
    g_sar = grads()
    for p in params:
        p.grad = None
    assert all(g.abs().sum() > 0 for g in [*g_sac, *g_sar])

    before = {n: p.detach().clone() for n, p in [*sac.named_parameters(), *sar.named_parameters()]}
    optim = torch.optim.Adam(params, lr=1e-3)
    sac_l, sar_l = _sac_and_sar(sac, sar, td, seed=1)
    (sac_l + sar_l).backward()
    for total, a, b in zip(grads(), g_sac, g_sar, strict=True):
        torch.testing.assert_close(total, a + b)
    optim.step()
    after = dict([*sac.named_parameters(), *sar.named_parameters()])
    moved = {n for n, p in after.items() if p.requires_grad and not torch.equal(p.detach(), before[n])}
    assert any(n.startswith("actor_network_params") and ".1.module.0." in n for n in moved)  # actor head
    assert any(n.startswith("qvalue_network_params") for n in moved)
    assert any(n.startswith("sar.predictor.") for n in moved)
    assert "log_alpha" in moved


def test_windows_must_be_b_by_t_inside_one_episode():
    enc, _, actor, _ = _world()
    sar = SARLoss(enc, actor, A, F, sar_options=SAR_SMALL)
    with pytest.raises(ValueError, match=r"needs windows of batch shape \(B, 5\); got \(30,\)"):
        sar(_windows().reshape(-1))
    with pytest.raises(ValueError, match="crosses an episode end"):
        sar(_windows(done_at=2))
    sar(_windows(done_at=T - 1))  # an episode may end at a window's last step
    with pytest.raises(ValueError, match="aug_pad=-1 must be an integer >= 0"):
        SARLoss(enc, actor, A, F, aug_pad=-1)


def test_state_dict_round_trip_keeps_sars_parameters():
    enc, _, actor, _ = _world()
    sar = SARLoss(enc, actor, A, F, sar_options=SAR_SMALL)
    sar(_windows())["loss_sar"].backward()
    torch.optim.Adam(sar.parameters(), lr=1e-2).step()
    buf = io.BytesIO()
    torch.save(sar.state_dict(), buf)
    assert all(k.startswith("sar.") for k in sar.state_dict())
    fresh = SARLoss(enc, actor, A, F, sar_options=SAR_SMALL)
    assert not all(torch.equal(fresh.state_dict()[k], v) for k, v in sar.state_dict().items())
    buf.seek(0)
    fresh.load_state_dict(torch.load(buf))
    assert all(torch.equal(fresh.state_dict()[k], v) for k, v in sar.state_dict().items())


@pytest.mark.rendering
def test_example_runs_at_a_small_budget(capsys):
    import json

    from conftest import example_module

    mod = example_module("torchrl_sar")
    out = mod.main(["--rollouts", "1", "--rollout-steps", "20", "--updates", "2", "--batch", "4"])
    assert out["updates"] == 2
    assert {"loss_actor", "loss_qvalue", "loss_sar", "sar_mse"} <= set(out["losses"])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == out
