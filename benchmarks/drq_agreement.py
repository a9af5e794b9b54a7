"""How closely sarl's learner follows DrQ's update, at the test's toy sizes and at the real ones.

Runs sarl's :class:`~sarl.agent.SACAgent` beside the hand-written DrQ reference of
tests/test_drq_fidelity.py (``RefDrQ``: DrQ's structure, torch's default Adam) on the same
weights, batches, augmentations and policy noise for ``--updates`` updates, and prints ONE JSON
line with, per size:

* ``sarl_vs_drq_halved``: largest |difference| in any parameter between sarl and DrQ with its
  critic loss halved (sarl's scale), after the last update;
* ``sarl_vs_drq``: the same against DrQ's own (summed) critic loss;
* ``control_drq_vs_drq_fused``: DrQ's update against itself with one change, fused Adam
  (what sarl's optimizers use) in place of torch's default: what float rounding alone does;
* ``largest_move``: the largest |change| of any DrQ parameter from its initial value;
* ``*_spread``: where a difference lies (the tensor with the largest, the mean over all
  elements, the share of elements above 1e-4);
* ``critic_loss_ratio``: DrQ's critic loss over sarl's before each step (DrQ sums the two
  augmentations' MSEs, sarl averages them).

    python benchmarks/drq_agreement.py                    # toy and real sizes, 6 updates, batch 128
    python benchmarks/drq_agreement.py --sizes toy --updates 6
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import torch

from sarl.agent import SACAgent
from sarl.augment import random_shift
from sarl.replay import Batch

TESTS = Path(__file__).resolve().parents[1] / "tests"


def _fidelity_module():
    """tests/test_drq_fidelity.py imported by path (the reference and its parameter pairing)."""
    spec = importlib.util.spec_from_file_location("test_drq_fidelity", TESTS / "test_drq_fidelity.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["test_drq_fidelity"] = mod
    spec.loader.exec_module(mod)
    return mod


FID = _fidelity_module()
A = FID.A  # the reference is written for 2 action dimensions and 9 channels


def _inputs(obs_shape: tuple[int, int, int], b: int, step: int, g: torch.Generator) -> dict:
    """One update's batch, augmentations and policy noise, drawn from ``g``."""
    batch = Batch(
        obs=torch.randint(0, 256, (b, *obs_shape), dtype=torch.uint8, generator=g),
        action=torch.rand(b, A, generator=g) * 2 - 1,
        reward=torch.rand(b, generator=g),
        not_done=(torch.rand(b, generator=g) > 0.2).float(),
        next_obs=torch.randint(0, 256, (b, *obs_shape), dtype=torch.uint8, generator=g),
        index=torch.arange(b),
    )

    def shifted(x):
        return random_shift(x, 4, shifts=torch.randint(-4, 5, (b, 2), generator=g))

    return {
        "batch": batch,
        "obs_aug": [shifted(batch.obs), shifted(batch.obs)],
        "next_aug": [shifted(batch.next_obs), shifted(batch.next_obs)],
        "eps_next": [torch.randn(b, A, generator=g), torch.randn(b, A, generator=g)],
        "eps_actor": torch.randn(b, A, generator=g),
        "step": step,
    }


def _sarl_update(agent: SACAgent, x: dict) -> dict:
    augs = [*x["obs_aug"], *x["next_aug"]]
    noise = [torch.cat(x["eps_next"])] + ([x["eps_actor"]] if x["step"] % 2 == 0 else [])
    agent.augment = lambda _obs: augs.pop(0)
    randn_like = torch.randn_like
    torch.randn_like = lambda _t: noise.pop(0)
    try:
        metrics = agent.update(x["batch"])
    finally:
        torch.randn_like = randn_like
        del agent.augment
    assert not augs and not noise
    return metrics


def _ref_update(ref, x: dict) -> dict:
    b = x["batch"]
    return ref.update(
        *x["obs_aug"],
        *x["next_aug"],
        b.action,
        b.reward,
        b.not_done,
        x["eps_next"],
        x["eps_actor"],
        x["step"],
    )


