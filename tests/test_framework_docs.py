"""The snippets and commands of docs/envs.md "Gymnasium ids" and docs/own_agent.md
"Stable-Baselines3" / "TorchRL", run as a user runs them (a fresh interpreter, exit 0, output
checked); sarl without the framework extras."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.rendering


def _section(doc: str, heading: str) -> str:
    text = (ROOT / "docs" / doc).read_text()
    start = text.index(f"\n## {heading}\n")
    end = text.find("\n## ", start + 1)
    return text[start : end if end > 0 else None]


def _blocks(doc: str, heading: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", _section(doc, heading), flags=re.S)


def _run_python(code: str, cwd: Path) -> str:
    script = cwd / "snippet.py"
    script.write_text(code)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RL_WARNINGS": "0"}
    out = subprocess.run(
        [sys.executable, str(script)], cwd=cwd, capture_output=True, text=True, timeout=240, env=env
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_gymnasium_ids_snippets_run(tmp_path):
    make, vector = _blocks("envs.md", "Gymnasium ids", "python")
    assert (
        _run_python(make, tmp_path).strip().splitlines()[-1] == "sarl/cartpole-swingup-v0 (9, 64, 64) uint8"
    )
    # two processes, two seeds, two different scenes
    assert _run_python(vector, tmp_path).strip().splitlines()[-1] == "(2, 9, 32, 32) (2,) True"


def test_sb3_snippet_runs(tmp_path):
    pytest.importorskip("stable_baselines3", reason="the sb3 extra is not installed")
    (code,) = _blocks("own_agent.md", "Stable-Baselines3", "python")
    lines = _run_python(code, tmp_path).strip().splitlines()
    assert lines[-2].startswith("10 ['cs', 'loss', 'mse'") and lines[-1] == "10"
    assert (tmp_path / "sarsac.zip").stat().st_size > 0


def test_torchrl_command_runs():
    pytest.importorskip("torchrl", reason="the torchrl extra is not installed")
    (block,) = _blocks("own_agent.md", "TorchRL", "bash")
    argv = shlex.split(block.strip())
    assert argv[0] == "python"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RL_WARNINGS": "0"}
    out = subprocess.run(
        [sys.executable, *argv[1:]], cwd=ROOT, capture_output=True, text=True, timeout=240, env=env
    )
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["updates"] == 2
    assert {"loss_actor", "loss_qvalue", "loss_alpha", "loss_sar", "sar_mse"} <= set(got["losses"])


def test_sarl_imports_without_the_framework_extras():
    code = (
        "import sys\n"
        "for name in ('stable_baselines3', 'torchrl', 'tensordict'):\n"
        "    sys.modules[name] = None  # as if not installed\n"
        "import gymnasium, sarl, sarl.envs.gym\n"
        "assert 'sarl/cartpole-swingup-v0' in gymnasium.registry\n"
        "for mod, extra in (('sarl.integrations.sb3', 'sb3'), ('sarl.integrations.torchrl', 'torchrl')):\n"
        "    try:\n"
        "        __import__(mod)\n"
        "    except ImportError as e:\n"
        "        assert f\"pip install 'sarl[{extra}]'\" in str(e), e\n"
        "    else:\n"
        "        raise SystemExit(mod + ' imported without its extra')\n"
        "assert 'torch' not in sys.modules\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == "ok"
