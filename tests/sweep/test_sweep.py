"""``sarl sweep`` on a real process pool with a real (small) training function.

:func:`fake_train` honours :func:`sarl.train.train`'s contract (FileExistsError on an existing
run without resume; config.json, status.json, eval.csv and a checkpoint written as
docs/run_directory.md says) in milliseconds, so the pool, skip, resume and retry logic run for
real. The ``slow`` tests at the end preempt sweeps of the real ``sarl.train.train`` at a tiny
budget; tests/test_experiments.py runs one to the end through ``experiments/sar_vs_drq.sh``.
"""

from __future__ import annotations

import argparse
import csv
import fcntl
import os
from pathlib import Path

import pytest

from conftest import tiny_sets
from helpers.sweep import calls, fake_train, inject_failures
from sarl import sweep
from sarl.checkpoint import CheckpointStore
from sarl.commands import sweep as sweep_cli


def test_plan_runs_and_seed_parsing(tmp_path: Path):
    specs = sweep.plan_runs(
        ["sar", "drq"],
        ["cartpole-swingup"],
        [1, 2],
        tmp_path,
        frames=4000,
        sets=["agent.batch_size=64"],
        threads_per_run=3,
    )
    assert [s.label for s in specs] == [  # seed-major: every method's seed 1 first
        "cartpole-swingup/sar/seed1",
        "cartpole-swingup/drq/seed1",
        "cartpole-swingup/sar/seed2",
        "cartpole-swingup/drq/seed2",
    ]
    specs2 = sweep.plan_runs(["sar", "drq"], ["cheetah-run", "walker-walk"], [3, 1], tmp_path)
    tasks = [s.label for s in specs2]
    assert tasks == [
        "cheetah-run/sar/seed3",
        "cheetah-run/drq/seed3",
        "walker-walk/sar/seed3",
        "walker-walk/drq/seed3",
        "cheetah-run/sar/seed1",
        "cheetah-run/drq/seed1",
        "walker-walk/sar/seed1",
        "walker-walk/drq/seed1",
    ]
    s = specs[3]
    assert Path(s.run_dir) == (tmp_path / "cartpole-swingup" / "drq" / "seed2").absolute()
    assert (s.cfg.method, s.cfg.env.task, s.cfg.seed, s.cfg.frames) == ("drq", "cartpole-swingup", 2, 4000)
    assert s.cfg.agent.batch_size == 64 and s.cfg.progress is False and s.cfg.num_threads == 3
    # an explicit --set wins over the sweep's defaults
    s = sweep.plan_runs(
        ["sar"], ["cheetah-run"], [1], tmp_path, sets=["progress=true", "num_threads=1"], threads_per_run=8
    )[0]
    assert s.cfg.progress is True and s.cfg.num_threads == 1 and s.cfg.frames == 500_000
    # METHOD:key=value applies to that method only
    s1, s2 = sweep.plan_runs(
        ["sar", "drq"], ["cheetah-run"], [1], tmp_path, sets=["sar:method_options.num_theta=16"]
    )
    assert s1.cfg.method_options == {"num_theta": 16} and s2.cfg.method_options == {}
    with pytest.raises(ValueError, match="unknown field"):
        sweep.plan_runs(["sar"], ["cheetah-run"], [1], tmp_path, sets=["agent.nope=1"])
    with pytest.raises(ValueError, match="duplicate seeds"):
        sweep.plan_runs(["sar"], ["cheetah-run"], [1, 1], tmp_path)
    assert sweep_cli.parse_seeds(["1-3", "5", "7,8"]) == [1, 2, 3, 5, 7, 8]
    with pytest.raises(ValueError, match="bad seed"):
        sweep_cli.parse_seeds(["3-1"])


