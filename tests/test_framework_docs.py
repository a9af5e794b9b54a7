"""sarl without the framework extras: the Gymnasium ids register, and each integration's import
names the extra to install. (The snippets and commands of docs/envs.md "Gymnasium ids" and
docs/own_agent.md "Stable-Baselines3" / "TorchRL" are run by tests/test_docs_commands.py, with
every other code block of the docs.)"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.rendering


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
