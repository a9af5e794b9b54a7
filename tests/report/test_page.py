"""``sarl page``: a results page's tables are its reports' tables, and the reports rebuild from the
committed records."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from sarl.commands import page as page_cmd
from sarl.report import page

ROOT = Path(__file__).resolve().parents[2]

REPORT = """# sarl report

Runs directory `x`. Generated 2026-12-17T00:00:00.

## Cost

| Seed | Wall time |
|---|---|
| 1 | 2.00 h |

## Scores

### Best score, unseen backgrounds

| Method | cartpole-swingup |
|---|---|
| drq | 168.4 ± 24.0 (n=3) |

| Method | IQM |
|---|---|
| drq | 0.168 [0.141, 0.185] |

### Best score, train backgrounds

| Method | cartpole-swingup |
|---|---|
| drq | 200.7 ± 35.0 (n=3) |
"""


def _run(*argv: str) -> int:
    p = argparse.ArgumentParser()
    page_cmd.add_arguments(p)
    return page_cmd.run(p.parse_args(list(argv)))


def test_report_tables_are_keyed_by_heading_path():
    tables = page.report_tables(REPORT)
    assert list(tables) == [
        "Cost",
        "Scores > Best score, unseen backgrounds",
        "Scores > Best score, train backgrounds",
    ]
    assert tables["Cost"] == [["| Seed | Wall time |", "|---|---|", "| 1 | 2.00 h |"]]
    unseen = tables["Scores > Best score, unseen backgrounds"]
    assert [t[2] for t in unseen] == ["| drq | 168.4 ± 24.0 (n=3) |", "| drq | 0.168 [0.141, 0.185] |"]
    assert page.report_table(tables, "Scores > Best score, unseen backgrounds #2") == unseen[1]
    assert page.report_table(tables, "Scores > Best score, unseen backgrounds #3") is None
    assert page.report_table(tables, "Best score, unseen backgrounds") is None  # the path starts at ##


def test_sarl_page_fills_the_marked_tables_and_check_finds_stale_ones(tmp_path: Path, capsys):
    (tmp_path / "rep").mkdir()
    (tmp_path / "rep" / "report.md").write_text(REPORT)
    doc = tmp_path / "results.md"
    text = (
        "# Results\n\nDrQ scored 168.4 ± 24.0 unseen, IQM 0.168 [0.141, 0.185]; the paper 533 ± 67.\n\n"
        "<!-- table: rep/report.md | Scores > Best score, train backgrounds -->\n"
        "| Method | cartpole-swingup |\n|---|---|\n| drq | 999.9 ± 1.0 (n=3) |\n"  # typed, stale
        "<!-- end table -->\n\n"
        "<!-- table: rep/report.md | Scores > Best score, unseen backgrounds #2 -->\n<!-- end table -->\n"
        "\nThe end.\n"
    )
    doc.write_text(text)
    assert _run(str(doc), "--check") == 1 and doc.read_text() == text  # --check changes nothing
    out = capsys.readouterr().out
    assert "line 5: the table differs from rep/report.md 'Scores > Best score, train backgrounds'" in out
    assert "line 11: the table differs" in out and "2 tables, stale" in out
    assert "999.9" not in out  # a number inside a block is the block's business, not the prose's
    assert _run(str(doc)) == 0
    assert doc.read_text() == (
        "# Results\n\nDrQ scored 168.4 ± 24.0 unseen, IQM 0.168 [0.141, 0.185]; the paper 533 ± 67.\n\n"
        "<!-- table: rep/report.md | Scores > Best score, train backgrounds -->\n"
        "| Method | cartpole-swingup |\n|---|---|\n| drq | 200.7 ± 35.0 (n=3) |\n"
        "<!-- end table -->\n\n"
        "<!-- table: rep/report.md | Scores > Best score, unseen backgrounds #2 -->\n"
        "| Method | IQM |\n|---|---|\n| drq | 0.168 [0.141, 0.185] |\n<!-- end table -->\n"
        "\nThe end.\n"
    )
    assert "2 tables, 2 rewritten" in capsys.readouterr().out
    assert _run(str(doc), "--check") == 0 and "every table is its report's" in capsys.readouterr().out
    # a number in the prose that no report holds (typed from an older report): named, exit 1
    doc.write_text(doc.read_text().replace("168.4 ± 24.0", "168.4 ± 24.1").replace("0.141,", "0.140,"))
    assert _run(str(doc), "--check") == 1
    out = capsys.readouterr().out
    assert "'168.4 ± 24.1' is in the page's text but in none of its reports" in out
    assert "'0.168 [0.140, 0.185]' is in the page's text" in out and "533" not in out
    assert _run(str(doc)) == 1  # no command can fix a typed number


def test_sarl_page_says_what_is_wrong_with_a_marker(tmp_path: Path):
    (tmp_path / "report.md").write_text(REPORT)
    doc = tmp_path / "results.md"
    doc.write_text(
        "<!-- table: report.md | Scores > Final score, unseen backgrounds -->\n<!-- end table -->\n"
    )
    with pytest.raises(
        ValueError, match=r"no table 'Scores > Final score.*its tables: Cost; Scores > Best score, un"
    ):
        _run(str(doc))
    doc.write_text("<!-- table: report.md | Cost -->\n| a |\n")
    with pytest.raises(ValueError, match="line 1: the table marker has no '<!-- end table -->'"):
        _run(str(doc))
    doc.write_text("<!-- table: report.md | Cost -->\n<!-- table: report.md | Cost -->\n<!-- end table -->\n")
    with pytest.raises(ValueError, match="line 1: .*before the next marker"):
        _run(str(doc))
    doc.write_text("| a |\n<!-- end table -->\n")
    with pytest.raises(ValueError, match="line 2: '<!-- end table -->' without"):
        _run(str(doc))
    doc.write_text("<!-- table: nowhere/report.md | Cost -->\n<!-- end table -->\n")
    with pytest.raises(
        FileNotFoundError, match="no report nowhere/report.md.*sarl report results/<experiment>"
    ):
        _run(str(doc))
    assert doc.read_text() == "<!-- table: nowhere/report.md | Cost -->\n<!-- end table -->\n"


@pytest.mark.parametrize("page", ["results.md", "analysis.md"])
def test_the_results_pages_hold_their_reports_tables(page: str, capsys):
    """docs/results.md and docs/analysis.md: every marked table is its committed report's, and
    every mean ± std and CI of their prose is in one of them (`sarl page docs/PAGE` fixes the
    first)."""
    assert _run(str(ROOT / "docs" / page), "--check") == 0, capsys.readouterr().out


@pytest.mark.slow
def test_a_committed_report_rebuilds_from_its_records(tmp_path: Path):
    """``sarl report results/anchor_drq_order`` (bootstrap seed 0) writes the committed
    docs/results/anchor_drq_order/report.md again, all but its time stamp: the page's numbers
    trace to the records. (The other experiments' reports rebuild the same way; this one, of two
    runs, is the cheapest to check.)"""
    from sarl.commands import report as report_cmd

    p = argparse.ArgumentParser()
    report_cmd.add_arguments(p)
    args = p.parse_args([str(ROOT / "results" / "anchor_drq_order"), "--out", str(tmp_path / "rep")])
    assert report_cmd.run(args) == 0

    def body(path: Path) -> list[str]:
        lines = path.read_text().splitlines()
        return [line for line in lines if not line.startswith("Runs directory")]

    assert body(tmp_path / "rep" / "report.md") == body(
        ROOT / "docs" / "results" / "anchor_drq_order" / "report.md"
    )
