"""``sarl tsne`` as a user runs it, on tiny trained runs: its files, ``--panels``,
``--states-file``, and a run measured under backgrounds it never saw (the analysis itself:
tests/analysis/)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pytest

from conftest import tiny_cfg
from helpers.cli import sarl as _sarl
from sarl.analysis import collect
from sarl.commands import tsne as tsne_cmd
from sarl.train import train

pytestmark = [pytest.mark.slow, pytest.mark.rendering]


def test_sarl_tsne_on_real_runs(tmp_path: Path, capsys, monkeypatch):
    """The command on two runs: the figure, the JSON, the runs' own files and their refusal to
    be replaced; ``--panels`` (the same numbers, a narrower figure); ``--states-file`` (the same
    states for a later call on one run, files of other envs refused)."""
    from conftest import TASK, TINY_IMAGE, tiny_env
    from sarl.config import TrainConfig, apply_overrides

    runs = []
    for method in ("drq", "sar"):
        cfg = apply_overrides(
            TrainConfig(env=tiny_env(), method=method, seed=1, frames=16),
            ["eval_episodes=1", "save_video=false", "progress=false", "num_threads=1"],
        )
        d = tmp_path / method
        train(cfg, d)
        runs.append(d)
    out = tmp_path / "fig" / "tsne.png"
    parser = argparse.ArgumentParser()
    tsne_cmd.add_arguments(parser)
    argv = [str(d) for d in runs] + [
        "--episodes",
        "1",
        "--videos",
        "2",
        "--max-states",
        "12",
        "--out",
        str(out),
        "--perplexity",
        "5",
    ]
    capsys.readouterr()
    titles: list[str] = []
    draw = tsne_cmd.tsne_png
    monkeypatch.setattr(tsne_cmd, "tsne_png", lambda panels, sup="": titles.append(sup) or draw(panels, sup))
    assert tsne_cmd.run(parser.parse_args(argv)) == 0
    # the figure says which way each number is better
    assert "invariance score: lower is better" in titles[0] and "probe R²: higher is better" in titles[0]
    err = capsys.readouterr().err  # the bars of the (shared) collection and rendering, once
    assert err.count("collect states") >= 1 and "1/1" in err and "24/24" in err  # 12 states x 2
    assert out.read_bytes()[:4] == b"\x89PNG"
    summary = json.loads(out.with_suffix(".json").read_text())
    assert [r["method"] for r in summary["runs"]] == ["drq", "sar"]
    for r, d in zip(summary["runs"], runs, strict=True):
        assert r["num_states"] == 12 and r["num_backgrounds"] == 2 and r["states_from"] == str(runs[0])
        assert 0.0 <= r["invariance_score"] and math.isfinite(r["probe_r2"])
        assert json.loads((d / "invariance.json").read_text())["invariance_score"] == r["invariance_score"]
    with pytest.raises(FileExistsError, match="--force"):
        tsne_cmd.run(parser.parse_args(argv))

    # --panels: the figure draws the SAR run only; both runs get the same numbers as above (same
    # states, same seed), the DrQ entry names no figure, and no run file is rewritten
    before = {d: (d / "invariance.json").read_bytes() for d in runs}
    only = tmp_path / "fig" / "sar_only.png"
    argv_panels = argv[: argv.index("--out")] + ["--out", str(only), "--perplexity", "5"]
    argv_panels += ["--panels", str(runs[1]), "--no-run-files", "--no-progress"]
    capsys.readouterr()
    assert tsne_cmd.run(parser.parse_args(argv_panels)) == 0
    assert "render views" not in capsys.readouterr().err
    again = json.loads(only.with_suffix(".json").read_text())["runs"]
    assert [r["invariance_score"] for r in again] == [r["invariance_score"] for r in summary["runs"]]
    assert [r["probe_r2"] for r in again] == [r["probe_r2"] for r in summary["runs"]]
    assert [r["tsne_png"] for r in again] == [None, only.name]  # the figure beside the JSON
    assert {d: (d / "invariance.json").read_bytes() for d in runs} == before
    # one panel: the figure is narrower than the two-panel one (5.2 in per panel)
    from PIL import Image

    assert Image.open(only).width < Image.open(out).width

    # --states-file: the first call collects (with the first run's policy, as above: the same
    # numbers) and keeps the states; a later call on the SAR run alone loads them instead of
    # collecting with SAR's own policy, so SAR gets its numbers above, and the file is kept
    states_file = tmp_path / "results" / "tsne_states.npz"
    argv_file = argv[: argv.index("--out")] + ["--perplexity", "5", "--no-run-files"]
    argv_file += ["--states-file", str(states_file), "--out", str(tmp_path / "fig" / "file.png")]
    assert tsne_cmd.run(parser.parse_args(argv_file)) == 0
    first = json.loads((tmp_path / "fig" / "file.json").read_text())["runs"]
    assert [r["invariance_score"] for r in first] == [r["invariance_score"] for r in summary["runs"]]
    assert {r["states_from"] for r in first} == {f"{TASK}/drq/seed1"}
    assert {r["states_file"] for r in first} == {"tsne_states.npz"}
    kept = states_file.read_bytes()
    saved = collect.load_states(states_file)
    assert len(saved.states.stacks) == 12 and len(saved.videos) == 2 and saved.episodes == 1
    assert saved.policy == f"{TASK}/drq/seed1" and saved.env["image_size"] == TINY_IMAGE
    sar_alone = [str(runs[1])] + argv_file[2:]
    sar_alone[sar_alone.index("--episodes") + 1] = "3"  # ignored: the file says how the states were made
    sar_alone[sar_alone.index("--out") + 1] = str(tmp_path / "fig" / "sar_file.png")
    capsys.readouterr()
    assert tsne_cmd.run(parser.parse_args(sar_alone)) == 0
    assert "collect states" not in capsys.readouterr().err
    (r,) = json.loads((tmp_path / "fig" / "sar_file.json").read_text())["runs"]
    assert (r["invariance_score"], r["probe_r2"]) == (first[1]["invariance_score"], first[1]["probe_r2"])
    assert r["states_from"] == f"{TASK}/drq/seed1" and r["episodes"] == 1
    assert states_file.read_bytes() == kept
    # states made on another env config, a file that is no states file, --states own: refused
    saved.env["image_size"] = TINY_IMAGE + 4
    other = tmp_path / "other.npz"
    collect.save_states(other, saved)
    with pytest.raises(FileExistsError, match="kept"):
        collect.save_states(other, saved)
    bad = sar_alone[: sar_alone.index("--states-file")] + ["--force", "--states-file", str(other)]
    with pytest.raises(
        ValueError,
        match=rf"another env config \(in the file -> here: image_size: {TINY_IMAGE + 4} -> {TINY_IMAGE}\)",
    ):
        tsne_cmd.run(parser.parse_args(bad))
    other.write_bytes(b"not a states file")
    with pytest.raises(ValueError, match="is not a sarl tsne states file"):
        tsne_cmd.run(parser.parse_args(bad))
    with pytest.raises(ValueError, match="--states shared"):
        tsne_cmd.run(parser.parse_args([*bad, "--states", "own"]))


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
