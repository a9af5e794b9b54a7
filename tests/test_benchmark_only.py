"""The benchmark without the learner: the environments load and run without torch, and a
Gymnasium ``AsyncVectorEnv`` runs two different ids side by side (each in a fresh interpreter,
as a user's script runs them; docs/envs.md, "The benchmark without the learner")."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.rendering


def _run(code: str, tmp_path) -> dict:
    script = tmp_path / "script.py"
    script.write_text(code)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=240, env=env
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_sarl_envs_and_a_gymnasium_id_import_no_torch(tmp_path):
    got = _run(
        "import json, sys\n"
        "import gymnasium\n"
        "import numpy as np\n"
        "import sarl.envs\n"
        "after_import = sorted(m for m in sys.modules if m.split('.')[0] == 'torch')\n"
        "env = gymnasium.make('sarl/cheetah-run-v0', image_size=16, render_quality='draft')\n"
        "obs, _ = env.reset(seed=0)\n"
        "obs, reward, *_ = env.step(np.zeros(env.action_space.shape, np.float32))\n"
        "env.close()\n"
        "print(json.dumps({'after_import': after_import, 'mujoco': 'mujoco' in sys.modules,\n"
        "    'torch': sorted(m for m in sys.modules if m.split('.')[0] == 'torch'),\n"
        "    'shape': list(obs.shape), 'reward': float(reward)}))\n",
        tmp_path,
    )
    assert got["after_import"] == [] and got["torch"] == []
    assert got["mujoco"] and got["shape"] == [9, 16, 16]  # the env really ran
    assert 0.0 <= got["reward"] <= 1.0


def test_an_async_vector_env_over_two_ids_steps_and_resets(tmp_path):
    got = _run(
        "import json\n"
        "import gymnasium\n"
        "import numpy as np\n"
        "import sarl\n"
        "ids = ['sarl/cartpole-swingup-v0', 'sarl/cartpole-balance-v0']\n"
        "kw = dict(image_size=16, render_quality='draft')\n"
        "if __name__ == '__main__':\n"
        "    fns = [lambda i=i: gymnasium.make(i, **kw) for i in ids]\n"
        "    envs = gymnasium.vector.AsyncVectorEnv(fns, context='spawn')\n"
        "    first, _ = envs.reset(seed=[0, 1])\n"
        "    zero = np.zeros(envs.action_space.shape, np.float32)\n"
        "    rewards = []\n"
        "    for _ in range(3):\n"
        "        obs, reward, terminated, truncated, infos = envs.step(zero)\n"
        "        rewards.append(reward.tolist())\n"
        "    again, _ = envs.reset(seed=[0, 1])\n"
        "    ids_seen = envs.get_attr('spec')\n"
        "    envs.close()\n"
        "    print(json.dumps({'shape': list(obs.shape), 'rewards': rewards,\n"
        "        'ids': [s.id for s in ids_seen],\n"
        "        'moved': bool((obs != first).any()), 'replayed': bool((again == first).all()),\n"
        "        'differ': bool((first[0] != first[1]).any()),\n"
        "        'done': [bool(x) for x in np.concatenate([terminated, truncated])]}))\n",
        tmp_path,
    )
    assert got["ids"] == ["sarl/cartpole-swingup-v0", "sarl/cartpole-balance-v0"]
    assert got["shape"] == [2, 9, 16, 16]
    assert len(got["rewards"]) == 3 and all(len(r) == 2 for r in got["rewards"])
    # balance starts upright (reward near 1), swing-up hanging down (reward near 0)
    assert all(b > 0.5 > s for s, b in got["rewards"]), got["rewards"]
    assert got["moved"] and got["replayed"] and got["differ"]
    assert got["done"] == [False] * 4
