"""benchmarks/paper_cost.py: the paper protocol's hours from measured frames/s."""

from __future__ import annotations

import json
from pathlib import Path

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


def test_the_results_page_states_what_each_committed_record_gives():
    """docs/results.md, section 4: every row of its cost tables is `paper_cost.py --from` a record
    of results/paper_cost/ (the frames/s measured, the hours they give), never a typed number."""
    pc = benchmark_module("paper_cost")
    root = Path(__file__).resolve().parents[1]
    page = (root / "docs" / "results.md").read_text()
    names = {"drq": "DrQ", "sar": "SAR (paper variant, 256 theta samples)", "cresp": "CRESP"}
    names |= {"curl": "CURL", "dbc": "DBC"}
    records = sorted((root / "results" / "paper_cost").glob("*.jsonl"))
    assert [r.name for r in records] == ["amd-epyc-avx2.jsonl", "xeon-2ghz-no-bf16.jsonl"]
    for record in records:
        lines = pc.read_lines([record])
        for method in dict.fromkeys(line["method"] for line in lines):
            res = pc.cost(lines, method, PAPER_TASKS, batch=256, frames=500_000, seeds=5)
            fps = res["frames_per_s"]  # (the measured values: two decimals)
            per_seed = sum(500_000 / f / 3600 for f in fps.values())  # unrounded, then rounded once
            row = (
                f"| {names[method]} | {fps['cartpole-swingup']:.2f} | {fps['cheetah-run']:.2f} "
                f"| {per_seed:,.0f} | {5 * per_seed:,.0f} |"
            )
            assert row in page, (record.name, row)
