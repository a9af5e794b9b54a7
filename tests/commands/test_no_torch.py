"""``sarl settings`` and ``sarl report`` read settings and run directories only: each runs, in a
fresh interpreter as the console script does, without importing torch (the methods are listed
from their settings, :mod:`sarl.config.methods`, not from their objectives)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run_cli(argv: list[str], cwd: Path) -> dict:
    """Run ``sarl.cli.main(argv)`` in a fresh interpreter; its exit status, output and the torch
    modules it had imported when it returned."""
    code = (
        "import contextlib, io, json, sys\n"
        "from sarl.cli import main\n"
        "out = io.StringIO()\n"
        "with contextlib.redirect_stdout(out):\n"
        f"    rc = main({argv!r})\n"
        "torch = sorted(m for m in sys.modules if m.split('.')[0] == 'torch')\n"
        "print(json.dumps({'rc': rc, 'stdout': out.getvalue(), 'torch': torch}))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=300, check=False
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_sarl_settings_imports_no_torch(tmp_path):
    got = _run_cli(["settings"], tmp_path)
    assert got["rc"] == 0 and got["torch"] == []
    assert got["stdout"] == (ROOT / "docs" / "config.md").read_text()  # every method's options listed


def test_sarl_report_imports_no_torch(tmp_path):
    """On the committed records of SAR against DrQ: the whole report, SAR's probability of
    improvement (the headline method) included."""
    out = tmp_path / "report"
    argv = ["report", str(ROOT / "results" / "sar_vs_drq"), "--out", str(out), "--bootstrap-reps", "20"]
    got = _run_cli(argv, tmp_path)
    assert got["rc"] == 0 and got["torch"] == []
    md = (out / "report.md").read_text()
    assert "## Probability of improvement of sar (rliable)" in md and "cartpole-swingup, sar" in md
