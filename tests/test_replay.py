"""Replay buffer exactness with index-valued observations (SB3 / TorchRL style)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sarl.replay import ReplayBuffer

STACK = 3
OBS_SHAPE = (3 * STACK, 2, 2)


def frame(g: int) -> np.ndarray:
    """A (3, 2, 2) frame encoding global frame id g (< 65536) in two pixels."""
    f = np.zeros((3, 2, 2), dtype=np.uint8)
    f[0, 0, 0] = g % 256
    f[1, 0, 0] = g // 256
    f[2, 1, 1] = 7
    return f


def frame_ids(obs: np.ndarray) -> list[int]:
    """Global ids of the S frames of a stacked (9, 2, 2) observation, oldest first."""
    o = obs.reshape(STACK, 3, 2, 2)
    return [int(o[j, 0, 0, 0]) + 256 * int(o[j, 1, 0, 0]) for j in range(STACK)]


class Recorder:
    """Feeds episodes into a buffer the way the trainer does and remembers the ground truth."""

    def __init__(self, buf: ReplayBuffer):
        self.buf = buf
        self.g = 0
        self.truth: dict[int, dict] = {}  # global id of o_t -> its transition

    def episode(self, length: int, terminate: bool = False) -> None:
        ids = [self.g] * STACK
        self.buf.add_first(np.concatenate([frame(i) for i in ids]))
        self.g += 1
        for t in range(length):
            cur = ids[-1]
            nxt_id = self.g
            self.g += 1
            new_ids = ids[1:] + [nxt_id]
            done = terminate and t == length - 1
            self.buf.add(
                np.array([cur, -cur], dtype=np.float32),
                cur + 0.5,
                np.concatenate([frame(i) for i in new_ids]),
                done,
            )
            self.truth[cur] = {
                "obs": list(ids),
                "next": list(new_ids),
                "action": cur,
                "reward": cur + 0.5,
                "not_done": 0.0 if done else 1.0,
                "t": t,
                "len": length,
            }
            ids = new_ids


def test_stacks_and_transitions_are_exact_across_episode_ends():
    buf = ReplayBuffer(1000, OBS_SHAPE, 2, STACK, seed=0)
    rec = Recorder(buf)
    for length in (1, 2, 5, 9):
        rec.episode(length, terminate=(length == 5))
    assert len(buf) == 1 + 2 + 5 + 9
    b = buf.sample(512)
    for i in range(512):
        ids = frame_ids(b.obs[i].numpy())
        tr = rec.truth[ids[-1]]
        assert ids == tr["obs"]
        assert frame_ids(b.next_obs[i].numpy()) == tr["next"]
        assert b.action[i].tolist() == [tr["action"], -tr["action"]]
        assert b.reward[i].item() == tr["reward"]
        assert b.not_done[i].item() == tr["not_done"]
    # The first observation of an episode is its first frame repeated, as the environment gives.
    firsts = {
        frame_ids(b.obs[i].numpy())[-1]
        for i in range(512)
        if rec.truth[frame_ids(b.obs[i].numpy())[-1]]["t"] == 0
    }
    for g in firsts:
        assert rec.truth[g]["obs"] == [g, g, g]
    # Every transition is sampled (uniformity is not exact, but 512 draws over 17 hit all).
    assert {frame_ids(o.numpy())[-1] for o in b.obs} == set(rec.truth)


def test_wraparound_never_serves_overwritten_frames():
    cap = 23
    buf = ReplayBuffer(cap, OBS_SHAPE, 2, STACK, seed=1)
    rec = Recorder(buf)
    for length in (4, 7, 3, 6, 8, 5, 9):
        rec.episode(length)
    # The ring holds the last `cap` frames: ids g-cap .. g-1.
    oldest = rec.g - cap
    b = buf.sample(2000)
    seen = set()
    for i in range(2000):
        ids = frame_ids(b.obs[i].numpy())
        assert min(ids) >= oldest, "served a frame that was overwritten"
        tr = rec.truth[ids[-1]]
        assert ids == tr["obs"] and frame_ids(b.next_obs[i].numpy()) == tr["next"]
        assert b.action[i, 0].item() == tr["action"]
        seen.add(ids[-1])
    # Exactly the transitions whose whole stack and successor survive are valid.
    valid = {g for g, tr in rec.truth.items() if min(tr["obs"]) >= oldest and max(tr["next"]) < rec.g}
    assert seen == valid
    assert len(buf) == len(valid)


def test_sequences_never_cross_episode_ends():
    buf = ReplayBuffer(200, OBS_SHAPE, 2, STACK, seed=2)
    rec = Recorder(buf)
    for length in (3, 6, 5, 12, 4):
        rec.episode(length)
    T = 5
    b = buf.sample_sequences(1000, T)
    assert b.seq_obs.shape == (1000, T, *OBS_SHAPE)
    assert b.seq_mask.all()
    for i in range(1000):
        start = frame_ids(b.seq_obs[i, 0].numpy())[-1]
        tr0 = rec.truth[start]
        assert tr0["t"] + T <= tr0["len"], "window runs past the episode's last transition"
        for k in range(T):
            ids = frame_ids(b.seq_obs[i, k].numpy())
            tr = rec.truth[start + k]
            assert ids == tr["obs"]
            assert frame_ids(b.seq_next_obs[i, k].numpy()) == tr["next"]
            assert b.seq_action[i, k, 0].item() == start + k
            assert b.seq_reward[i, k].item() == start + k + 0.5
        # transition fields are the window's first step
        assert frame_ids(b.obs[i].numpy())[-1] == start
    # Episodes of 3 and 4 transitions cannot hold a 5-step window; the others can.
    starts = {frame_ids(b.seq_obs[i, 0].numpy())[-1] for i in range(1000)}
    assert all(rec.truth[s]["len"] >= T for s in starts)
    expected = {g for g, tr in rec.truth.items() if tr["t"] + T <= tr["len"]}
    assert starts == expected


def test_partial_windows_are_masked_at_the_episode_end():
    buf = ReplayBuffer(100, OBS_SHAPE, 2, STACK, seed=3)
    rec = Recorder(buf)
    rec.episode(3)
    rec.episode(4)
    b = buf.sample_sequences(400, 5, partial=True)
    for i in range(400):
        start = frame_ids(b.seq_obs[i, 0].numpy())[-1]
        tr = rec.truth[start]
        n_valid = tr["len"] - tr["t"]
        expected_mask = [k < n_valid for k in range(5)]
        assert b.seq_mask[i].tolist() == expected_mask
        for k in range(5):
            kk = min(k, n_valid - 1)  # masked steps repeat the last valid one
            assert b.seq_action[i, k, 0].item() == start + kk


def test_save_load_roundtrip(tmp_path):
    buf = ReplayBuffer(30, OBS_SHAPE, 2, STACK, seed=4)
    rec = Recorder(buf)
    for length in (6, 9, 8, 10):
        rec.episode(length)
    buf.save(tmp_path / "r.safetensors")
    other = ReplayBuffer(30, OBS_SHAPE, 2, STACK, seed=99)
    other.load(tmp_path / "r.safetensors")
    a, b = buf.sample_sequences(64, 3), other.sample_sequences(64, 3)  # same RNG state restored
    assert (a.seq_obs == b.seq_obs).all() and (a.seq_action == b.seq_action).all()
    assert other.num_transitions_added == buf.num_transitions_added == 33
    # Appending continues seamlessly after a load: the new transitions are served exactly.
    rec.buf = other
    rec.episode(2)
    assert other.num_transitions_added == 35
    b = other.sample(300)
    for i in range(300):
        ids = frame_ids(b.obs[i].numpy())
        assert ids == rec.truth[ids[-1]]["obs"]
        assert frame_ids(b.next_obs[i].numpy()) == rec.truth[ids[-1]]["next"]
    assert rec.g - 3 in {frame_ids(o.numpy())[-1] for o in b.obs}  # the new episode's first step


def test_load_errors(tmp_path):
    buf = ReplayBuffer(30, OBS_SHAPE, 2, STACK)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        buf.load(tmp_path / "missing.safetensors")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a buffer at all")
    with pytest.raises(ValueError, match="corrupt"):
        buf.load(bad)
    buf.save(tmp_path / "ok.safetensors")
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(31, OBS_SHAPE, 2, STACK).load(tmp_path / "ok.safetensors")


def test_bad_input():
    buf = ReplayBuffer(10, OBS_SHAPE, 2, STACK)
    with pytest.raises(RuntimeError, match="add_first"):
        buf.add(np.zeros(2), 0.0, np.zeros(OBS_SHAPE, np.uint8), False)
    with pytest.raises(ValueError, match="uint8"):
        buf.add_first(np.zeros(OBS_SHAPE, np.float32))
    with pytest.raises(RuntimeError, match="empty"):
        buf.sample(4)


def test_full_buffer_memory_under_budget():
    # 100k slots of 84x84 RGB frames, stored once: the arrays' bytes (allocated lazily).
    buf = ReplayBuffer(100_000, (9, 84, 84), 6, 3)
    total = sum(getattr(buf, n).nbytes for n in ReplayBuffer._ARRAYS)
    assert total < 2.3e9
    assert buf.frames.nbytes == 100_000 * 3 * 84 * 84


def test_sample_for_picks_transitions_or_windows():
    buf = ReplayBuffer(100, OBS_SHAPE, 2, STACK, seed=5)
    Recorder(buf).episode(8)
    assert buf.sample_for(4, 1).seq_obs is None
    b = buf.sample_for(4, 5)
    assert b.seq_obs.shape == (4, 5, *OBS_SHAPE) and b.seq_mask.all()
    assert b.seq_next_obs.shape == (4, 5, *OBS_SHAPE)


def test_window_obs_gathers_only_the_stacks_asked_for():
    buf = ReplayBuffer(100, OBS_SHAPE, 2, STACK, seed=5)
    Recorder(buf).episode(12)
    full = buf.sample_sequences(6, 4)
    buf2 = ReplayBuffer(100, OBS_SHAPE, 2, STACK, seed=5)
    Recorder(buf2).episode(12)
    only = buf2.sample_for(6, 4, window_obs=("seq_obs",))
    assert only.seq_next_obs is None
    torch.testing.assert_close(only.seq_obs, full.seq_obs)  # same windows, same frames
    torch.testing.assert_close(only.seq_index, full.seq_index)
    bare = buf.sample_sequences(6, 4, window_obs=())
    assert bare.seq_obs is None and bare.seq_next_obs is None and bare.seq_reward.shape == (6, 4)
    with pytest.raises(ValueError, match=r"window_obs may name \['seq_obs', 'seq_next_obs'\], got \['obs'\]"):
        buf.sample_sequences(6, 4, window_obs=("obs",))