def _fused(ref) -> None:
    """The reference's optimizers rebuilt as fused Adam, same hyperparameters (before any step)."""
    for name in ("actor_opt", "critic_opt", "alpha_opt"):
        old = getattr(ref, name)
        group = old.param_groups[0]
        setattr(
            ref, name, torch.optim.Adam(group["params"], lr=group["lr"], betas=group["betas"], fused=True)
        )


def _max_diff(pairs) -> float:
    return max(float((p - q).detach().abs().max()) for _, p, q in pairs)


def _spread(pairs) -> dict:
    """Where the differences are: the tensor with the largest, the mean |difference| over all
    elements and the share of elements differing by more than 1e-4."""
    pairs = list(pairs)
    d = {n: (p - q).detach().abs() for n, p, q in pairs}
    flat = torch.cat([v.flatten() for v in d.values()])
    return {
        "largest_in": max(d, key=lambda n: float(d[n].max())),
        "mean": float(flat.mean()),
        "share_above_1e-4": float((flat > 1e-4).float().mean()),
    }


def measure(size: str, updates: int, batch_size: int) -> dict:
    """All comparisons at one size (``toy``: the test's; ``real``: 84x84, 32 filters, feature 50,
    hidden 1024)."""
    if size == "toy":
        obs_shape, cfg = FID.OBS, dataclasses.replace(FID.DRQ, batch_size=FID.B)
    else:
        obs_shape = (9, 84, 84)
        cfg = dataclasses.replace(
            FID.DRQ, feature_dim=50, num_filters=32, hidden_dim=1024, batch_size=batch_size
        )
    b = cfg.batch_size
    torch.manual_seed(0)
    agent = SACAgent(obs_shape, A, cfg)
    start = {k: v.clone() for k, v in agent.state_dict().items()}
    refs = {
        "halved": FID.RefDrQ(agent, False, 0.5),
        "summed": FID.RefDrQ(agent, False, 1.0),
        "summed_fused": FID.RefDrQ(agent, False, 1.0),
    }
    _fused(refs["summed_fused"])
    init = {name: rp.detach().clone() for name, _, rp in FID.pairs(agent, refs["summed"])}
    # sarl against the halved reference; the summed run of sarl needs its own agent
    agent_summed = SACAgent(obs_shape, A, cfg)
    agent_summed.load_state_dict(start)
    g = torch.Generator().manual_seed(1)
    ratios = []
    for step in range(updates):
        x = _inputs(obs_shape, b, step, g)
        mine = _sarl_update(agent, x)
        _sarl_update(agent_summed, x)
        theirs = _ref_update(refs["halved"], x)
        _ref_update(refs["summed"], x)
        _ref_update(refs["summed_fused"], x)
        ratios.append(theirs["train/critic_loss"] / float(mine["train/critic_loss"]))
    summed = list(FID.pairs(agent_summed, refs["summed"]))
    # the two references' parameters (pairs() yields (name, sarl's, the reference's))
    control = [
        (n, p, q)
        for (n, _, p), (_, _, q) in zip(
            FID.pairs(agent, refs["summed"]), FID.pairs(agent, refs["summed_fused"]), strict=True
        )
    ]
    move = max(
        float((rp - init[name]).detach().abs().max()) for name, _, rp in FID.pairs(agent, refs["summed"])
    )
    return {
        "obs": list(obs_shape),
        "batch": b,
        "feature_dim": cfg.feature_dim,
        "num_filters": cfg.num_filters,
        "hidden_dim": cfg.hidden_dim,
        "updates": updates,
        "sarl_vs_drq_halved": _max_diff(FID.pairs(agent, refs["halved"])),
        "sarl_vs_drq_halved_spread": _spread(FID.pairs(agent, refs["halved"])),
        "sarl_vs_drq": _max_diff(summed),
        "control_drq_vs_drq_fused": _max_diff(control),
        "control_spread": _spread(control),
        "largest_move": move,
        "critic_loss_ratio": [round(r, 7) for r in ratios],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["toy", "real"], choices=["toy", "real"])
    ap.add_argument("--updates", type=int, default=6)
    ap.add_argument("--batch", type=int, default=128, help="batch size at the real size (toy: the test's 16)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out = {"torch": torch.__version__}
    for size in args.sizes:
        out[size] = measure(size, args.updates, args.batch)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
