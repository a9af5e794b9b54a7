"""``sarl tsne``: the controls (random encoder, masked views, clean renders) and a run measured under
backgrounds it never saw, on a tiny trained run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import tiny_cfg
from helpers.cli import sarl as _sarl
from sarl.train import train

pytestmark = [pytest.mark.slow, pytest.mark.rendering]


def test_masked_views_put_one_grey_on_background_pixels_of_each_frame():
    from sarl.report.tsne import MASK_VALUE, masked_views

    obs = np.arange(2 * 6 * 2 * 2, dtype=np.uint8).reshape(2, 6, 2, 2)  # 2 views, 2 frames of RGB
    masks = np.zeros((1, 2, 2, 2), bool)  # one state, its 2 frames
    masks[0, 0, 0, 1] = True  # frame 0, pixel (0, 1)
    masks[0, 1, 1, 0] = True  # frame 1, pixel (1, 0)
    out = masked_views(obs, np.array([0, 0]), masks)
    expected = obs.copy()
    expected[:, 0:3, 0, 1] = MASK_VALUE
    expected[:, 3:6, 1, 0] = MASK_VALUE
    np.testing.assert_array_equal(out, expected)
    assert obs[0, 0, 0, 1] == 1  # the input is not changed


def test_controls_separate_a_background_invariant_input_from_the_unseen_views(tmp_path: Path):
    """``sarl tsne --controls``: a random encoder and the run's encoder on masked views (every
    pixel where a background can show set to one grey) score invariance near 0, far below the
    same encoders on the unseen views; clean renders get the probe only."""
    from sarl.report.tsne import dilate

    m = np.zeros((1, 4, 4), bool)
    m[0, 0, 0] = True
    np.testing.assert_array_equal(dilate(m)[0], [[1, 1, 0, 0], [1, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])
    run = tmp_path / "runs" / "cartpole-swingup" / "drq" / "seed3"
    train(tiny_cfg(), run)
    out = tmp_path / "c.png"
    proc = _sarl(
        "tsne", str(run), "--episodes", "2", "--videos", "3", "--max-states", "12",
        "--perplexity", "5", "--no-run-files", "--no-progress", "--out", str(out),
        "--controls", "random", "masked", "clean",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.with_suffix(".json").read_text())
    (own,) = doc["runs"]
    rows = {(c["encoder"], c["input"]): c for c in doc["controls"]}
    assert set(rows) == {
        ("drq seed 3", "masked"), ("drq seed 3", "clean"),
        ("random", "unseen"), ("random", "masked"), ("random", "clean"),
    }  # fmt: skip
    for enc, unseen in (
        ("drq seed 3", own["invariance_score"]),
        ("random", rows[("random", "unseen")]["invariance_score"]),
    ):
        masked = rows[(enc, "masked")]["invariance_score"]
        assert masked < 0.01 and unseen > 0.2, (enc, masked, unseen)
        assert np.isnan(rows[(enc, "clean")]["invariance_score"])  # one rendering per state
        assert np.isfinite(rows[(enc, "clean")]["probe_r2"])


def test_tsne_measures_a_clean_run_under_backgrounds_it_never_saw(tmp_path: Path):
    """``sarl tsne --set env.FIELD=VALUE``: a run trained without backgrounds measured over the
    built-in unseen videos, as ``sarl eval --set`` evaluates it; its own invariance.json is not
    written from another environment, and fields the agent's inputs depend on stay the run's."""
    from conftest import tiny_env

    run = tmp_path / "runs" / "cartpole-swingup" / "drq" / "seed3"
    train(tiny_cfg(env=tiny_env(backgrounds="none")), run)
    out = tmp_path / "c.png"
    common = ("tsne", str(run), "--episodes", "2", "--max-states", "12", "--perplexity", "5",
              "--no-progress", "--out", str(out))  # fmt: skip
    plain = _sarl(*common, "--no-run-files")
    assert (
        plain.returncode == 2 and "--set env.backgrounds=builtin" in plain.stderr
    )  # no backgrounds of its own
    proc = _sarl(*common, "--set", "env.backgrounds=builtin")
    assert proc.returncode == 2 and "--no-run-files" in proc.stderr and not out.exists()
    proc = _sarl(*common, "--set", "env.image_size=64", "--no-run-files")
    assert proc.returncode == 2 and "agent's inputs" in proc.stderr and not out.exists()
    proc = _sarl(*common, "--set", "env.backgrounds=builtin", "--no-run-files", "--controls", "masked")
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.with_suffix(".json").read_text())
    (res,) = doc["runs"]
    assert res["env_overrides"] == ["env.backgrounds=builtin"] and res["num_backgrounds"] == 3
    assert res["invariance_score"] > 0.2 and doc["controls"][0]["invariance_score"] < 0.01
    assert not (run / "invariance.json").exists()
    # <out>.md: the same numbers, as a report whose table `sarl page` copies into a page.
    from sarl.report.page import report_tables

    (table,) = report_tables(out.with_suffix(".md").read_text())["Encoders"]
    dims = " ".join(f"{v:.2f}" for v in res["probe_r2_dims"])
    row = f"| drq seed 3 | {run} | unseen | {res['invariance_score']:.3f} | {res['probe_r2']:.3f} | {dims} |"
    assert table[2] == row and len(res["probe_r2_dims"]) == 5  # cart position, cos, sin; 2 velocities
    masked = doc["controls"][0]
    assert table[3].startswith(f"| drq seed 3 | {run} | masked | {masked['invariance_score']:.3f} |")
