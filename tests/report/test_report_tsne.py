"""``sarl tsne``'s figure and its markdown numbers, drawn from given points and records
(sarl.report.tsne)."""

from __future__ import annotations

import numpy as np

from sarl.report.page import report_tables
from sarl.report.tsne import Panel, link_segments, numbers_markdown, tsne_png


def test_link_segments_join_each_states_first_rendering_to_its_others():
    pts = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [5.0, 5.0], [6.0, 6.0]])
    ids = np.array([0, 0, 0, 1, 1])
    segs = link_segments(pts, ids)
    assert segs.shape == (3, 2, 2)  # (3 - 1) + (2 - 1)
    np.testing.assert_array_equal(segs[1], [[0.0, 0.0], [2.0, 2.0]])
    np.testing.assert_array_equal(segs[2], [[5.0, 5.0], [6.0, 6.0]])
    assert link_segments(pts[:1], ids[:1]).shape == (0, 2, 2)


def test_the_figure_draws_one_panel_per_run():
    import io

    from PIL import Image

    rng = np.random.default_rng(0)
    sid = np.repeat(np.arange(12), 2)
    pts, rewards = rng.normal(size=(24, 2)), np.linspace(0, 1, 12)[sid]
    two = tsne_png([Panel("a", pts, rewards, sid), Panel("b", pts[::-1], rewards, sid)], "t")
    one = tsne_png([Panel("a", pts, rewards, sid)])
    assert two[:8] == one[:8] == b"\x89PNG\r\n\x1a\n"
    assert Image.open(io.BytesIO(one)).width < Image.open(io.BytesIO(two)).width  # 5.2 in a panel


def test_the_numbers_report_has_a_row_per_encoder_and_input():
    run = {
        "method": "drq", "seed": 3, "run_dir": "runs/drq/seed3", "invariance_score": 0.51234,
        "probe_r2": float("nan"), "probe_r2_dims": [0.5, -0.25], "num_states": 12, "episodes": 2,
        "states_from": "runs/drq/seed3", "num_backgrounds": 2, "videos": ["a", "b"],
    }  # fmt: skip
    control = {"encoder": "random", "run_dir": None, "input": "masked", "invariance_score": 0.0,
               "probe_r2": 0.25}  # fmt: skip
    md = numbers_markdown([run], [control])
    assert "12 states, from 2 episodes of the policy of runs/drq/seed3" in md
    assert "backgrounds (a, b). Environment changes: none" in md
    (table,) = report_tables(md)["Encoders"]
    assert table[2] == "| drq seed 3 | runs/drq/seed3 | unseen | 0.512 | — | 0.50 -0.25 |"
    assert table[3] == "| random | — | masked | 0.000 | 0.250 |  |"