def test_a_grid_gives_a_run_per_point_labelled_and_validated_before_any_starts(tmp_path: Path):
    grid = ["agent.lr=1e-3,5e-4", "sar:method_options.num_theta=64,128"]
    specs = sweep.plan_runs(["sar", "drq"], ["cartpole-swingup"], [1, 2], tmp_path, grid=grid)
    assert [s.label for s in specs[:6]] == [
        "cartpole-swingup/sar/agent.lr=1e-3+method_options.num_theta=64/seed1",
        "cartpole-swingup/sar/agent.lr=1e-3+method_options.num_theta=128/seed1",
        "cartpole-swingup/sar/agent.lr=5e-4+method_options.num_theta=64/seed1",
        "cartpole-swingup/sar/agent.lr=5e-4+method_options.num_theta=128/seed1",
        "cartpole-swingup/drq/agent.lr=1e-3/seed1",
        "cartpole-swingup/drq/agent.lr=5e-4/seed1",
    ]
    assert len(specs) == 12 and [s.seed for s in specs[6:]] == [2] * 6
    s = specs[1]
    assert (s.cfg.agent.lr, s.cfg.method_options, s.cfg.label) == (
        1e-3,
        {"num_theta": 128},
        "sar agent.lr=1e-3 method_options.num_theta=128",
    )
    assert (
        Path(s.run_dir)
        == (
            tmp_path / "cartpole-swingup" / "sar" / "agent.lr=1e-3+method_options.num_theta=128" / "seed1"
        ).absolute()
    )
    (d,) = sweep.plan_runs(
        ["drq"], ["cartpole-swingup"], [1], tmp_path, sets=["label=x"], grid=["seed_steps=7"]
    )
    assert (d.cfg.seed_steps, d.cfg.label) == (7, "x seed_steps=7")
    for bad, why in [
        (["agent.lr=1e-3,-1"], "out of range"),
        (["agent.lrr=1e-3"], "did you mean 'lr'"),
        (["agent.lr"], "not of the form KEY=V1,V2"),
        (["agent.lr=1e-3,,2e-3"], "non-empty values"),
        (["agent.lr=1e-3,1e-3"], "repeated"),
        (["agent.lr=1e-3", "sar:agent.lr=2e-3"], "agent.lr twice"),
    ]:
        with pytest.raises(ValueError, match=why):
            sweep.plan_runs(["sar", "drq"], ["cartpole-swingup"], [1], tmp_path, grid=bad)
    with pytest.raises(ValueError, match="in --grid and in --set"):
        sweep.plan_runs(
            ["sar"], ["cartpole-swingup"], [1], tmp_path, sets=["agent.lr=1"], grid=["agent.lr=2,3"]
        )
    # a value out of range for one method's runs only fails the whole plan, nothing written
    with pytest.raises(ValueError, match="num_theta"):
        sweep.run_sweep(
            ["sar", "drq"], ["cartpole-swingup"], [1], runs_dir=tmp_path / "r", train_fn=fake_train,
            grid=["sar:method_options.num_theta=8,0"], progress=False,
        )  # fmt: skip
    assert not (tmp_path / "r").exists()


def test_a_grid_sweep_runs_each_point_and_the_report_shows_them_by_label(tmp_path: Path):
    runs = tmp_path / "runs"
    out = sweep.run_sweep(
        ["drq"], ["cartpole-swingup"], [1, 2], runs_dir=runs, frames=2000, workers=2, train_fn=fake_train,
        progress=False, grid=["agent.lr=1e-3,5e-4"],
    )  # fmt: skip
    assert [(o.spec.label, o.state) for o in out] == [
        ("cartpole-swingup/drq/agent.lr=1e-3/seed1", "finished"),
        ("cartpole-swingup/drq/agent.lr=5e-4/seed1", "finished"),
        ("cartpole-swingup/drq/agent.lr=1e-3/seed2", "finished"),
        ("cartpole-swingup/drq/agent.lr=5e-4/seed2", "finished"),
    ]
    from sarl.report import tables

    loaded, warnings = tables.load_runs(runs)
    assert not warnings
    assert sorted((r.method, r.seed, r.config["agent"]["lr"]) for r in loaded) == [
        ("drq agent.lr=1e-3", 1, 1e-3), ("drq agent.lr=1e-3", 2, 1e-3),
        ("drq agent.lr=5e-4", 1, 5e-4), ("drq agent.lr=5e-4", 2, 5e-4),
    ]  # fmt: skip
    again = sweep.run_sweep(
        ["drq"], ["cartpole-swingup"], [1, 2], runs_dir=runs, frames=2000, workers=2, train_fn=fake_train,
        progress=False, grid=["agent.lr=1e-3,5e-4"],
    )  # fmt: skip
    assert {o.action for o in again} == {"skip"}


