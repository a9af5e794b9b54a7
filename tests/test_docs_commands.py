"""Commands the docs show as runnable, run as a user runs them: a subprocess, its exit status and
its output."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )


def test_own_agent_example_runs_as_documented():
    """``python examples/own_agent.py`` (docs/own_agent.md): three updates, each line its index and
    the metrics as plain numbers."""
    proc = _run("examples/own_agent.py")
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.strip().splitlines()
    assert [ln.split(" ", 1)[0] for ln in lines] == ["0", "1", "2"]
    for ln in lines:
        metrics = ast.literal_eval(ln.split(" ", 1)[1])
        assert {"rl_loss", "aux/sar/mse", "aux/sar/cs"} <= set(metrics)
        assert all(isinstance(v, float) for v in metrics.values())


def test_skybox_size_benchmark_prints_one_json_line_per_task():
    import json

    proc = _run(
        "benchmarks/skybox_size.py", "--tasks", "cartpole-swingup", "--sizes", "64", "32",
        "--image-size", "16", "--repeats", "1",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    (line,) = proc.stdout.strip().splitlines()
    row = json.loads(line)
    assert row["task"] == "cartpole-swingup" and row["reference_size"] == 64
    assert set(row["sizes"]) == {"64", "32"} and row["sizes"]["64"]["max_diff"] == 0
    assert row["sizes"]["32"]["upload_ms"] > 0


def test_a_setting_the_run_does_not_use_is_refused_before_anything_is_written(tmp_path: Path):
    run = tmp_path / "run"
    cases = [
        (["--video-dir", "/nonexistent/videos"], "used only by env.backgrounds='davis'"),
        (
            ["--task", "driving", "--set", "env.compositing=paste"],
            "Control setting, which the task 'driving' does not use",
        ),
        (["--set", "env.compositing=paste", "--set", "env.skybox_size=100"], "used only by env.compositing"),
        (["--set", "agent.batchsize=64"], "unknown field 'batchsize'; did you mean 'batch_size'?"),
        (["--task", "cartpole-swingupp"], "did you mean 'cartpole-swingup'"),
        (["--method", "sarr"], "unknown method 'sarr'; did you mean 'sar'?"),
        (["--set", "seed_steps=4"], "seed_steps=4 is too few for sar, which samples windows of T=5"),
        (["--set", "method_options.num_thetaa=3"], "did you mean 'num_theta'"),
    ]
    for args, message in cases:
        proc = _run("-m", "sarl.cli", "train", *args, "--run-dir", str(run), timeout=120)
        assert proc.returncode == 2 and message in proc.stderr, proc.stderr[-1500:]
        assert "Traceback" not in proc.stderr and not run.exists()


def test_a_grid_sweep_dry_run_as_docs_analysis_shows_it(tmp_path: Path):
    """docs/analysis.md's ``sarl sweep ... --grid agent.lr=1e-3,5e-4 --dry-run``: six runs planned,
    in a folder per value; nothing written."""
    runs = tmp_path / "runs"
    proc = _run(
        "-m", "sarl.cli", "sweep", "--methods", "drq", "--tasks", "cartpole-swingup", "--seeds", "1-3",
        "--grid", "agent.lr=1e-3,5e-4", "--dry-run", "--runs-dir", str(runs), timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = proc.stdout.strip().splitlines()
    assert rows[-1] == "6 runs: 6 planned"
    assert (
        sum("drq agent.lr=1e-3" in r for r in rows) == 3 and sum("drq agent.lr=5e-4" in r for r in rows) == 3
    )
    assert not runs.exists()
    bad = _run(
        "-m", "sarl.cli", "sweep", "--methods", "drq", "--tasks", "cartpole-swingup", "--seeds", "1",
        "--grid", "agent.lr=1e-3,0", "--runs-dir", str(runs), timeout=120,
    )  # fmt: skip
    assert bad.returncode == 2 and "agent.lr=0" in bad.stderr and "out of range" in bad.stderr
    assert not runs.exists()


def test_the_readmes_python_snippet_runs_as_shown():
    """README.md's one Python block (a Gymnasium id of the benchmark), run as a script: the
    observation it prints is the one its comment says."""
    import re

    (code,) = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    proc = _run("-c", code, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "(9, 84, 84) uint8"


def test_docs_config_md_is_what_sarl_settings_prints():
    """docs/config.md is generated from the declarations (``sarl settings > docs/config.md``):
    stale when a setting, range, default or doc changes without it."""
    proc = _run("-m", "sarl.cli", "settings", timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout == (ROOT / "docs" / "config.md").read_text(), (
        "docs/config.md is stale: run `sarl settings > docs/config.md`"
    )
    rows = {ln.split(" | ")[0].strip("| `") for ln in proc.stdout.splitlines() if ln.startswith("| `")}
    assert {"env.image_size", "agent.lr", "frames", "num_theta", "cf_update"} <= rows


def test_every_range_and_resumable_field_comes_from_its_declaration():
    import dataclasses

    from sarl.config import RANGES, RESUMABLE_FIELDS, AgentConfig, DMCEnvConfig, DrivingEnvConfig, TrainConfig

    declared = {
        prefix + f.name: f.metadata
        for cls, prefix in (
            (DMCEnvConfig, "env."),
            (DrivingEnvConfig, "env."),
            (AgentConfig, "agent."),
            (TrainConfig, ""),
        )
        for f in dataclasses.fields(cls)
    }
    assert RANGES == {k: m["range"] for k, m in declared.items() if "range" in m}
    assert set(RESUMABLE_FIELDS) == {k for k, m in declared.items() if m.get("resumable")}
    assert RANGES["env.image_size"] == (8, None, False, False) and RANGES["agent.lr"] == (
        0.0,
        None,
        True,
        False,
    )
    assert {"frames", "label", "env.video_dir"} <= set(RESUMABLE_FIELDS) and "seed" not in RESUMABLE_FIELDS
