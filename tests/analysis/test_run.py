"""``analyse_runs``'s options, the runs it draws, and its typed result read from records
(sarl.analysis.run). tests/analysis/test_controls.py and tests/commands/test_tsne.py run it on
trained runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sarl.analysis import Analysis, AnalysisOptions, RunAnalysis
from sarl.analysis.run import checked_run_dirs, panel_order

ROOT = Path(__file__).resolve().parents[2]


def test_panels_must_be_among_the_runs_and_distinct(tmp_path: Path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert panel_order([a, b], None) == [0, 1]
    assert panel_order([a, b], [str(b), str(tmp_path / "x" / ".." / "a")]) == [1, 0]
    with pytest.raises(ValueError, match=r"--panels .*c is not one of the RUN_DIRs"):
        panel_order([a, b], [str(tmp_path / "c")])
    with pytest.raises(ValueError, match="twice"):
        panel_order([a, b], [str(a), str(a)])
    with pytest.raises(FileNotFoundError, match="is not a run directory"):
        checked_run_dirs([a])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"episodes": 0}, "--episodes must be >= 1"),
        ({"max_states": 2}, "--max-states >= 3"),
        ({"controls": ("random",), "states": "own"}, "--controls measures encoders on the shared states"),
        ({"states_file": Path("s.npz"), "states": "own"}, "--states-file keeps shared states"),
    ],
)
def test_options_that_do_not_go_together_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        AnalysisOptions(**kwargs)


def test_the_committed_records_read_as_results():
    """Every invariance.json of results/ (written by sarl tsne, exported by sarl records) reads
    as a RunAnalysis that writes it back as it is (but for the per-dimension R^2, which those
    records predate)."""
    records = sorted((ROOT / "results").rglob("invariance.json"))
    assert len(records) >= 6
    for path in records:
        record = json.loads(path.read_text())
        run = RunAnalysis.from_dict(record)
        assert run.split == "unseen" and run.num_backgrounds == len(run.videos)
        again = run.to_dict()
        assert {k: again[k] for k in record} == record, path
        assert set(again) - set(record) <= {"probe_r2_dims"}
    doc = json.loads((ROOT / "results" / "encoder_controls" / "controls.json").read_text())
    analysis = Analysis.from_dict(doc)
    assert analysis.runs and analysis.controls
    assert [c.to_dict()["encoder"] for c in analysis.controls] == [c["encoder"] for c in doc["controls"]]
    assert [r.to_dict()["run_dir"] for r in analysis.runs] == [r["run_dir"] for r in doc["runs"]]


def test_shared_states_are_refused_for_runs_of_other_envs_naming_the_fields():
    """A clean anchor run and a run of the 100k comparison (records with weights): their
    backgrounds differ, and the error names the field and both values."""
    from sarl.analysis import analyse_runs

    clean = ROOT / "results" / "anchor_drq_order" / "cartpole-swingup" / "drq" / "seed4"
    skybox = ROOT / "results" / "sar_vs_drq_100k" / "cartpole-swingup" / "drq" / "seed1"
    with pytest.raises(
        ValueError, match=r"--states shared needs .*: backgrounds: 'none' -> 'builtin'.*--states own"
    ):
        analyse_runs([clean, skybox], AnalysisOptions())