def test_local_pool_runs_then_skips_then_resumes(tmp_path: Path, capsys):
    runs = tmp_path / "runs"
    kw = dict(runs_dir=runs, frames=3000, workers=2, train_fn=fake_train, progress=False)
    out = sweep.run_sweep(["sar", "drq"], ["cartpole-swingup"], [1, 2], **{**kw, "progress": True})
    err = capsys.readouterr().err  # the bar counts frames: 4 runs of 3,000
    assert "sweep (4 runs)" in err and "12.0k/12.0k" in err and "finished=4" in err, err
    assert [(o.spec.label, o.action, o.state, o.frame, o.attempts) for o in out] == [
        ("cartpole-swingup/sar/seed1", "new", "finished", 3000, 1),
        ("cartpole-swingup/drq/seed1", "new", "finished", 3000, 1),
        ("cartpole-swingup/sar/seed2", "new", "finished", 3000, 1),
        ("cartpole-swingup/drq/seed2", "new", "finished", 3000, 1),
    ]
    pids = {
        line.split("pid=")[1]
        for line in (runs / "cartpole-swingup" / "sar" / "calls.log").read_text().split()
        if line.startswith("pid=")
    }
    assert str(os.getpid()) not in pids  # trained in worker processes
    assert calls(runs, "cartpole-swingup", "sar") and all(
        "resume=False" in c for c in calls(runs, "cartpole-swingup", "sar")
    )
    # the run directories are real: the report reads them
    from sarl.report import tables

    loaded, warnings = tables.load_runs(runs)
    assert len(loaded) == 4 and not warnings
    r = next(r for r in loaded if r.method == "sar" and r.seed == 2)
    assert r.evals["unseen"].final == pytest.approx(23.0)  # 10 * 2 + 3000 / 1000

    # second pass: everything finished -> skipped, no training call
    out = sweep.run_sweep(["sar", "drq"], ["cartpole-swingup"], [1, 2], **kw)
    assert {(o.action, o.state) for o in out} == {("skip", "skipped")}
    # an experiment script that now asks precision "auto" still finds its fp32 runs done
    out = sweep.run_sweep(["sar", "drq"], ["cartpole-swingup"], [1, 2], **kw, sets=["agent.precision=auto"])
    assert {(o.action, o.state) for o in out} == {("skip", "skipped")}
    assert len(calls(runs, "cartpole-swingup", "sar")) == 2

    # interrupt one run: killed at frame 2500 after a checkpoint at 2000 -> resumed from 2000
    from sarl.rundir import RunDir

    d = runs / "cartpole-swingup" / "drq" / "seed1"
    RunDir(d).write_status("running", 2500, 312, 3000)
    newest = CheckpointStore(d / "checkpoints").checkpoints()[0]
    (newest / "state.pt").write_bytes(b"damaged")  # the 3000 checkpoint is unusable: falls back to 2000
    # a finished run asked for more frames is extended
    out = sweep.run_sweep(["drq"], ["cartpole-swingup"], [1, 2], **{**kw, "frames": 4000})
    assert [(o.action, o.state, o.frame) for o in out] == [
        ("resume", "finished", 4000),
        ("extend", "finished", 4000),
    ]
    assert sorted(calls(runs, "cartpole-swingup", "drq")[2:]) == [
        "seed=1 resume=True start=2000",
        "seed=2 resume=True start=3000",
    ]
    frames = [
        int(row["frame"]) for row in csv.DictReader(open(d / "eval.csv")) if row["background"] == "unseen"
    ]
    assert frames == [1000, 2000, 3000, 4000]


