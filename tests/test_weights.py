"""A run's records carry its final weights: a records folder evaluates and analyses on its own,
as the run it came from does."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import tiny_cfg
from sarl.build import load_agent
from sarl.train import train
from sarl.weights import WEIGHTS, load_weights, read_metadata, weights_bytes

pytestmark = [pytest.mark.slow, pytest.mark.rendering]


def _sarl(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-m", "sarl.cli", *args], capture_output=True, text=True, timeout=600, env=env
    )


def test_records_keep_final_weights_that_evaluate_and_analyse_as_the_run(tmp_path: Path):
    runs = tmp_path / "runs"
    run = runs / "cartpole-swingup" / "drq" / "seed3"
    train(tiny_cfg(), run)
    rec_root = tmp_path / "results"
    proc = _sarl("records", str(runs), "--out", str(rec_root))
    assert proc.returncode == 0, proc.stderr[-2000:]
    record = rec_root / "cartpole-swingup" / "drq" / "seed3"
    assert (record / WEIGHTS).is_file() and not (record / "checkpoints").exists()

    # The file: float16 encoder, actor and critic, nothing else; the same bytes when exported again.
    from safetensors import safe_open

    with safe_open(str(record / WEIGHTS), framework="pt") as f:
        keys = list(f.keys())
        assert {k.split(".")[0] for k in keys} == {"encoder", "actor", "critic"}
        assert all(f.get_tensor(k).dtype in (torch.float16, torch.int64) for k in keys)
    meta = read_metadata(record / WEIGHTS)
    ran, _ = load_agent(run)
    assert meta["obs_shape"] == list(ran.obs_shape) and meta["num_updates"] == ran.num_updates
    assert _sarl("records", str(runs), "--out", str(rec_root)).returncode == 0  # a no-op
    # Loaded, each parameter is the run's rounded to float16.
    kept, _ = load_agent(record)
    for name in ("encoder", "actor", "critic"):
        for (k, a), b in zip(
            getattr(ran, name).state_dict().items(), getattr(kept, name).state_dict().values(), strict=True
        ):
            torch.testing.assert_close(b, a.half().float(), rtol=0, atol=0, msg=k)

    # sarl eval works on the records folder alone; same episodes, returns within float16's rounding.
    outs = []
    # (a records folder stays as exported: its evaluation goes to --out)
    for d, out in ((run, []), (record, ["--out", str(tmp_path / "evals")])):
        proc = _sarl("eval", str(d), "--episodes", "1", "--split", "unseen", *out)
        assert proc.returncode == 0, proc.stderr[-2000:]
        outs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    assert not (record / "evals").exists() and len(list((tmp_path / "evals").glob("*.json"))) == 1
    assert outs[1]["mean_return"] == pytest.approx(outs[0]["mean_return"], rel=0.02, abs=1.0)

    # The same invariance and probe over the same states, from the run and from its records.
    states = tmp_path / "states.npz"
    scores = []
    for d, name in ((run, "a"), (record, "b")):
        proc = _sarl(
            "tsne", str(d), "--episodes", "1", "--videos", "2", "--max-states", "12",
            "--perplexity", "5", "--states-file", str(states), "--no-run-files", "--no-progress",
            "--out", str(tmp_path / f"{name}.png"),
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-2000:]
        (r,) = json.loads((tmp_path / f"{name}.json").read_text())["runs"]
        scores.append((r["invariance_score"], r["probe_r2"]))
    np.testing.assert_allclose(scores[1], scores[0], rtol=5e-3, atol=5e-3)


def test_a_run_without_checkpoint_or_weights_is_a_clear_error(tmp_path: Path):
    run = tmp_path / "run"
    train(tiny_cfg(frames=8 * 110, eval_every_frames=8 * 110), run)
    import shutil

    shutil.rmtree(run / "checkpoints")
    with pytest.raises(FileNotFoundError, match="no checkpoint and no weights.safetensors"):
        load_agent(run)
    (run / WEIGHTS).write_bytes(b"junk")
    with pytest.raises(ValueError, match="not a readable safetensors file"):
        load_agent(run)


def test_weights_that_do_not_fit_the_agent_are_refused(tmp_path: Path):
    from sarl.build import build_agent
    from sarl.config import AgentConfig, default_config

    cpu = torch.device("cpu")
    small = default_config("cartpole-swingup", "drq")
    agent = build_agent(small, (9, 16, 16), 1, cpu)
    path = tmp_path / WEIGHTS
    path.write_bytes(weights_bytes(agent, (9, 16, 16), 1))
    other = small.__class__(**{**small.__dict__, "agent": AgentConfig(hidden_dim=32)})
    with pytest.raises((ValueError, RuntimeError)):
        load_weights(path, lambda s, a: build_agent(other, s, a, cpu), cpu)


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
