"""``sarl eval`` under any distraction: the run's agent on another compositing, camera and colour
distraction or no background; each condition in its own file; ``sarl report`` tabulates them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import tiny_cfg
from sarl.cli import main as cli_main
from sarl.train import train

pytestmark = [pytest.mark.slow, pytest.mark.rendering]


def test_eval_under_other_distractions_writes_one_file_per_condition_and_report_tabulates(
    tmp_path: Path, capsys
):
    runs = tmp_path / "runs"
    run = runs / "cartpole-swingup" / "drq" / "seed3"
    train(tiny_cfg(frames=8 * 101, eval_every_frames=10**9), run)
    conditions = [
        [],
        ["--set", "env.compositing=paste", "--set", "env.camera_distraction=0.5"],
        ["--set", "env.backgrounds=none"],
    ]
    results = []
    for extra in conditions:
        assert cli_main(["eval", str(run), "--episodes", "1", *extra]) == 0
        results.append(json.loads(capsys.readouterr().out.strip().splitlines()[-1]))
    names = [r["condition"] for r in results]
    assert names == ["unseen", "unseen+camera_distraction=0.5+compositing=paste", "unseen+backgrounds=none"]
    assert results[1]["env_overrides"] == ["env.camera_distraction=0.5", "env.compositing=paste"]
    files = sorted(p.name for p in (run / "evals").glob("*.json"))
    assert len(files) == 3 and {f.rsplit("_", 1)[0] for f in files} == set(names)
    # the same condition again: a new file beside the first, nothing overwritten
    before = {p: p.read_bytes() for p in (run / "evals").glob("*.json")}
    assert cli_main(["eval", str(run), "--episodes", "1"]) == 0
    capsys.readouterr()
    after = {p: p.read_bytes() for p in (run / "evals").glob("*.json")}
    assert len(after) == 4 and all(after[p] == b for p, b in before.items())

    # a chosen checkpoint, by agent step; an absent one names those kept
    from sarl.checkpoint import CheckpointStore

    (step,) = CheckpointStore(run / "checkpoints").steps()
    assert cli_main(["eval", str(run), "--episodes", "1", "--checkpoint", str(step)]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["checkpoint"] == step
    assert cli_main(["eval", str(run), "--checkpoint", "7"]) == 2
    assert f"keeps steps [{step}]" in capsys.readouterr().err

    # what would change the agent, or is not the environment, is refused before anything runs
    for bad, message in (
        (["--set", "env.image_size=64"], "would change the agent's inputs"),
        (["--set", "env.frame_stack=2"], "would change the agent's inputs"),
        (["--set", "agent.lr=0.1"], "changes only the environment"),
        (["--set", "env.video_dir=/nonexistent"], "used only by env.backgrounds='davis'"),
        (["--checkpoint", "newest"], "use auto, weights or an agent step"),
    ):
        assert cli_main(["eval", str(run), *bad]) == 2
        assert message in capsys.readouterr().err
    assert len(list((run / "evals").glob("*.json"))) == 5

    # sarl report: the run's scores over the conditions it was evaluated on
    out = tmp_path / "rep"
    assert cli_main(["report", str(runs), "--out", str(out), "--bootstrap-reps", "50"]) == 0
    md = (out / "report.md").read_text()
    assert "## Evaluations by condition (`sarl eval`)" in md
    header = next(line for line in md.splitlines() if line.startswith("| Task | Method | Seed | unseen"))
    assert header.count("|") == 7  # task, method, seed and the three conditions
    section = md.split("## Evaluations by condition", 1)[1]
    row = next(line for line in section.splitlines() if line.startswith("| cartpole-swingup | drq | 3 |"))
    assert row.count("(n=1)") == 3