def test_retries_resume_and_failures_are_reported(tmp_path: Path, capsys):
    runs = tmp_path / "runs"
    kw = dict(runs_dir=runs, frames=3000, workers=1, train_fn=fake_train, progress=False)
    inject_failures(runs, "cheetah-run", "sar", 1)
    out = sweep.run_sweep(["sar"], ["cheetah-run"], [1], max_failures=1, **kw)
    assert [(o.action, o.state, o.attempts) for o in out] == [("new", "finished", 2)]
    assert calls(runs, "cheetah-run", "sar") == [
        "seed=1 resume=False start=0",
        "seed=1 resume=True start=1000",
    ]

    out = sweep.run_sweep(["sar"], ["cheetah-run"], [2], **kw)
    assert [(o.state, o.frame, o.message) for o in out] == [("failed", 1000, "RuntimeError: boom")]
    table = sweep.format_outcomes(out)
    assert "failed" in table and "1 runs: 1 failed" in table
    # a failure that leaves a directory the sweep cannot resume is not retried
    (runs / "cheetah-run" / "sar" / ".die-early").write_text("")
    out = sweep.run_sweep(["sar"], ["cheetah-run"], [3], max_failures=2, **kw)
    assert [(o.state, o.attempts) for o in out] == [("failed", 1)]
    assert out[0].message.startswith("OSError: died early; not retried: blocked")
    (runs / "cheetah-run" / "sar" / ".die-early").unlink()
    # the next sweep resumes the failed run from its checkpoint
    out = sweep.run_sweep(["sar"], ["cheetah-run"], [2], **kw)
    assert [(o.action, o.state, o.frame) for o in out] == [("resume", "finished", 3000)]


def test_conflict_blocked_and_busy_runs_are_left_alone(tmp_path: Path):
    runs = tmp_path / "runs"
    kw = dict(runs_dir=runs, frames=2000, workers=1, train_fn=fake_train, progress=False)
    sweep.run_sweep(["sar"], ["cheetah-run"], [1], sets=["agent.batch_size=128"], **kw)
    out = sweep.run_sweep(["sar"], ["cheetah-run"], [1], **kw)  # batch size differs from the stored run
    assert out[0].state == "conflict" and "agent.batch_size: 128 -> 256" in out[0].message
    (runs / "cheetah-run" / "sar" / "seed2").mkdir(parents=True)
    (runs / "cheetah-run" / "sar" / "seed2" / "notes.txt").write_text("mine")
    spec = sweep.plan_runs(["sar"], ["cheetah-run"], [2, 3], runs, frames=2000)
    assert sweep.execute_run(fake_train, spec[0]).state == "blocked"
    # another process trains seed 3 right now: it holds the lock file beside the run directory
    spec[1].lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(spec[1].lock_path, "w") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        assert sweep.execute_run(fake_train, spec[1]).state == "busy"
    assert not Path(spec[1].run_dir).exists()
    assert sweep.execute_run(fake_train, spec[1]).state == "finished"


