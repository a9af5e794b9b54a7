"""benchmarks/paper_cost.py: the paper protocol's hours from measured frames/s."""

from __future__ import annotations

import json

import pytest

from conftest import benchmark_module
from sarl.config import PAPER_TASKS


def _line(method: str, task: str, fps: float, batch: int = 256, path: str = "fast") -> dict:
    return {
        "bench": "throughput",
        "method": method,
        "batch": batch,
        "path": path,
        "task": task,
        "frames_per_s": fps,
    }


def test_cost_uses_the_task_itself_else_its_action_repeat():
    pc = benchmark_module("paper_cost")
    lines = [
        _line("sar", "cartpole-swingup", 2.0),  # action repeat 8
        _line("sar", "cheetah-run", 1.0),  # action repeat 4: the other five tasks
        _line("sar", "reacher-easy", 4.0),  # measured itself: used for itself only
        _line("sar", "cheetah-run", 100.0, batch=128),  # another batch, another path, another method:
        _line("sar", "cheetah-run", 100.0, path="naive"),  # none of them counts
        _line("drq", "cheetah-run", 100.0),
    ]
    res = pc.cost(lines, "sar", PAPER_TASKS, batch=256, frames=36_000, seeds=2)
    # 36,000 frames at 2 frames/s = 5 h; at 1 frame/s = 10 h; at 4 = 2.5 h
    assert res["hours_per_task"] == {
        "ball_in_cup-catch": 10.0,
        "cartpole-swingup": 5.0,
        "cheetah-run": 10.0,
        "reacher-easy": 2.5,
        "hopper-stand": 10.0,
        "cartpole-swingup_sparse": 10.0,  # action repeat 4, not cartpole-swingup's 8
    }
    assert res["measured_on"]["hopper-stand"] == "cheetah-run"
    assert res["measured_on"]["reacher-easy"] == "reacher-easy"
    assert res["hours_per_seed"] == 5.0 + 4 * 10.0 + 2.5
    assert res["hours"] == 2 * 47.5
    assert res["days"] == round(95 / 24, 1)


def test_cost_names_the_missing_action_repeat():
    pc = benchmark_module("paper_cost")
    lines = [_line("sar", "cheetah-run", 1.0), _line("drq", "cartpole-swingup", 3.0)]
    with pytest.raises(ValueError, match=r"no sar measurement at batch 256 for action repeat 8.*cheetah-run"):
        pc.cost(lines, "sar", PAPER_TASKS, batch=256, frames=1000, seeds=1)


def test_read_lines_keeps_only_throughput_lines(tmp_path):
    pc = benchmark_module("paper_cost")
    f = tmp_path / "t.jsonl"
    keep = _line("drq", "cheetah-run", 1.5)
    f.write_text("not json\n" + json.dumps({"bench": "sharing"}) + "\n" + json.dumps(keep) + "\n")
    assert pc.read_lines([f]) == [keep]
