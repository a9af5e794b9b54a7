"""The frame bars of ``sarl train`` and ``sarl sweep`` (the sweep's own: tests/test_sweep.py)."""

from __future__ import annotations

import re

from conftest import tiny_cfg
from sarl.progress import TrainBar
from sarl.train import train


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
    assert fmt["rate"] is None  # no moving average: format_meter takes (n - initial) / elapsed
    rate = (1200 - 800) / fmt["elapsed"]
    assert f"{rate:5.2f}frame/s" in bar.bar.format_meter(**{**fmt, "unit_scale": False})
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
    draws = [d for d in re.split(r"[\r\n]", capsys.readouterr().err) if "drq cartpole-swingup s3" in d]
    counts = [(d, re.search(r"\| *([\d.]+k?)/1\.04k \[", d)) for d in draws]
    assert all(m is not None for _, m in counts), draws

    def frames(m: re.Match[str]) -> float:
        n = m.group(1)
        return float(n[:-1]) * 1000 if n.endswith("k") else float(n)

    during_seed = [d for d, m in counts if frames(m) <= 800]
    assert during_seed and all("?frame/s" in d for d in during_seed), during_seed
    assert "1.04k/1.04k" in draws[-1] and re.search(r"[\d.]+frame/s\]", draws[-1]), draws[-1]
