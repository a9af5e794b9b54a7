"""The known-answer controls (sarl.analysis.controls): masked views, and on a tiny trained run a
random encoder, masked views and clean renders measured by :func:`sarl.analysis.analyse_runs`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import tiny_cfg
from sarl.analysis import AnalysisOptions, RunAnalysis, analyse_runs
from sarl.analysis.collect import dilate
from sarl.analysis.controls import MASK_VALUE, ControlAnalysis, masked_views


def test_masked_views_put_one_grey_on_background_pixels_of_each_frame():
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


def test_dilate_grows_a_mask_into_its_eight_neighbours():
    m = np.zeros((1, 4, 4), bool)
    m[0, 0, 0] = True
    np.testing.assert_array_equal(dilate(m)[0], [[1, 1, 0, 0], [1, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])


@pytest.mark.slow
@pytest.mark.rendering
def test_controls_separate_a_background_invariant_input_from_the_unseen_views(tmp_path: Path):
    """A random encoder and the run's encoder on masked views (every pixel where a background
    can show set to one grey) score invariance near 0, far below the same encoders on the
    unseen views; clean renders get the probe only."""
    from sarl.train import train

    run = tmp_path / "runs" / "cartpole-swingup" / "drq" / "seed3"
    train(tiny_cfg(), run)
    options = AnalysisOptions(
        episodes=2,
        videos=3,
        max_states=12,
        perplexity=5,
        progress=False,
        controls=("random", "masked", "clean"),
    )
    analysis = analyse_runs([run], options)
    (own,) = analysis.runs
    assert (own.num_states, own.num_backgrounds, own.episodes, own.states_from) == (12, 3, 2, str(run))
    assert analysis.panels == [0] and own.embedding is not None and own.embedding.points.shape == (36, 2)
    assert RunAnalysis.from_dict(json.loads(json.dumps(own.to_dict()))) == own  # the record reads back
    rows = {(c.encoder, c.input): c.scores for c in analysis.controls}
    assert set(rows) == {
        ("drq seed 3", "masked"), ("drq seed 3", "clean"),
        ("random", "unseen"), ("random", "masked"), ("random", "clean"),
    }  # fmt: skip
    for enc, unseen in (
        ("drq seed 3", own.scores.invariance_score),
        ("random", rows[("random", "unseen")].invariance_score),
    ):
        masked = rows[(enc, "masked")].invariance_score
        assert masked < 0.01 and unseen > 0.2, (enc, masked, unseen)
        assert np.isnan(rows[(enc, "clean")].invariance_score)  # one rendering per state
        assert np.isfinite(rows[(enc, "clean")].probe_r2)
    row = analysis.controls[0]
    assert ControlAnalysis.from_dict(row.to_dict()).to_dict().keys() == row.to_dict().keys()
    assert list(row.to_dict())[:4] == ["encoder", "run_dir", "input", "invariance_score"]
