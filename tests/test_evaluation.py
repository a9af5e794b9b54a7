"""sarl.evaluation without rendering: the seed of every evaluation, the episodes' rows, the
conditions of ``sarl eval`` and what it refuses, on stand-in environments and agents. (Real
evaluations: test_train.py, test_eval_conditions.py.)"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import tiny_cfg, tiny_env
from sarl import evaluation
from sarl.evaluation import (
    EvaluationInterrupted,
    checked_env_sets,
    condition_of,
    eval_envs,
    evaluate,
    evaluate_run,
    is_records,
)
from sarl.rundir import RunDir


class _Env:
    """Episodes of ``length`` steps of reward 1 showing ``video``, its split and seed kept."""

    def __init__(self, split: str = "train", seed: int = 0, length: int = 3, video: str = "builtin/a"):
        self.split, self.seed, self.length, self.video = split, seed, length, video
        self.t, self.closed = 0, False

    def reset(self) -> np.ndarray:
        self.t = 0
        return np.zeros((9, 4, 4), np.uint8)

    def step(self, action: np.ndarray) -> SimpleNamespace:
        self.t += 1
        done = self.t == self.length
        info = {"background": self.video, **({"episode_metrics": {"km": 2}} if done else {})}
        return SimpleNamespace(obs=np.zeros((9, 4, 4), np.uint8), reward=1.0, done=done, info=info)

    def close(self) -> None:
        self.closed = True


class _Agent:
    num_updates = 7

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        assert deterministic
        return np.zeros(1, np.float32)


@pytest.fixture
def made(monkeypatch):
    """The environments sarl.envs.make_env was asked for: ``(split, seed)`` each."""
    import sarl.envs

    asked: list[tuple[str, int]] = []

    def make_env(cfg, split, seed):
        asked.append((split, seed))
        return _Env(split, seed)

    monkeypatch.setattr(sarl.envs, "make_env", make_env)
    return asked


def test_the_evaluation_sets_have_their_own_seeds(made):
    envs = eval_envs(tiny_cfg(seed=5))
    assert {k: (e.split, e.seed) for k, e in envs.items()} == {
        "train": ("train", 10_005),
        "unseen": ("unseen", 20_005),
    }
    made.clear()
    clean = eval_envs(tiny_cfg(seed=5, env=tiny_env(backgrounds="none")))
    assert {k: (e.split, e.seed) for k, e in clean.items()} == {"clean": ("train", 10_005)}
    assert evaluation.EVAL_COMMAND_SEED_OFFSET == 30_000  # sarl eval's default, apart from both


def test_each_episode_gives_its_return_length_video_and_metrics():
    rows = evaluate(_Agent(), _Env(length=4, video="builtin/b"), episodes=2)
    assert rows == [{"return": 4.0, "length": 4, "video": "builtin/b", "km": 2.0}] * 2


def test_an_evaluation_asked_to_stop_returns_nothing():
    calls = []

    def should_stop() -> bool:
        calls.append(1)
        return len(calls) > 5

    with pytest.raises(EvaluationInterrupted, match="episode 2 of 3"):
        evaluate(_Agent(), _Env(length=3), episodes=3, should_stop=should_stop)


def test_conditions_name_the_split_and_each_override_safely():
    assert condition_of("unseen", []) == "unseen"
    assert condition_of("train", ["env.compositing=paste", "env.camera_distraction=0.5"]) == (
        "train+compositing=paste+camera_distraction=0.5"
    )
    assert condition_of("unseen", ["env.video_dir=/data/my videos"]) == "unseen+video_dir=_data_my_videos"


def test_env_sets_are_sorted_and_may_not_change_the_agent():
    assert checked_env_sets(["env.z=1", "env.a=2"]) == ["env.a=2", "env.z=1"]
    with pytest.raises(ValueError, match="sarl tsne changes only the environment"):
        checked_env_sets(["agent.lr=1"], "sarl tsne")
    with pytest.raises(ValueError, match="changes only the environment"):
        checked_env_sets(["env.compositing"])
    with pytest.raises(ValueError, match="would change the agent's inputs"):
        checked_env_sets(["env.frame_stack=2"])


def test_a_records_folder_has_final_weights_and_no_checkpoint(tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    assert not is_records(run)
    (run / "weights.safetensors").write_bytes(b"w")
    assert is_records(run)  # (an empty checkpoints folder holds none)
    (run / "checkpoints" / "ckpt-000000125").mkdir()
    assert not is_records(run)


def _a_run(tmp_path: Path, seed: int = 3) -> Path:
    run = tmp_path / "run"
    run.mkdir()
    RunDir(run).write_config(tiny_cfg(seed=seed))
    return run


def test_sarl_eval_plays_the_split_from_its_own_seed_and_writes_one_result(tmp_path, made, monkeypatch):
    import sarl.build

    run = _a_run(tmp_path, seed=3)
    loaded = []

    def load_agent(run_dir, device, prefer):
        loaded.append((Path(run_dir), device, prefer))
        return _Agent(), RunDir(run_dir).read_config()

    monkeypatch.setattr(sarl.build, "load_agent", load_agent)
    sets = ["env.compositing=paste"]
    result = evaluate_run(run, "unseen", sets, checkpoint=125, episodes=2)
    assert loaded == [(run, "cpu", 125)] and made == [("unseen", 30_003)]
    assert result["seed"] == 30_003 and result["condition"] == "unseen+compositing=paste"
    assert result["mean_return"] == 3.0 and result["std_return"] == 0.0 and result["updates"] == 7
    assert result["checkpoint"] == 125 and result["env_overrides"] == sets and result["video"] is None
    (written,) = RunDir(run).evals.glob("*.json")
    assert written.name.startswith("unseen+compositing=paste_") and json.loads(written.read_text()) == result
    made.clear()
    again = evaluate_run(run, "train", [], seed=11, episodes=1, out=tmp_path / "elsewhere" / "evals")
    assert made == [("train", 11)] and again["seed"] == 11
    assert len(list((tmp_path / "elsewhere" / "evals").glob("train_*.json"))) == 1


def test_sarl_eval_refuses_before_loading_anything(tmp_path, monkeypatch):
    import sarl.build

    def load_agent(*a, **k):
        raise AssertionError("loaded")

    monkeypatch.setattr(sarl.build, "load_agent", load_agent)
    run = _a_run(tmp_path)
    with pytest.raises(ValueError, match="--episodes must be >= 1"):
        evaluate_run(run, "unseen", [], episodes=0)
    with pytest.raises(ValueError, match="would change the agent's inputs"):
        evaluate_run(run, "unseen", ["env.image_size=64"])
    with pytest.raises(ValueError, match="env.compositing"):
        evaluate_run(run, "unseen", ["env.compositing=glue"])  # a value the config refuses
    (run / "weights.safetensors").write_bytes(b"w")
    with pytest.raises(ValueError, match="is a records folder"):
        evaluate_run(run, "unseen", [])
    assert not RunDir(run).evals.exists()
