"""A run's records carry its final weights: a records folder evaluates and analyses on its own,
as the run it came from does."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import tiny_cfg
from helpers.cli import sarl as _sarl
from sarl.build import load_agent
from sarl.train import train
from sarl.weights import WEIGHTS, load_weights, read_metadata, weights_bytes

pytestmark = [pytest.mark.slow, pytest.mark.rendering]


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


def test_weights_with_malformed_metadata_are_refused_before_anything_is_built(tmp_path: Path):
    from safetensors.torch import save_file

    path = tmp_path / WEIGHTS
    malformed = (
        {"action_dim": 1},  # no obs_shape
        {"obs_shape": [9, 16], "action_dim": 1},  # not (C, H, W)
        {"obs_shape": [9, 16, 16], "action_dim": "1"},
        {"obs_shape": [9, 16, 16], "action_dim": 1, "num_updates": 2.5},
    )
    for meta in malformed:
        save_file({"encoder.w": torch.zeros(1)}, str(path), metadata={"sarl": json.dumps(meta)})
        with pytest.raises(ValueError, match="malformed sarl metadata"):
            load_weights(path, lambda s, a: pytest.fail("built from malformed metadata"), torch.device("cpu"))
    # Well-formed metadata reaches build with the shape as a (C, H, W) tuple and the action dim.
    save_file(
        {"encoder.w": torch.zeros(1)},
        str(path),
        metadata={"sarl": json.dumps({"obs_shape": [9, 16, 16], "action_dim": 2, "num_updates": 7})},
    )
    built = []

    def build(shape: tuple[int, int, int], action_dim: int):
        built.append((shape, action_dim))
        raise RuntimeError("stop after build")

    with pytest.raises(RuntimeError, match="stop after build"):
        load_weights(path, build, torch.device("cpu"))
    assert built == [((9, 16, 16), 2)]
