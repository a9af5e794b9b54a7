"""Weights & Biases logging in offline mode: a real tiny run, its W&B files read back."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.rendering]


def wandb_records(path: Path) -> list:
    """The protobuf records of a ``.wandb`` file: a 7-byte header (":W&B", magic, version), then
    LevelDB-log blocks of 32 KiB; each chunk is crc32 (4), length (2), type (1: full, 2: first,
    3: middle, 4: last) and the payload."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    assert data[:4] == b":W&B", "not a W&B data file"
    records, pending, pos, block = [], b"", 7, 32768
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:  # block trailer: padding
            pos += left
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        chunk = data[pos + 7 : pos + 7 + length]
        pos += 7 + length
        if kind == 0 and length == 0:
            continue
        pending = chunk if kind in (1, 2) else pending + chunk
        if kind in (1, 4):
            r = pb.Record()
            r.ParseFromString(pending)
            records.append(r)
            pending = b""
    return records


def test_wandb_offline_run_logs_metrics_config_and_videos(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    from conftest import tiny_cfg
    from sarl.train import train

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    run = tmp_path / "runs" / "cartpole-swingup" / "drq" / "seed3"
    cfg = tiny_cfg(wandb=True, eval_episodes=2)
    train(cfg, run)
    (data,) = (run / "wandb").glob("offline-run-*/run-*.wandb")
    records = wandb_records(data)
    kinds = [r.WhichOneof("record_type") for r in records]
    (meta,) = [r.run for r in records if r.WhichOneof("record_type") == "run"][:1]
    assert meta.display_name == "cartpole-swingup/drq/seed3" and meta.project == "sarl"
    assert meta.run_id == (run / "wandb" / "run_id").read_text().strip()
    config = {i.key: json.loads(i.value_json) for i in meta.config.update}  # the run record's config
    for r in records:
        if r.WhichOneof("record_type") == "config":
            config.update({i.key: json.loads(i.value_json) for i in r.config.update})
    assert config["seed"] == 3 and config["agent"]["batch_size"] == 16 and config["method"] == "drq"
    history = [
        {("/".join(i.nested_key) or i.key): i.value_json for i in r.history.item}
        for r in records
        if r.WhichOneof("record_type") == "history"
    ]
    assert "history" in kinds and history
    train_rows = [h for h in history if "train/critic_loss" in h]
    import csv

    with (run / "train.csv").open() as f:
        want = list(csv.DictReader(f))
    assert len(train_rows) == len(want) == 1
    assert float(train_rows[0]["train/critic_loss"]) == pytest.approx(float(want[0]["train/critic_loss"]))
    assert int(train_rows[0]["_step"]) == int(want[0]["frame"])
    evals = [h for h in history if "eval/unseen/return" in h]
    with (run / "eval.csv").open() as f:
        unseen = [float(r["return"]) for r in csv.DictReader(f) if r["background"] == "unseen"]
    assert float(evals[-1]["eval/unseen/return"]) == pytest.approx(sum(unseen) / len(unseen))
    files = [p.name for p in (run / "wandb").rglob("*") if p.is_file()]
    assert any(n.endswith(".mp4") for n in files)  # the eval videos
    assert any(n.endswith(".table.json") for n in files)  # the eval episodes
