"""The checkpoint store: incremental replay chunks, the fallback checkpoint, every kind of damage.

Buffers hold index-valued observations (slot g's frame is filled with g % 251), so every restored
slot can be checked against the value it must hold.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from sarl.checkpoint import (
    CheckpointError,
    CheckpointStore,
    TrainState,
    chunk_files,
    rng_state,
    save_checkpoint,
)
from sarl.replay import ReplayBuffer

OBS = (9, 6, 6)
A = 2


def fill(buf: ReplayBuffer, steps: int, episode_len: int = 10, start: int = 0) -> None:
    """Add ``steps`` transitions in episodes of ``episode_len``; frame of slot g = g % 251."""
    for i in range(start, start + steps):
        if i % episode_len == 0:
            g = buf.slots_written
            buf.add_first(np.full(OBS, g % 251, np.uint8))
        g = buf.slots_written
        buf.add(np.full(A, i / 100, np.float32), float(i), np.full(OBS, g % 251, np.uint8), False)


def payload(step: int) -> dict:
    return {"counters": {"step": step}, "weights": torch.arange(4.0) * step}


def same_buffer(a: ReplayBuffer, b: ReplayBuffer) -> None:
    n = a.num_slots
    assert a.num_slots == b.num_slots and a.num_transitions_added == b.num_transitions_added
    for name in ("frames", "actions", "rewards", "not_done", "episode", "t", "has_next"):
        np.testing.assert_array_equal(getattr(a, name)[:n], getattr(b, name)[:n], err_msg=name)
    assert a.rng.bit_generator.state == b.rng.bit_generator.state


def new_buf(capacity: int = 100) -> ReplayBuffer:
    return ReplayBuffer(capacity, OBS, A, 3, seed=0)


def test_each_checkpoint_writes_only_the_new_slots_and_restores_the_whole_buffer(tmp_path):
    store = CheckpointStore(tmp_path / "ck")
    buf = new_buf()
    fill(buf, 30)  # 3 episodes: 33 slots
    store.save(payload(30), 30, buf)
    fill(buf, 20, start=30)  # 22 more slots
    store.save(payload(50), 50, buf)
    chunks = chunk_files(store)
    assert [c.name for c in chunks] == [
        "chunk-000000000000-000000000033.safetensors",
        "chunk-000000000033-000000000055.safetensors",
    ]
    back = new_buf()
    loaded = store.load(replay=back)
    assert loaded.path.name == "ckpt-000000050" and loaded.skipped == []
    assert torch.equal(loaded.payload["weights"], torch.arange(4.0) * 50)
    same_buffer(buf, back)
    assert back.frames[40, 0, 0, 0] == 40  # index-valued: slot 40 holds 40
    # Sampling continues identically.
    assert torch.equal(buf.sample(8).obs, back.sample(8).obs)


def test_the_ring_wraps_and_old_chunks_are_pruned(tmp_path):
    store = CheckpointStore(tmp_path / "ck")
    buf = new_buf(capacity=50)
    for k in range(6):  # 6 checkpoints of 22 slots: 132 slots through a 50-slot ring
        fill(buf, 20, start=20 * k)
        store.save(payload(k), k, buf)
    assert [p.name for p in store.checkpoints()] == ["ckpt-000000005", "ckpt-000000004"]
    # Only the chunks the two kept checkpoints need remain (their last 50 slots each: [82, 132)
    # and [60, 110)), so disk use stays near two buffers however long the run.
    names = [c.name for c in chunk_files(store)]
    assert names == [
        "chunk-000000000044-000000000066.safetensors",
        "chunk-000000000066-000000000088.safetensors",
        "chunk-000000000088-000000000110.safetensors",
        "chunk-000000000110-000000000132.safetensors",
    ]
    back = new_buf(capacity=50)
    store.load(replay=back)
    same_buffer(buf, back)
    assert back.frames[131 % 50, 0, 0, 0] == 131 % 251


@pytest.mark.parametrize(
    "damage",
    [
        "truncate_state",
        "flip_state",
        "delete_manifest",
        "garbled_manifest",
        "truncate_chunk",
        "flip_chunk",
        "delete_chunk",
        "wrong_shape_chunk",
    ],
)
def test_a_damaged_newest_checkpoint_falls_back_to_the_previous(tmp_path, damage):
    store = CheckpointStore(tmp_path / "ck")
    buf = new_buf()
    fill(buf, 30)
    store.save(payload(30), 30, buf)
    kept = new_buf()
    kept.load_counters_state(buf.counters_state())
    for name in ("frames", "actions", "rewards", "not_done", "episode", "t", "has_next"):
        getattr(kept, name)[:] = getattr(buf, name)
    fill(buf, 20, start=30)
    newest = store.save(payload(50), 50, buf)
    chunk = chunk_files(store)[-1]  # only the newest checkpoint needs it
    if damage == "truncate_state":
        data = (newest / "state.pt").read_bytes()
        (newest / "state.pt").write_bytes(data[: len(data) // 2])
    elif damage == "flip_state":
        data = bytearray((newest / "state.pt").read_bytes())
        data[-40] ^= 0xFF  # one flipped byte deep in the tensor data: torch.load would not notice
        (newest / "state.pt").write_bytes(bytes(data))
    elif damage == "delete_manifest":
        (newest / "manifest.json").unlink()
    elif damage == "garbled_manifest":  # valid JSON, a field of the wrong type
        m = json.loads((newest / "manifest.json").read_text())
        m["state"]["bytes"] = None
        (newest / "manifest.json").write_text(json.dumps(m))
    elif damage == "truncate_chunk":
        chunk.write_bytes(chunk.read_bytes()[:100])
    elif damage == "flip_chunk":
        data = bytearray(chunk.read_bytes())
        data[len(data) // 2] ^= 0x01
        chunk.write_bytes(bytes(data))
    elif damage == "delete_chunk":
        chunk.unlink()
    elif damage == "wrong_shape_chunk":
        # A chunk of another run (other image size), with a manifest entry that matches it: the
        # checksums pass, the shapes do not.
        from safetensors.numpy import save_file

        other = ReplayBuffer(100, (9, 4, 4), A, 3)
        other.add_first(np.zeros((9, 4, 4), np.uint8))
        for _ in range(21):
            other.add(np.zeros(A, np.float32), 0.0, np.zeros((9, 4, 4), np.uint8), False)
        save_file(other.export_slots(0, 22), str(chunk))
        m = json.loads((newest / "manifest.json").read_text())
        from sarl.checkpoint import _sha256

        m["chunks"][-1].update(bytes=chunk.stat().st_size, sha256=_sha256(chunk))
        (newest / "manifest.json").write_text(json.dumps(m))
    warnings = []
    back = new_buf()
    loaded = CheckpointStore(tmp_path / "ck").load(replay=back, warn=warnings.append)
    assert loaded.path.name == "ckpt-000000030"  # the previous checkpoint: one interval lost
    assert len(loaded.skipped) == 1 and "ckpt-000000050" in loaded.skipped[0]
    assert len(warnings) == 1 and "cannot be used" in warnings[0]
    assert loaded.payload["counters"]["step"] == 30
    same_buffer(kept, back)
    assert newest.exists()  # a plain load (eval, analysis) changes nothing on disk

    # The run goes on from step 30 (a new process, as a resume): the damaged checkpoint is moved
    # aside, and the checkpoints after it (one at a step below the damaged one's) inherit only
    # from what was loaded, so the next resume restores exactly the continued buffer.
    resumed = CheckpointStore(tmp_path / "ck")
    back = new_buf()
    warnings = []
    assert resumed.load(replay=back, warn=warnings.append, set_aside=True).path.name == "ckpt-000000030"
    assert not newest.exists() and (store.root / "ckpt-000000050.damaged").is_dir()
    assert "moved the unusable ckpt-000000050 aside" in warnings[-1]
    fill(back, 10, start=30)
    resumed.save(payload(40), 40, back)
    fill(back, 20, start=40)
    resumed.save(payload(60), 60, back)
    assert [c.name for c in resumed.checkpoints()] == ["ckpt-000000060", "ckpt-000000040"]
    again = new_buf()
    assert CheckpointStore(tmp_path / "ck").load(replay=again).path.name == "ckpt-000000060"
    same_buffer(back, again)


def test_extra_files_are_ignored_and_no_usable_checkpoint_is_a_clear_error(tmp_path):
    store = CheckpointStore(tmp_path / "ck")
    buf = new_buf()
    fill(buf, 30)
    store.save(payload(30), 30, buf)
    # An extra chunk (written by a checkpoint killed before its manifest) and leftover temp dirs.
    extra = store.replay_dir / "chunk-000000000033-000000000040.safetensors"
    shutil.copy(chunk_files(store)[0], extra)
    (store.root / "ckpt-000000040.tmp").mkdir()
    back = new_buf()
    assert store.load(replay=back).path.name == "ckpt-000000030"
    same_buffer(buf, back)
    fill(buf, 10, start=30)
    store.save(payload(40), 40, buf)  # the next save cleans up: no temp dir, no stray chunk
    assert not list(store.root.glob("*.tmp")) and not extra.exists()
    for c in store.checkpoints():
        (c / "state.pt").write_bytes(b"x")
    with pytest.raises(CheckpointError, match="no usable checkpoint") as err:
        store.load(replay=new_buf())
    assert "ckpt-000000040" in str(err.value) and "ckpt-000000030" in str(err.value)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        CheckpointStore(tmp_path / "empty").load()


def test_a_payload_that_does_not_fit_the_run_is_skipped(tmp_path):
    store = CheckpointStore(tmp_path / "ck")
    buf = new_buf()
    fill(buf, 10)
    store.save(payload(10), 10, buf)

    def check(p):
        raise ValueError("checkpoint is for observations [9, 84, 84]; this run has [9, 6, 6]")

    with pytest.raises(CheckpointError, match="this run has"):
        store.load(replay=new_buf(), check=check)
    with pytest.raises(CheckpointError, match="capacity"):
        store.load(replay=ReplayBuffer(64, OBS, A, 3))  # another buffer size


def test_a_failing_write_leaves_the_previous_checkpoint_intact(tmp_path, monkeypatch):
    """A full disk, simulated: the write of state.pt fails with ENOSPC."""
    import errno

    import sarl.checkpoint as ck

    store = CheckpointStore(tmp_path / "ck")
    buf = new_buf()
    fill(buf, 30)
    store.save(payload(30), 30, buf)
    fill(buf, 10, start=30)
    real = ck.write_atomic

    def full(path, data):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(ck, "write_atomic", full)
    with pytest.raises(OSError, match="No space left"):
        store.save(payload(40), 40, buf)
    monkeypatch.setattr(ck, "write_atomic", real)
    assert [p.name for p in store.checkpoints()] == ["ckpt-000000030"]
    assert not list(store.root.glob("*.tmp"))
    back = new_buf()
    assert store.load(replay=back).payload["counters"]["step"] == 30
    store.save(payload(40), 40, buf)  # with space again, the next checkpoint is complete
    back = new_buf()
    assert store.load(replay=back).payload["counters"]["step"] == 40
    same_buffer(buf, back)


# ---------------------------------------------------------------------------------- TrainState
def _payload_as_the_trainer_wrote_it(action_rng: np.random.Generator, streams: dict) -> dict:
    """A training payload in the on-disk layout every sarl checkpoint holds, written out as plain
    dicts (its keys, nesting, order and types), so :class:`TrainState` is held to that layout."""
    return {
        "agent": {"model": {"w": torch.arange(6.0).reshape(2, 3)}, "num_updates": 30},
        "counters": {
            "step": 130,
            "episode": 1,
            "next_eval": 2080,
            "next_ckpt": 2000,
            "wall_time": 12.5,
            "eval_pending": False,
        },
        "rng": rng_state(),
        "action_rng": json.dumps(action_rng.bit_generator.state),
        "env_streams": json.dumps(streams),
        "obs_shape": [9, 48, 48],
        "action_dim": 1,
        "last_eval": {"train": 31.5, "unseen": 20.25},
    }


def _structure(obj):
    """Keys in order, and the type of every leaf."""
    if isinstance(obj, dict):
        return [(k, _structure(v)) for k, v in obj.items()]
    if isinstance(obj, list):
        return [_structure(v) for v in obj]
    return type(obj).__name__


def test_a_train_state_writes_the_payload_the_trainer_wrote_byte_for_byte(tmp_path):
    gen = np.random.default_rng(4)
    gen.uniform(size=3)
    streams = {"train": np.random.default_rng(5).bit_generator.state, "eval/train": {"seed": 7}}
    old = _payload_as_the_trainer_wrote_it(gen, streams)
    state = TrainState.from_payload(old)
    assert (state.step, state.episode, state.next_eval, state.next_ckpt) == (130, 1, 2080, 2000)
    assert (state.wall_time, state.eval_pending, state.obs_shape, state.action_dim) == (
        12.5,
        False,
        [9, 48, 48],
        1,
    )
    assert state.action_rng == gen.bit_generator.state and state.env_streams == streams
    assert state.last_eval == {"train": 31.5, "unseen": 20.25}
    new = state.to_payload()
    assert _structure(new) == _structure(old) and json.dumps(new, default=str) == json.dumps(old, default=str)
    save_checkpoint(tmp_path / "old.pt", old)
    save_checkpoint(tmp_path / "new.pt", new)
    assert (tmp_path / "new.pt").read_bytes() == (tmp_path / "old.pt").read_bytes()
    # and what a store writes and loads (with format_version and replay_state beside it) reads back
    store = CheckpointStore(tmp_path / "ckpts")
    store.save(new, 130)
    back = TrainState.from_payload(store.load().payload)
    assert back.to_payload().keys() == new.keys()
    assert (back.step, back.action_rng, back.env_streams) == (130, state.action_rng, streams)
    assert torch.equal(back.agent["model"]["w"], state.agent["model"]["w"])


def test_a_payload_older_than_some_fields_reads_with_their_defaults():
    old = _payload_as_the_trainer_wrote_it(np.random.default_rng(0), {})
    for k in ("wall_time", "eval_pending"):
        del old["counters"][k]
    for k in ("env_streams", "last_eval"):
        del old[k]
    state = TrainState.from_payload(old)
    assert (state.wall_time, state.eval_pending, state.env_streams, state.last_eval) == (0.0, False, {}, {})
