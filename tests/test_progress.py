"""The frame bars of ``sarl train`` and ``sarl sweep`` (the sweep's own: tests/sweep/test_sweep.py)."""

from __future__ import annotations

import re

import pytest

from conftest import tiny_cfg
from sarl.progress import MIN_WINDOW_S, RecentRate, TrainBar
from sarl.rundir import RunDir
from sarl.train import train


def test_the_rate_after_the_seed_steps_is_the_training_rate():
    """100 s of seed steps (nothing trained), then training at 8 frames/s: the rate is 8 at
    once, not the 80 frames of the first 10 s over all 110 s (the ETA 11x too long)."""
    r = RecentRate()
    for t in range(101):
        r.add(float(t), 0)
        assert r.rate() is None
    for t in range(101, 111):
        r.add(float(t), 8.0 * (t - 100))
    assert r.rate() == pytest.approx(8.0)
    # later, the window is the last half of the training time: 400 s at 8/s, then 200 s at 2/s
    for t in range(111, 501):
        r.add(float(t), 8.0 * (t - 100))
    for t in range(501, 701):
        r.add(float(t), 3200 + 2.0 * (t - 500))
    # window [400, 700]: 100 s at 8/s and 200 s at 2/s, over 300 s
    assert r.rate() == pytest.approx((800 + 400) / 300)
    assert len(r.points) <= 1000
    # a new start (the count back at 0) drops the window; at first the window is MIN_WINDOW_S
    r.add(800.0, 0)
    for t in range(801, 1001):
        r.add(float(t), 5.0 * (t - 800) if t <= 900 else 500 + 1.0 * (t - 900))
    assert MIN_WINDOW_S == 60.0
    assert r.rate() == pytest.approx(1.0)  # the last 100 s (half of 200) at 1/s


def test_the_train_bar_rates_only_training_frames():
    bar = TrainBar("drq s1", total=8000, done=0, seed_frames=800)
    assert (bar.bar.total, bar.bar.n, bar.bar.initial, bar.free_below) == (8000, 0, 0, 800)
    for _ in range(100):  # the seed steps: done, not into the rate
        bar.advance(8)
        assert bar.bar.initial == bar.bar.n
    assert bar.bar.n == 800
    for _ in range(50):
        bar.advance(8)
    assert (bar.bar.n, bar.bar.initial) == (1200, 800)
    fmt = bar.bar.format_dict
    assert fmt["rate"] == bar.bar.recent.rate() > 0  # the window's rate of the frames past initial
    assert bar.bar.recent.last[1] == 1200 - 800
    assert f"{fmt['rate']:5.2f}frame/s" in bar.bar.format_meter(**{**fmt, "unit_scale": False})
    bar.close()
    resumed = TrainBar("drq s1", total=8000, done=2000, seed_frames=800)  # resumed past its seed steps
    resumed.advance(8)
    assert (resumed.bar.n, resumed.bar.initial) == (2008, 2000)
    resumed.close()
    early = TrainBar("drq s1", total=8000, done=400, seed_frames=800)  # resumed within them
    early.advance(8)
    assert (early.bar.n, early.bar.initial, early.free_below) == (408, 408, 800)
    early.close()
    short = TrainBar("drq s1", total=400, done=0, seed_frames=800)  # a budget under the seed steps
    assert short.free_below == 400
    short.close()


def test_a_run_shows_no_rate_during_its_seed_steps(tmp_path, capsys):
    """The real bar of a 130-step run (100 seed steps, 800 frames): while it is in its seed steps
    it shows no rate (a moving average would show some 100x the training rate); at the end, the
    rate of the 240 training frames."""
    train(tiny_cfg(progress=True, eval_episodes=0), tmp_path / "run")
    assert 0 < RunDir(tmp_path / "run").read_progress() <= 1040  # (progress.json, for a sweep's bar)
    draws = [d for d in re.split(r"[\r\n]", capsys.readouterr().err) if "drq cartpole-swingup s3" in d]
    counts = [(d, re.search(r"\| *([\d.]+k?)/1\.04k \[", d)) for d in draws]
    assert all(m is not None for _, m in counts), draws

    def frames(m: re.Match[str]) -> float:
        n = m.group(1)
        return float(n[:-1]) * 1000 if n.endswith("k") else float(n)

    during_seed = [d for d, m in counts if frames(m) <= 800]
    assert during_seed and all("?frame/s" in d for d in during_seed), during_seed
    assert "1.04k/1.04k" in draws[-1] and re.search(r"[\d.]+frame/s\]", draws[-1]), draws[-1]