def test_runs_with_a_finished_record_are_not_trained_again(tmp_path: Path, capsys):
    """``recorded``: an experiment committed run by run as records goes on in a new runs
    directory (a new machine): a run with a finished record of the same config is not trained;
    a record of another config, or one not finished, is a conflict (a record cannot be resumed)."""
    from sarl.rundir import RunDir, export_records

    old, new, rec = tmp_path / "old", tmp_path / "new", tmp_path / "results"
    kw = dict(frames=2000, workers=1, train_fn=fake_train, progress=False)
    sweep.run_sweep(["sar", "drq"], ["cheetah-run"], [1], runs_dir=old, **kw)
    for m in ("sar", "drq"):
        export_records(old / "cheetah-run" / m / "seed1", rec / "cheetah-run" / m / "seed1", old)
    RunDir(rec / "cheetah-run" / "drq" / "seed1").write_status("running", 1000, 125, 2000)
    out = sweep.run_sweep(["sar", "drq"], ["cheetah-run"], [1, 2], runs_dir=new, recorded=rec, **kw)
    assert [(o.spec.label, o.action, o.state, o.frame) for o in out] == [
        ("cheetah-run/sar/seed1", "recorded", "skipped", 2000),
        ("cheetah-run/drq/seed1", "conflict", "conflict", -1),
        ("cheetah-run/sar/seed2", "new", "finished", 2000),
        ("cheetah-run/drq/seed2", "new", "finished", 2000),
    ]
    assert "finished record in" in out[0].message and str(rec) in out[0].message
    assert "did not finish 2000 frames (running at frame 1000)" in out[1].message
    assert "cannot be resumed" in out[1].message
    assert not (new / "cheetah-run" / "sar" / "seed1").exists()  # nothing trained for it
    assert [c.split()[0] for c in calls(new, "cheetah-run", "sar")] == ["seed=2"]
    # another config than the record's: a conflict naming the difference
    out = sweep.run_sweep(
        ["sar"], ["cheetah-run"], [1], runs_dir=new, recorded=rec, sets=["agent.batch_size=128"], **kw
    )
    assert out[0].state == "conflict" and "agent.batch_size: 256 -> 128" in out[0].message
    assert "has another config" in out[0].message
    # a run directory here wins over the record: it is resumed, skipped... as without --recorded
    out = sweep.run_sweep(["sar"], ["cheetah-run"], [2], runs_dir=new, recorded=rec, **kw)
    assert (out[0].action, out[0].state) == ("skip", "skipped")
    # the CLI: --recorded, and the dry run tells the same
    args = _parse(
        *("--methods", "sar", "--tasks", "cheetah-run", "--seeds", "1", "3", "--frames", "2000"),
        *("--runs-dir", str(new), "--recorded", str(rec), "--dry-run"),
    )
    capsys.readouterr()
    assert sweep_cli.run(args) == 0
    rows = [line.split()[:6] for line in capsys.readouterr().out.splitlines()[1:3]]
    assert rows == [
        ["cheetah-run", "sar", "1", "recorded", "skipped", "2000"],
        ["cheetah-run", "sar", "3", "new", "planned", "-"],
    ]


def _parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    sweep_cli.add_arguments(p)
    return p.parse_args(list(argv))


