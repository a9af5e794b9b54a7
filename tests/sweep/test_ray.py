"""``sarl sweep --engine ray`` on a REAL local Ray instance (no mock), with the test train function.

One sweep, so Ray starts once (~3 s on an idle 2-core machine, ~11 s under load).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from sarl import sweep

pytestmark = pytest.mark.ray


@pytest.mark.heavy
def test_ray_engine_runs_retries_and_skips(tmp_path: Path, monkeypatch, capsys):
    pytest.importorskip("ray")
    from helpers.sweep import calls, fake_train, inject_failures

    # Ray workers import the train function by module name: let them find tests/ (the local Ray
    # instance started by run_sweep inherits this environment).
    tests_dir = str(Path(__file__).resolve().parents[1])
    monkeypatch.setenv(
        "PYTHONPATH", os.pathsep.join(p for p in (tests_dir, os.environ.get("PYTHONPATH")) if p)
    )
    runs = tmp_path / "runs"
    # drq runs fail once after their first checkpoint (inject_failures; the count is kept per seed in
    # .fails-seed<N>). Seed 1 is finished before the sweep (skipped, no trial started); seed 2
    # fails once, Tune retries it and the retry resumes; seed 3's count starts at -1 so it fails
    # twice: with max_failures=1 it ends failed and the sweep reports it instead of raising.
    sets: list[str] = []
    inject_failures(runs, "cartpole-swingup", "drq", 1)
    drq = runs / "cartpole-swingup" / "drq"
    (drq / ".fails-seed1").write_text("1")
    (drq / ".fails-seed3").write_text("-1")
    done = sweep.plan_runs(["drq"], ["cartpole-swingup"], [1], runs, frames=2000, sets=sets)[0]
    fake_train(done.cfg, Path(done.run_dir))
    out = sweep.run_sweep(
        ["drq"],
        ["cartpole-swingup"],
        [1, 2, 3],
        runs_dir=runs,
        frames=2000,
        sets=sets,
        workers=2,
        engine="ray",
        cpus_per_trial=1,
        max_failures=1,
        train_fn=fake_train,
        progress=True,
    )
    err = capsys.readouterr().err  # the bar: seeds 2 and 3 (seed 1 was settled), 2,000 frames each
    assert "sweep (2 runs)" in err and "4.00k/4.00k" in err and "ok=1, error=1" in err, err
    table = sweep.format_outcomes(out)
    assert [(o.spec.label, o.action, o.state, o.frame, o.attempts) for o in out] == [
        ("cartpole-swingup/drq/seed1", "skip", "skipped", 2000, 0),
        ("cartpole-swingup/drq/seed2", "new", "finished", 2000, 2),
        ("cartpole-swingup/drq/seed3", "new", "failed", 2000, 2),  # the retry failed after one more eval
    ], table
    assert out[2].message == "RuntimeError: boom"
    assert sorted(calls(runs, "cartpole-swingup", "drq")) == [
        "seed=1 resume=False start=0",  # the pre-finished run, trained in this process
        "seed=2 resume=False start=0",
        "seed=2 resume=True start=1000",
        "seed=3 resume=False start=0",
        "seed=3 resume=True start=1000",
    ]
    assert (runs / ".ray_tune").is_dir()  # Tune's own records, hidden from `sarl report`
