"""Every method trains (collect + updates + checkpoint) on each paper task and on the driving stand-in."""

from __future__ import annotations

import json

import pytest

from sarl.config import PAPER_TASKS, AgentConfig, EnvConfig, TrainConfig
from sarl.train import load_agent, train

pytestmark = [pytest.mark.slow, pytest.mark.rendering]

METHODS = ["drq", "sar", "cresp", "curl", "dbc"]


@pytest.mark.parametrize("task", [*PAPER_TASKS, "driving"])
@pytest.mark.parametrize("method", METHODS)
def test_method_trains_on_task(tmp_path, method, task):
    steps, seed_steps = 24, 16  # 8 updates of batch 8 on windows of up to T=5 inside one episode
    env = EnvConfig(task=task, image_size=64 if task != "driving" else 84)
    ar = env.resolved_action_repeat if task != "driving" else 4
    cfg = TrainConfig(
        env=env,
        agent=AgentConfig(hidden_dim=32, num_filters=8, batch_size=8),
        method=method,
        method_options={"num_theta": 16} if method in ("sar", "cresp") else {},
        seed=1,
        frames=steps * ar,
        seed_steps=seed_steps,
        eval_episodes=0,
        progress=False,
        num_threads=1,
    )
    summary = train(cfg, tmp_path / "run")
    assert summary["steps"] == steps and summary["updates"] == steps - seed_steps
    assert json.loads((tmp_path / "run" / "status.json").read_text())["state"] == "finished"
    agent, _ = load_agent(tmp_path / "run")
    assert agent.num_updates == steps - seed_steps
    assert (agent.objective is None) == (method == "drq")


def test_sar_reference_variant_trains_two_updates_per_step(tmp_path):
    cfg = TrainConfig(
        env=EnvConfig(task="cartpole-swingup", image_size=64),
        agent=AgentConfig(hidden_dim=32, num_filters=8, batch_size=8),
        method="sar",
        method_options={"variant": "reference", "num_theta": 16},
        seed=1,
        frames=24 * 8,
        seed_steps=16,
        eval_episodes=0,
        progress=False,
        num_threads=1,
    )
    summary = train(cfg, tmp_path / "run")
    assert summary["updates"] == 2 * (24 - 16)
    # config.json keeps what was asked; meta.json says what the method changed in the learner
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert saved["agent"]["updates_per_step"] == 1
    assert meta["method_agent_overrides"] == ["updates_per_step: 1 -> 2"]