def test_the_sweep_bar_counts_the_frames_its_runs_reached(tmp_path: Path):
    from sarl.rundir import RunDir

    specs = sweep.plan_runs(
        ["sar", "drq"], ["cartpole-swingup"], [1, 2], tmp_path, frames=3003, sets=["seed_steps=50"]
    )
    assert [sweep.run_frames(s.cfg) for s in specs] == [3000] * 4  # whole agent steps (repeat 8)
    RunDir(specs[2].run_dir).write_status("interrupted", 1200, 150, 3000)  # resumed: done already
    bar = sweep.SweepProgress(specs, enabled=True)
    assert bar.seed_frames == [50 * 8] * 4  # seed steps x action repeat
    assert (bar.bar.total, bar.bar.n, bar.bar.initial) == (12000, 1200, 1200)
    RunDir(specs[0].run_dir).write_status("running", 800, 100, 3000)
    bar.poll({"finished": 0})
    assert bar.bar.n == 1200  # polled again too soon: the files are not read
    RunDir(specs[2].run_dir).write_status("running", 200, 25, 3000)  # back to its checkpoint
    bar.poll(force=True)
    # run 3 keeps the 1200 frames it had reached; run 1's first 400 frames are its seed steps:
    # done, but not into the rate (tqdm's average rate is (n - initial) / elapsed)
    assert (bar.bar.n, bar.bar.initial) == (800 + 1200, 400 + 1200)
    RunDir(specs[3].run_dir).write_status("finished", 3000, 375, 3000)
    (Path(specs[1].run_dir)).mkdir(parents=True)
    (Path(specs[1].run_dir) / "status.json").write_text("{torn")  # unreadable: adds nothing
    bar.poll({"finished": 1}, force=True)
    assert bar.bar.n == 800 + 1200 + 3000 and bar.bar.postfix == "finished=1"
    assert bar.bar.initial == 400 + 1200 + 400
    # between checkpoints the run's train.csv runs ahead of its status: the later one counts,
    # from its last complete row (a torn row being written is not read); run 3 passes 1200 again
    csv = Path(specs[0].run_dir) / "train.csv"
    csv.write_text("frame,step,episode\n1000,125,0\n2000,250,1\n2")
    RunDir(specs[2].run_dir).write_status("running", 1600, 200, 3000)
    bar.poll(force=True)
    assert (bar.bar.n, bar.bar.initial) == (2000 + 1600 + 3000, 2000)
    fmt = bar.bar.format_dict
    assert fmt["rate"] == bar.bar.recent.rate() > 0  # the recent window's (sarl.progress)
    assert bar.bar.recent.last[1] == 6600 - 2000
    # a running run's progress.json (every few seconds) runs ahead of its train.csv and status
    RunDir(specs[0].run_dir).write_progress(2400)
    bar.poll(force=True)
    assert (bar.bar.n, bar.bar.initial) == (2400 + 1600 + 3000, 2000)
    bar.close()
    off = sweep.SweepProgress(specs, enabled=False)
    off.poll(force=True)
    assert off.bar.n == 0  # disabled: no file is read


def test_cli_dry_run_and_errors(tmp_path: Path, capsys):
    args = _parse(
        "--methods",
        "sar,drq",
        "--tasks",
        "cartpole-swingup",
        "--seeds",
        "1-2",
        "--frames",
        "1000",
        "--set",
        "seed_steps=20",
        "--runs-dir",
        str(tmp_path),
        "--dry-run",
    )
    assert sweep_cli.run(args) == 0
    text = capsys.readouterr().out
    assert text.count("new") == 4 and "4 runs: 4 planned" in text
    rows = [line.split() for line in text.splitlines()[1:5]]  # no run has a frame yet: "-"
    assert [r[3:6] for r in rows] == [["new", "planned", "-"]] * 4, text
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # a dry run writes nothing
    # a run another sweep trains now (it holds the run's lock): busy, at its train.csv's frame
    spec = sweep.plan_runs(["drq"], ["cartpole-swingup"], [2], tmp_path, frames=1000)[0]
    Path(spec.run_dir).mkdir(parents=True)
    (Path(spec.run_dir) / "train.csv").write_text("frame,step,episode\n504,63,0\n")
    with sweep._run_lock(spec.lock_path) as got:
        assert got
        assert sweep_cli.run(args) == 0
    text = capsys.readouterr().out
    busy = [line for line in text.splitlines() if " busy " in line]
    assert len(busy) == 1 and busy[0].split()[:6] == ["cartpole-swingup", "drq", "2", "busy", "busy", "504"]
    assert busy[0].endswith("another process trains it now (it holds .seed2.lock)")
    assert "4 runs: 1 busy, 3 planned" in text
    # with the wall time logged: its rate over its last episodes after the seed steps (20; the
    # row at step 5 is left out) and the time that takes to the budget,
    # (504 - 200) frames / (48 - 10) s = 8.0 frames/s, (1000 - 504) / 8.0 = 62 s
    (Path(spec.run_dir) / "train.csv").write_text(
        "frame,step,wall_time\n40,5,1\n200,25,10\n400,50,30\n504,63,48\n"
    )
    with sweep._run_lock(spec.lock_path) as got:
        assert sweep_cli.run(args) == 0
    (busy,) = [line for line in capsys.readouterr().out.splitlines() if " busy " in line]
    assert busy.split()[5] == "504"
    assert busy.endswith("another process trains it (.seed2.lock): 8.0 frames/s, 62 s to go"), busy
    from sarl.sweep.execute import _duration

    assert [_duration(t) for t in (62, 89.4, 90, 5399, 5400, 19440)] == [
        "62 s", "89 s", "2 min", "90 min", "1.5 h", "5.4 h"
    ]  # fmt: skip
    assert sweep_cli.run(args) == 0  # the lock released: the sweep would start it (no config.json yet)
    assert "4 runs: 4 planned" in capsys.readouterr().out
    with pytest.raises(ValueError, match="--ray-address needs --engine ray"):
        sweep_cli.run(
            _parse("--methods", "sar", "--tasks", "cartpole-swingup", "--seeds", "1", "--ray-address", "x:1")
        )
    with pytest.raises(ValueError, match="workers"):
        sweep.run_sweep(["sar"], ["cartpole-swingup"], [1], runs_dir=tmp_path, workers=0, train_fn=fake_train)


