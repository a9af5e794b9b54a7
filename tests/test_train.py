"""End-to-end training on a real MuJoCo task at tiny budgets: run directory, resume, bad input."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from sarl.cli import main as cli_main
from sarl.config import AgentConfig, EnvConfig, TrainConfig
from sarl.replay import ReplayBuffer
from sarl.train import load_agent, train

pytestmark = pytest.mark.slow

TINY_AGENT = AgentConfig(hidden_dim=32, num_filters=8, batch_size=16)
TASK = "cartpole-swingup"  # action repeat 8: an episode is 125 agent steps


def tiny_cfg(**kw) -> TrainConfig:
    base = dict(env=EnvConfig(task=TASK), agent=TINY_AGENT, method="drq", seed=3, frames=8 * 130,
                seed_steps=100, eval_every_frames=8 * 130, eval_episodes=1,
                checkpoint_every_frames=1000, progress=False, num_threads=1)
    base.update(kw)
    return TrainConfig(**base)


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_training_run_writes_a_complete_run_directory(tmp_path):
    run = tmp_path / "run"
    summary = train(tiny_cfg(), run)
    assert summary["steps"] == 130 and summary["frames"] == 1040 and summary["updates"] == 30
    assert json.loads((run / "status.json").read_text())["state"] == "finished"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["env"]["task"] == TASK and cfg["agent"]["batch_size"] == 16
    meta = json.loads((run / "meta.json").read_text())
    assert "revision" in meta["git"] and meta["packages"]["torch"].startswith("2.13")
    train_rows = read_csv(run / "train.csv")
    assert [int(r["episode"]) for r in train_rows] == [0]  # one full episode of 125 steps
    assert int(train_rows[0]["frame"]) == 8 * int(train_rows[0]["step"]) == 1000
    assert float(train_rows[0]["train/critic_loss"]) > 0  # update metrics are logged
    # Means over the row's 30 updates: the actor metrics come from its 15 actor updates even
    # though the last update (the 30th, odd) did not step the actor.
    for col in ("train/actor_loss", "train/alpha", "train/entropy", "train/alpha_loss"):
        assert train_rows[0][col] != "", col
    ev = read_csv(run / "eval.csv")
    assert sorted(r["background"] for r in ev) == ["train", "unseen"]
    # Each episode names the video it showed: a training video, and an unseen one.
    shown = {r["background"]: r["video"] for r in ev}
    assert shown["train"].startswith("builtin/") and shown["unseen"].startswith("builtin/")
    assert shown["train"] != shown["unseen"]
    assert all(int(r["frame"]) == 1040 and int(r["length"]) == 125 for r in ev)
    assert (run / "videos" / "eval_train_1040.mp4").stat().st_size > 0
    assert (run / "videos" / "eval_unseen_1040.mp4").stat().st_size > 0
    ck = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    assert ck["counters"]["step"] == 130
    buf = ReplayBuffer(100_000, (9, 84, 84), 1, 3)
    buf.load(run / "checkpoints" / "replay.safetensors")
    assert buf.num_transitions_added == 130
    agent, _ = load_agent(run)
    assert agent.num_updates == 30


def test_clean_runs_evaluate_once_and_checkpoint_by_wall_time(tmp_path, monkeypatch):
    from sarl import train as train_mod

    written = []
    real = train_mod._Trainer.checkpoint

    def spy(self):
        written.append(self.step)
        real(self)

    monkeypatch.setattr(train_mod._Trainer, "checkpoint", spy)
    run = tmp_path / "clean"
    cfg = tiny_cfg(env=EnvConfig(task=TASK, backgrounds="none"), eval_episodes=2, save_video=False,
                   checkpoint_every_frames=10**9, checkpoint_every_minutes=0.0)
    train(cfg, run)
    ev = read_csv(run / "eval.csv")
    # backgrounds="none": both sets would be the same images, so one "clean" evaluation.
    assert [r["background"] for r in ev] == ["clean", "clean"] and {r["video"] for r in ev} == {"none"}
    assert written == [125, 130]  # the first episode end is past the 0-minute clock; then the end
    written.clear()
    train(dataclasses.replace(cfg, checkpoint_every_minutes=None), tmp_path / "by-frames")
    assert written == [130]  # by frames only (10**9): just the end of the budget


def test_existing_run_directory_is_never_overwritten(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "precious.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="--resume"):
        train(tiny_cfg(), run)
    assert (run / "precious.txt").read_text() == "keep me"
    assert sorted(p.name for p in run.iterdir()) == ["precious.txt"]


def test_resume_with_a_different_config_is_refused(tmp_path):
    run = tmp_path / "run"
    train(tiny_cfg(frames=8 * 110, eval_every_frames=10**9), run)
    with pytest.raises(ValueError, match="seed"):
        train(tiny_cfg(seed=4, eval_every_frames=10**9), run, resume=True)


def _cli(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "sarl.cli", *args]


def test_sigkill_then_resume_loses_and_duplicates_nothing(tmp_path):
    run = tmp_path / "run"
    total_steps = 400  # 3 full episodes + 25 steps
    args = ["train", "--task", TASK, "--method", "drq", "--seed", "5", "--run-dir", str(run),
            "--frames", str(8 * total_steps), "--no-progress",
            "--set", "agent.hidden_dim=32", "--set", "agent.num_filters=8", "--set", "agent.batch_size=16",
            "--set", "seed_steps=100", "--set", "eval_every_frames=100000", "--set", "eval_episodes=1",
            "--set", "checkpoint_every_frames=1000", "--set", "num_threads=1", "--set", "save_video=false"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(_cli(args), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ck = run / "checkpoints" / "latest.pt"
    deadline = time.time() + 240
    # Kill once the second checkpoint (end of episode 2, step 250) exists and the run has moved on.
    while time.time() < deadline:
        if ck.exists() and (run / "train.csv").exists() and len(read_csv(run / "train.csv")) >= 2:
            c = torch.load(ck, weights_only=True)["counters"]["step"]
            if c >= 250:
                time.sleep(1.0)
                break
        if proc.poll() is not None:
            pytest.fail(f"training ended before it could be killed: {proc.stderr.read().decode()}")
        time.sleep(0.2)
    else:
        proc.kill()
        pytest.fail("no checkpoint appeared in time")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert json.loads((run / "status.json").read_text())["state"] == "running"  # killed, not finished
    # Resume through the CLI.
    rc = subprocess.run(_cli(["train", "--resume", "--run-dir", str(run), "--no-progress"]), env=env,
                        capture_output=True, text=True, timeout=400)
    assert rc.returncode == 0, rc.stderr
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "finished" and status["step"] == total_steps
    buf = ReplayBuffer(100_000, (9, 84, 84), 1, 3)
    buf.load(run / "checkpoints" / "replay.safetensors")
    # Exactly one transition per agent step: none lost, none duplicated.
    assert buf.num_transitions_added == total_steps
    assert len(buf) == total_steps
    episodes = [int(r["episode"]) for r in read_csv(run / "train.csv")]
    assert episodes == [0, 1, 2]
    steps = [int(r["step"]) for r in read_csv(run / "train.csv")]
    assert steps == [125, 250, 375]
    ev = read_csv(run / "eval.csv")
    assert len(ev) == 2 and {r["background"] for r in ev} == {"train", "unseen"}
    meta = json.loads((run / "meta.json").read_text())
    assert len(meta["resumed"]) == 1


def test_nan_loss_stops_with_a_clear_message_and_keeps_the_last_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    # lr=1e30: one Adam step blows the weights up, the next loss overflows to inf/NaN.
    args = ["train", "--task", TASK, "--method", "drq", "--run-dir", str(run), "--frames", "2000",
            "--no-progress", "--set", "agent.hidden_dim=32", "--set", "agent.num_filters=8",
            "--set", "agent.batch_size=16", "--set", "agent.lr=1e30", "--set", "seed_steps=125",
            "--set", "checkpoint_every_frames=1000", "--set", "num_threads=1"]
    assert cli_main(args) == 2
    err = capsys.readouterr().err
    assert "non-finite loss" in err
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "failed" and "last good checkpoint kept" in status["message"]
    ck = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    assert ck["counters"]["step"] == 125  # the checkpoint written before updates started
    agent, _ = load_agent(run)
    assert all(torch.isfinite(p).all() for p in agent.parameters())


def test_bad_input_gives_clear_errors(tmp_path, capsys):
    assert cli_main(["train", "--method", "nope", "--run-dir", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "unknown method 'nope'" in err and "drq" in err and "sar" in err
    assert cli_main(["train", "--task", "cartpole-flyaway", "--run-dir", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "cartpole-flyaway" in err and "cartpole-swingup" in err
    assert cli_main(["eval", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "notarun").mkdir()
    assert cli_main(["eval", str(tmp_path / "notarun")]) == 2
    assert "config.json is missing" in capsys.readouterr().err
    assert cli_main(["train", "--set", "agent.batchsize=3", "--run-dir", str(tmp_path / "c")]) == 2
    assert "batchsize" in capsys.readouterr().err


def test_eval_command_on_a_corrupt_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny_cfg(frames=8 * 101, eval_every_frames=10**9), run)
    assert cli_main(["eval", str(run), "--episodes", "1"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["backgrounds"] == "unseen" and len(list((run / "evals").glob("*.json"))) == 1
    (run / "checkpoints" / "latest.pt").write_bytes(b"truncated")
    assert cli_main(["eval", str(run)]) == 2
    assert "corrupt" in capsys.readouterr().err


def test_overlapped_env_stepping_gives_the_same_run(tmp_path):
    a, b = tmp_path / "off", tmp_path / "on"
    for run, mode in ((a, "off"), (b, "on")):
        train(tiny_cfg(frames=8 * 110, eval_every_frames=10**9, eval_episodes=0, overlap_env=mode), run)
    ra, rb = (torch.load(r / "checkpoints" / "latest.pt", weights_only=True) for r in (a, b))
    for k, v in ra["agent"]["model"].items():
        assert torch.equal(v, rb["agent"]["model"][k]), k
    from safetensors.numpy import load_file

    fa, fb = (load_file(r / "checkpoints" / "replay.safetensors") for r in (a, b))
    assert all((fa[k] == fb[k]).all() for k in fa)


def test_driving_run_logs_the_table4_metrics_and_report_reads_them(tmp_path):
    from sarl.config import default_config

    cfg = default_config("driving", "drq", seed=2)
    import dataclasses

    cfg = dataclasses.replace(cfg, agent=TINY_AGENT, frames=4 * 30, seed_steps=20, eval_every_frames=10**9,
                              eval_episodes=1, progress=False, num_threads=1, save_video=False)
    assert cfg.env.resolved_action_repeat == 4 and default_config("driving").agent.batch_size == 128
    run = tmp_path / "runs" / "driving" / "drq" / "seed2"
    train(cfg, run)
    ev = read_csv(run / "eval.csv")
    assert {r["background"] for r in ev} == {"train", "unseen"}
    for r in ev:
        for k in ("distance", "reached_horizon", "mean_abs_steer", "mean_brake", "crash_intensity"):
            assert r[k] != "", k
        assert float(r["distance"]) >= 0.0 and float(r["crash_intensity"]) >= 0.0
    assert cli_main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "report")]) == 0
    md = (tmp_path / "report" / "report.md").read_text()
    assert "crash" in md.lower() and "distance" in md.lower()
