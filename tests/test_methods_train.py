"""Every method trains (collect + updates + checkpoint) on each paper task and on the driving stand-in."""

from __future__ import annotations

import dataclasses
import json
import stat

import pytest

from sarl.build import load_agent
from sarl.config import PAPER_TASKS, AgentConfig, DMCEnvConfig, DrivingEnvConfig, TrainConfig
from sarl.files import FILE_MODE
from sarl.objectives.sar import SARConfig
from sarl.train import train

pytestmark = [pytest.mark.slow, pytest.mark.rendering]

METHODS = ["drq", "sar", "cresp", "curl", "dbc"]


@pytest.mark.parametrize("task", [*PAPER_TASKS, "driving"])
@pytest.mark.parametrize("method", METHODS)
def test_method_trains_on_task(tmp_path, method, task):
    steps, seed_steps = 24, 16  # 8 updates of batch 8 on windows of up to T=5 inside one episode
    env = DrivingEnvConfig() if task == "driving" else DMCEnvConfig(task=task, image_size=64)
    ar = env.resolved_action_repeat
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


def test_sar_reference_variant_trains_one_update_of_two_batches_per_step(tmp_path):
    cfg = TrainConfig(
        env=DMCEnvConfig(task="cartpole-swingup", image_size=64),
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
    assert summary["updates"] == 24 - 16  # each of two batches (update_order="authors")
    # config.json holds what ran: the learner field the variant decided, every option, the repeat
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["config_format"] == 2 and saved["env"]["action_repeat"] == 8
    assert saved["agent"]["updates_per_step"] == 1
    opts = saved["method_options"]
    assert set(opts) == {f.name for f in dataclasses.fields(SARConfig)}
    assert (opts["variant"], opts["num_theta"], opts["num_heads"], opts["top_k"]) == ("reference", 16, 7, 5)
    assert (opts["theta_mode"], opts["projection_dim"], opts["updates_per_step"]) == ("projected", 5, 1)
    assert (opts["update_order"], opts["head_select"], opts["aux_policy_step"]) == (
        "authors",
        "max",
        "momentum",
    )
    # every file the run wrote, replay chunks included, has the mode a plain open gives
    files = [f for f in (tmp_path / "run").rglob("*") if f.is_file()]
    assert any(f.suffix == ".safetensors" for f in files)
    assert {f.name: stat.S_IMODE(f.stat().st_mode) for f in files} == {f.name: FILE_MODE for f in files}


def test_a_learner_field_set_by_the_user_wins_over_the_variant(tmp_path):
    """``agent.updates_per_step=1`` with SAR asking for 2 runs 1: a value set is kept even when it
    equals the plain default."""
    cfg = TrainConfig(
        env=DMCEnvConfig(task="cartpole-swingup", image_size=64),
        agent=AgentConfig(hidden_dim=32, num_filters=8, batch_size=8, updates_per_step=1),
        method="sar",
        method_options={"num_theta": 16, "updates_per_step": 2},
        frames=20 * 8,
        seed_steps=16,
        eval_episodes=0,
        progress=False,
        num_threads=1,
    )
    assert train(cfg, tmp_path / "run")["updates"] == 20 - 16
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["agent"]["updates_per_step"] == 1 and saved["method_options"]["updates_per_step"] == 2