def test_a_misspelled_task_stops_the_sweep_before_any_run(tmp_path: Path):
    """Every task is checked before the first run starts: a typo among valid tasks starts
    nothing (dry run or not) and leaves no file behind, and the error names the closest task."""
    import subprocess
    import sys

    runs = tmp_path / "runs"
    with pytest.raises(
        ValueError, match=r"unknown task 'cartpole-swingupp'; did you mean 'cartpole-swingup'"
    ):
        sweep.plan_runs(["sar"], ["cheetah-run", "cartpole-swingupp"], [1], runs)
    for extra in ((), ("--dry-run",)):
        proc = subprocess.run(
            [sys.executable, "-m", "sarl.cli", "sweep", "--methods", "drq", "--tasks", "cheetah-run",
             "cartpole-swingupp", "--seeds", "1", "--runs-dir", str(runs), *extra],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        assert "did you mean 'cartpole-swingup'" in proc.stderr and "Traceback" not in proc.stderr
        assert not runs.exists()


def test_no_lock_file_outlives_its_run(tmp_path: Path):
    runs = tmp_path / "runs"
    kw = dict(runs_dir=runs, frames=3000, workers=1, train_fn=fake_train, progress=False)
    inject_failures(runs, "cheetah-run", "sar", 1)
    out = sweep.run_sweep(["sar"], ["cheetah-run"], [1], **kw)  # fails, not retried
    assert out[0].state == "failed"
    out = sweep.run_sweep(["drq"], ["cheetah-run"], [1], **kw)  # finishes
    assert out[0].state == "finished"
    assert not list(runs.rglob("*.lock"))
    # A held lock is seen as held, and taken once released.
    spec = sweep.plan_runs(["sar"], ["cheetah-run"], [3], runs)[0]
    with sweep._run_lock(spec.lock_path) as got:
        assert got and spec.lock_path.exists() and sweep._lock_held(spec.lock_path)
    assert not spec.lock_path.exists() and not sweep._lock_held(spec.lock_path)


def _tiny_sweep(runs: Path, workers: int) -> list[str]:
    """``sarl sweep`` of DrQ seeds 1 and 2 for 300 agent steps each, at test size."""
    import sys

    return [
        *(sys.executable, "-m", "sarl.cli", "sweep", "--methods", "drq", "--tasks", "cartpole-swingup"),
        *("--seeds", "1", "2", "--frames", str(8 * 300), "--workers", str(workers)),
        *("--runs-dir", str(runs), "--no-progress"),
        *tiny_sets(
            seed_steps=100, eval_episodes=1, eval_every_frames=100_000, save_video=False, num_threads=1
        ),
    ]


@pytest.mark.slow
@pytest.mark.rendering
def test_a_preempted_sweep_starts_no_queued_run(tmp_path: Path):
    """One worker, two runs: the pool hands the worker seed 2 before seed 1 ends, so cancelling
    its future cannot stop it; SIGTERM to the whole process group (how a cluster preempts) must
    still leave seed 2 unstarted, with no directory, and the sweep exit 75."""
    import signal
    import subprocess
    import time

    runs = tmp_path / "runs"
    proc = subprocess.Popen(
        _tiny_sweep(runs, workers=1),
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    first, second = (runs / "cartpole-swingup" / "drq" / f"seed{s}" for s in (1, 2))
    deadline = time.time() + 300
    while not (first / "train.csv").exists():
        assert proc.poll() is None and time.time() < deadline, proc.communicate()
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGTERM)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 75, (out, err)
    assert "not started: preempted" in out and "2 interrupted" in out, out
    from sarl.rundir import RunDir

    assert RunDir(first).read_status().state == "interrupted"
    assert not second.exists()


@pytest.mark.heavy
@pytest.mark.slow
@pytest.mark.rendering
def test_a_preempted_sweep_checkpoints_its_runs_and_the_next_sweep_resumes_them(tmp_path: Path):
    """SIGTERM to ``sarl sweep`` (a cluster's preemption) reaches every running run: each writes a
    checkpoint and stops (``interrupted``); the sweep exits 75; the same command resumes them."""
    import signal
    import subprocess
    import time

    from conftest import load_replay

    runs = tmp_path / "runs"
    cmd = _tiny_sweep(runs, workers=2)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    dirs = [runs / "cartpole-swingup" / "drq" / f"seed{s}" for s in (1, 2)]
    deadline = time.time() + 300
    while not all((d / "train.csv").exists() for d in dirs):  # both runs past their first episode
        assert proc.poll() is None and time.time() < deadline, proc.communicate()
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 75, (out, err)
    assert "2 interrupted" in out and "run the same command again" in err
    from sarl.rundir import RunDir

    for d in dirs:
        status = RunDir(d).read_status()
        assert status.state == "interrupted" and 125 <= status.step < 300
        assert CheckpointStore(d / "checkpoints").newest_step() == status.step
    again = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout + again.stderr
    assert again.stdout.count("resume") == 2 and "2 finished" in again.stdout
    for d in dirs:
        assert RunDir(d).read_status().state == "finished"
        assert load_replay(d).num_transitions_added == 300


@pytest.mark.slow
@pytest.mark.rendering
def test_the_sweep_bar_shows_a_running_runs_frames(tmp_path: Path):
    """``sarl sweep`` as a user runs it: a 4,800-frame run (490 updates after its seed steps: long
    enough for a few of the bar's polls, PROGRESS_POLL_S, on a quiet or a busy machine; no
    checkpoint before the last frame) shows frames on the sweep's bar while it trains, from its
    progress.json."""
    import re
    import subprocess
    import sys

    cmd = [
        sys.executable, "-m", "sarl.cli", "sweep", "--methods", "drq", "--tasks", "cartpole-swingup",
        "--seeds", "1", "--frames", "4800", "--runs-dir", str(tmp_path / "runs"), "--workers", "1",
        *tiny_sets(eval_episodes=0, seed_steps=110, num_threads=1),
    ]  # fmt: skip
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=600, env=dict(os.environ, OMP_NUM_THREADS="1")
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    # (tqdm's scaled counts: 0.00/4.80k ... 1.27k/4.80k ... 4.80k/4.80k)
    shown = [float(m) * (1000 if k else 1) for m, k in re.findall(r"\| *([\d.]+)(k?)/4\.80k \[", proc.stderr)]
    assert shown[0] == 0 and shown[-1] == 4800, proc.stderr[-2000:]
    assert any(0 < n < 4800 for n in shown), proc.stderr[-2000:]
