"""End-to-end training on a real MuJoCo task at tiny budgets: run directory, resume, bad input."""

from __future__ import annotations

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

from conftest import (
    TASK,
    TINY_AGENT,
    latest_payload,
    load_replay,
    read_csv,
    records,
    tiny_cfg,
    tiny_env,
    tiny_sets,
)
from sarl.agent import native_bf16
from sarl.build import load_agent
from sarl.cli import main as cli_main
from sarl.train import train

pytestmark = [pytest.mark.slow, pytest.mark.rendering]


def test_training_run_writes_a_complete_run_directory(tmp_path):
    run = tmp_path / "run"
    summary = train(tiny_cfg(env=tiny_env(render_quality="full")), run)  # the benchmark's images
    assert summary["steps"] == 130 and summary["frames"] == 1040 and summary["updates"] == 30
    # one name per rate: the summary's counts every frame of the process (docs/run_directory.md)
    assert summary["process_frames_per_s"] > 0 and "fps" not in summary
    assert json.loads((run / "status.json").read_text())["state"] == "finished"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["env"]["task"] == TASK and cfg["agent"]["batch_size"] == 16
    meta = json.loads((run / "meta.json").read_text())
    assert "revision" in meta["git"] and meta["packages"]["torch"].startswith("2.13")
    assert meta["cpu"] and meta["cpu_count"] == os.cpu_count() and meta["torch_threads"] >= 1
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
    ckpts = sorted(p.name for p in (run / "checkpoints").iterdir() if p.name.startswith("ckpt-"))
    assert ckpts == ["ckpt-000000125", "ckpt-000000130"]  # the newest and the fallback
    torch.load(run / "checkpoints" / "ckpt-000000130" / "state.pt", weights_only=True)  # no pickle
    assert latest_payload(run)["counters"]["step"] == 130
    buf = load_replay(run)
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
    cfg = tiny_cfg(
        env=tiny_env(backgrounds="none"),
        eval_episodes=2,
        save_video=False,
        checkpoint_every_frames=10**9,
        checkpoint_every_minutes=0.0,
    )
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


def test_a_run_that_cannot_build_its_environment_leaves_no_directory(tmp_path):
    run = tmp_path / "run"
    cfg = tiny_cfg(env=tiny_env(backgrounds="davis", video_dir=str(tmp_path / "no-davis")))
    with pytest.raises((FileNotFoundError, ValueError), match="no-davis"):
        train(cfg, run)
    assert not run.exists()  # fix the flag and start again: nothing to clean up


def test_resuming_a_finished_run_keeps_its_summary_and_the_wall_time_adds_up(tmp_path):
    run = tmp_path / "run"
    cfg = tiny_cfg(save_video=False)
    first = train(cfg, run)
    rows = read_csv(run / "train.csv")
    assert 0 < float(rows[-1]["wall_time"]) <= first["wall_time"]
    assert latest_payload(run)["counters"]["wall_time"] == pytest.approx(first["wall_time"], abs=5.0)
    again = train(dataclasses.replace(cfg, label="relabelled"), run, resume=True)  # nothing to train
    assert again == first and json.loads((run / "summary.json").read_text()) == first
    assert json.loads((run / "status.json").read_text())["state"] == "finished"


def _cli(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "sarl.cli", *args]


KILL_ARGS = [
    "--task",
    TASK,
    "--method",
    "drq",
    "--seed",
    "5",
    "--no-progress",
    *tiny_sets(
        seed_steps=100,
        eval_every_frames=2000,
        eval_episodes=1,
        checkpoint_every_frames=1000,
        num_threads=1,
        save_video=False,
    ),
]
KILL_STEPS = 500  # 4 episodes; a checkpoint at every episode end (1000 frames), evals at 2k and 4k
KILLS = 4  # at most; the odd ones while a checkpoint is being written


@pytest.mark.heavy
def test_sigkill_at_random_moments_then_resume_matches_an_unkilled_run(tmp_path):
    """Fault injection: SIGKILL a real run 3-4 times at random moments, half of them while a
    checkpoint is being written, resume each time; the records equal those of a run never killed
    (fp32, one thread: the same numbers), none duplicated or missing, and no kill loses more than
    the work since the last checkpoint."""
    import random

    ref = tmp_path / "unkilled"
    frames = ["--frames", str(8 * KILL_STEPS)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    # The reference runs beside the killed one (one thread each: the CI machine has two cores,
    # which an xdist worker running other tests also shares);
    # its stderr goes to a file, which no full pipe can block.
    ref_err = tmp_path / "unkilled.stderr"
    with ref_err.open("w") as err_file:
        ref_proc = subprocess.Popen(
            _cli(["train", *KILL_ARGS, *frames, "--run-dir", str(ref)]),
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=err_file,
        )
    run = tmp_path / "killed"
    try:
        kills, during_write = _kill_and_resume(run, frames, env, random.Random(0))
    except BaseException:
        ref_proc.kill()  # the test failed: leave no reference run behind
        raise
    assert kills >= KILLS - 1 and during_write >= 2, (kills, during_write)
    assert ref_proc.wait(timeout=600) == 0, ref_err.read_text()
    assert json.loads((run / "status.json").read_text())["state"] == "finished"
    got, want = records(run), records(ref)
    assert [r["step"] for r in got["train.csv"]] == [str(125 * k) for k in range(1, 5)]
    walls = [float(r["wall_time"]) for r in read_csv(run / "train.csv")]
    assert walls == sorted(walls) and walls[0] > 0  # the clock went on across every resume
    assert got == want  # same episodes, returns, update metrics and evaluations, bit for bit
    buf = load_replay(run)
    assert buf.num_transitions_added == KILL_STEPS and len(buf) == KILL_STEPS
    for k, v in latest_payload(ref)["agent"]["model"].items():
        assert torch.equal(v, latest_payload(run)["agent"]["model"][k]), k


def _kill_and_resume(run: Path, frames: list[str], env: dict[str, str], rng) -> tuple[int, int]:
    """Start the run of ``test_sigkill...``, SIGKILL it up to :data:`KILLS` times (odd kills while
    a checkpoint is being written), resuming it each time, until it finishes. Returns ``(kills,
    kills that caught a checkpoint being written)``."""
    kills = during_write = 0
    while True:
        # Killed before its config.json existed, the run directory is still empty: start it again.
        new = not (run / "config.json").exists()
        cmd = (
            ["train", *KILL_ARGS, *frames, "--run-dir", str(run)]
            if new
            else ["train", "--resume", "--run-dir", str(run), "--no-progress"]
        )
        before = _checkpoint_step(run)
        started = time.time()
        proc = subprocess.Popen(_cli(cmd), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        delay = rng.uniform(0.0, 2.0)
        at_write = kills % 2 == 1 and before is not None  # (a fallback checkpoint exists)
        if kills < KILLS and _wait_to_kill(proc, run, started, at_write=at_write, delay=delay):
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            kills += 1
            during_write += _checkpoint_being_written(run)  # its temp files were left behind
            after = _checkpoint_step(run)
            assert after is None or before is None or after >= before  # never went back
            continue
        assert proc.wait(timeout=600) == 0, proc.stderr.read().decode()
        return kills, during_write


def _checkpoint_being_written(run: Path) -> bool:
    ck = run / "checkpoints"
    return ck.exists() and (any(ck.glob("ckpt-*.tmp")) or any(ck.glob("replay/.chunk-*.tmp*")))


def _wait_to_kill(proc, run: Path, started: float, at_write: bool, delay: float) -> bool:
    """Wait until the (re)started run is training (status.json rewritten) and, unless
    ``at_write``, has written a checkpoint of its own (so every kill lets the run progress), then
    ``delay`` seconds; with ``at_write``, until a checkpoint write is under way. False if the run
    ended first."""
    status = run / "status.json"
    before = _checkpoint_step(run)
    while not (status.exists() and status.stat().st_mtime >= started) or (
        not at_write and _checkpoint_step(run) in (None, before)
    ):
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    until = time.time() + (60.0 if at_write else delay)
    while time.time() < until:
        if proc.poll() is not None:
            return False
        if at_write and _checkpoint_being_written(run):
            return True
        time.sleep(0.001 if at_write else 0.05)
    return proc.poll() is None


def _checkpoint_step(run: Path) -> int | None:
    from sarl.checkpoint import CheckpointStore

    return CheckpointStore(run / "checkpoints").newest_step() if (run / "checkpoints").exists() else None


@pytest.mark.heavy
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_sigint_checkpoint_and_exit_interrupted(tmp_path, sig):
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        _cli(["train", *KILL_ARGS, "--frames", str(8 * 250), "--run-dir", str(run)]),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 240
    while time.time() < deadline and not (run / "train.csv").exists():  # mid-run: past episode 0
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.2)
    proc.send_signal(sig)
    time.sleep(0.2)
    proc.send_signal(sig)  # a second one while the first is handled changes nothing
    assert proc.wait(timeout=120) == 75  # EXIT_INTERRUPTED
    err = proc.stderr.read().decode()
    assert "interrupted by" in err and "Traceback" not in err, err
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "interrupted" and "--resume" in status["message"]
    step = latest_payload(run)["counters"]["step"]
    assert step == status["step"] and step >= 125  # a checkpoint where the run stood
    rc = subprocess.run(
        _cli(["train", "--resume", "--run-dir", str(run), "--no-progress"]),
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert rc.returncode == 0, rc.stderr
    assert f"resuming {run} from frame {8 * step} (checkpoint ckpt-{step:09d})" in rc.stderr
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "finished" and status["step"] == 250
    assert load_replay(run).num_transitions_added == 250  # one transition per agent step
    eps = [int(r["episode"]) for r in read_csv(run / "train.csv")]
    assert eps == list(range(len(eps)))  # no episode twice


EVAL_ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _start_until_evaluating(run: Path, eval_step: int, checkpoint_step: int) -> subprocess.Popen:
    """A 140-step run evaluating (4 episodes a set, with videos) at agent step ``eval_step``,
    returned once the first episode of that evaluation has written its video."""
    args = [
        "train", "--task", TASK, "--method", "drq", "--seed", "5", "--no-progress",
        "--frames", str(8 * 140), "--run-dir", str(run),
        *tiny_sets(seed_steps=100, eval_every_frames=8 * eval_step, eval_episodes=4,
                   checkpoint_every_frames=8 * checkpoint_step, num_threads=1, save_video=True),
    ]  # fmt: skip
    proc = subprocess.Popen(_cli(args), env=EVAL_ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first_video = run / "videos" / f"eval_train_{8 * eval_step}.mp4"
    deadline = time.time() + 300
    while time.time() < deadline and not first_video.exists():
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.05)
    return proc


def _resume_and_check_the_evaluation(run: Path, eval_step: int, says: str) -> None:
    """Resume the run of :func:`_start_until_evaluating`: it says ``says`` and eval.csv holds two
    evaluations, each whole: the one at ``eval_step``, done again, and the last one; none at
    the step after the resume."""
    rc = subprocess.run(
        _cli(["train", "--resume", "--run-dir", str(run), "--no-progress"]),
        env=EVAL_ENV, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert rc.returncode == 0, rc.stderr
    assert says in rc.stderr and "its evaluation there is done again" in rc.stderr, rc.stderr
    rows = read_csv(run / "eval.csv")
    assert sorted({int(r["frame"]) for r in rows}) == [8 * eval_step, 8 * 140]
    for frame in (8 * eval_step, 8 * 140):
        got = [(r["background"], int(r["episode"])) for r in rows if int(r["frame"]) == frame]
        assert sorted(got) == [(bg, i) for bg in ("train", "unseen") for i in range(4)]


@pytest.mark.heavy
def test_two_signals_during_an_evaluation_then_the_resume_does_it_again_whole(tmp_path):
    """Two SIGTERMs 0.2 s apart in the middle of an evaluation (its first episode's video is
    written, three of its eight episodes are left): a checkpoint, status interrupted, exit 75, no
    eval.csv row of it; the resume does that evaluation again, whole, at the same frame."""
    run = tmp_path / "run"
    proc = _start_until_evaluating(run, eval_step=130, checkpoint_step=125)
    proc.send_signal(signal.SIGTERM)
    time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=120) == 75
    err = proc.stderr.read().decode()
    assert "Traceback" not in err, err
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "interrupted" and status["step"] == 130
    assert latest_payload(run)["counters"]["eval_pending"] is True
    assert not (run / "eval.csv").exists() or not read_csv(run / "eval.csv")
    _resume_and_check_the_evaluation(run, 130, f"from frame {8 * 130}")


@pytest.mark.heavy
def test_sigkill_during_an_evaluation_loses_only_the_evaluation(tmp_path):
    """An evaluation due at an episode's end is preceded by a checkpoint that has it pending:
    SIGKILLed in the middle of it (no handler runs), the run resumes from that checkpoint, at
    the evaluation's frame, and does the evaluation again, whole."""
    run = tmp_path / "run"
    proc = _start_until_evaluating(run, eval_step=125, checkpoint_step=1000)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    counters = latest_payload(run)["counters"]
    assert (counters["step"], counters["eval_pending"]) == (125, True)
    _resume_and_check_the_evaluation(run, 125, f"from frame {8 * 125} (checkpoint ckpt-{125:09d})")


def test_resume_without_a_checkpoint_says_it_starts_over(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    base = ["train", "--task", TASK, "--method", "drq", "--no-progress", "--run-dir", str(run)]
    sets = tiny_sets(seed_steps=50, eval_episodes=0, num_threads=1)
    rc = subprocess.run(
        _cli([*base, "--frames", "400", *sets]), env=env, capture_output=True, text=True, timeout=300
    )
    assert rc.returncode == 0, rc.stderr
    import shutil

    shutil.rmtree(run / "checkpoints")  # as if the process had died before its first checkpoint
    rc = subprocess.run(
        _cli(["train", "--resume", "--run-dir", str(run), "--no-progress"]),
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert rc.returncode == 0, rc.stderr
    assert "has no checkpoint yet: starting over from frame 0" in rc.stderr


def test_nan_loss_stops_with_a_clear_message_and_keeps_the_last_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    # lr=1e30: one Adam step blows the weights up, the next loss overflows to inf/NaN.
    args = [
        "train",
        "--task",
        TASK,
        "--method",
        "drq",
        "--run-dir",
        str(run),
        "--frames",
        "2000",
        "--no-progress",
        *tiny_sets(agent__lr=1e30, seed_steps=125, checkpoint_every_frames=1000, num_threads=1),
    ]
    assert cli_main(args) == 2
    err = capsys.readouterr().err
    assert "non-finite loss" in err
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "failed" and "last good checkpoint kept" in status["message"]
    assert latest_payload(run)["counters"]["step"] == 125  # the checkpoint written before updates started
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
    # Types and ranges are checked before anything is written.
    for bad, said in (
        ("agent.batch_size=abc", "agent.batch_size='abc' must be an integer"),
        ("agent.batch_size=-5", "agent.batch_size=-5 is out of range: valid values lie in [1, inf)"),
        ("agent.discount=1.5", "agent.discount=1.5 is out of range"),
        (
            "agent.precision=fp16",
            "agent.precision='fp16' is not valid; did you mean 'bf16'? valid: ['fp32', 'bf16', 'auto']",
        ),
        ("save_video=1", "save_video=1 must be a boolean"),
        ("method_options.num_theta=0", "method_options.num_theta=0 is out of range"),
        ("method_options.variant=ref", "method_options.variant='ref' is not valid"),
    ):
        assert cli_main(["train", "--set", bad, "--run-dir", str(tmp_path / "d")]) == 2
        assert said in capsys.readouterr().err, bad
        assert not (tmp_path / "d").exists()


def test_resume_flags_that_change_the_experiment_are_refused(tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny_cfg(frames=8 * 101, eval_every_frames=10**9), run)
    for flags, said in (
        (["--method", "sar"], "the run trains 'drq'"),
        (["--seed", "9"], "seed: 3 -> 9"),
        # --fast asks precision "auto", which a resume resolves to the stored fp32: only the
        # layout changes, and that is refused
        (["--fast"], "agent.channels_last: False -> True"),
        (["--backgrounds", "none"], "env.backgrounds: 'builtin' -> 'none'"),
        (["--set", "agent.lr=0.001"], "agent.lr: 0.0005 -> 0.001"),
    ):
        assert cli_main(["train", "--resume", "--run-dir", str(run), *flags]) == 2
        assert said in capsys.readouterr().err, flags
    assert cli_main(["train", "--resume", "--run-dir", str(run), "--fast"]) == 2
    assert "precision" not in capsys.readouterr().err
    # Resumable fields may change (here: more frames, another eval cadence).
    assert (
        cli_main(
            [
                "train",
                "--resume",
                "--run-dir",
                str(run),
                "--frames",
                str(8 * 105),
                "--no-progress",
                "--set",
                "eval_episodes=1",
            ]
        )
        == 0
    )


def test_auto_precision_is_fixed_when_a_run_starts_and_kept_when_it_resumes(tmp_path, capsys):
    cpu = torch.device("cpu")
    native = native_bf16(cpu)
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():  # the kernel's list of the CPU's instruction sets, not torch's probes
        assert native == bool({"amx_tile", "avx512_bf16"} & set(cpuinfo.read_text().split()))
    short = dict(frames=8 * 101, eval_every_frames=10**9, save_video=False)
    run = tmp_path / "auto"
    train(tiny_cfg(agent=dataclasses.replace(TINY_AGENT, precision="auto"), **short), run)
    stored = json.loads((run / "config.json").read_text())["agent"]["precision"]
    assert stored == ("bf16" if native else "fp32")
    assert json.loads((run / "meta.json").read_text())["bf16_hardware"] is native
    # A run started in the other precision keeps it when continued with "auto" (as --fast asks).
    other = "fp32" if native else "bf16"
    run = tmp_path / "other"
    capsys.readouterr()
    train(tiny_cfg(agent=dataclasses.replace(TINY_AGENT, precision=other), **short), run)
    warned = "has no bf16 hardware" in capsys.readouterr().err
    assert warned == (other == "bf16")
    more = {**short, "frames": 8 * 105}
    train(tiny_cfg(agent=dataclasses.replace(TINY_AGENT, precision="auto"), **more), run, resume=True)
    assert json.loads((run / "config.json").read_text())["agent"]["precision"] == other
    assert json.loads((run / "summary.json").read_text())["steps"] == 105
    agent, _ = load_agent(run)
    assert agent.cfg.precision == other


def test_eval_command_on_a_corrupt_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny_cfg(frames=8 * 101, eval_every_frames=10**9), run)
    assert cli_main(["eval", str(run), "--episodes", "1"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["split"] == "unseen" and len(list((run / "evals").glob("*.json"))) == 1
    (ckpt,) = [p for p in (run / "checkpoints").iterdir() if p.name.startswith("ckpt-")]
    (ckpt / "state.pt").write_bytes(b"truncated")
    assert cli_main(["eval", str(run)]) == 2
    assert "no usable checkpoint" in capsys.readouterr().err


def test_overlapped_env_stepping_gives_the_same_run(tmp_path):
    a, b = tmp_path / "off", tmp_path / "on"
    for run, mode in ((a, "off"), (b, "on")):
        train(tiny_cfg(frames=8 * 110, eval_every_frames=10**9, eval_episodes=0, overlap_env=mode), run)
    ra, rb = (latest_payload(r) for r in (a, b))
    for k, v in ra["agent"]["model"].items():
        assert torch.equal(v, rb["agent"]["model"][k]), k
    fa, fb = (load_replay(r) for r in (a, b))
    assert all((getattr(fa, k) == getattr(fb, k)).all() for k in ("frames", "actions", "rewards", "episode"))


def test_driving_run_logs_the_table4_metrics_and_report_reads_them(tmp_path):
    from sarl.config import default_config

    cfg = default_config("driving", "drq", seed=2)
    import dataclasses

    cfg = dataclasses.replace(
        cfg,
        agent=TINY_AGENT,
        frames=4 * 30,
        seed_steps=20,
        eval_every_frames=10**9,
        eval_episodes=1,
        progress=False,
        num_threads=1,
        save_video=False,
    )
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
