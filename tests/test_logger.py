"""Loggers: per-row metric means and the growing CSV."""

from __future__ import annotations

import torch

from sarl.logger import CSVLog, MetricMeans, last_logged_frame, recent_rate


class Lazy:
    """A value that counts how often it is read (``float``): a stand-in for a GPU tensor, whose
    read waits for the device."""

    reads = 0

    def __init__(self, v: float) -> None:
        self.v = v

    def __add__(self, other: Lazy) -> Lazy:
        return Lazy(self.v + other.v)

    def __float__(self) -> float:
        Lazy.reads += 1
        return self.v


def test_means_over_the_updates_that_reported_each_key():
    m = MetricMeans()
    m.add({"train/critic_loss": torch.tensor(1.0), "train/actor_loss": torch.tensor(10.0)})
    m.add({"train/critic_loss": torch.tensor(2.0)})  # an update without an actor step
    m.add({"train/critic_loss": torch.tensor(6.0), "train/actor_loss": torch.tensor(20.0)})
    assert m.pop() == {"train/critic_loss": 3.0, "train/actor_loss": 15.0}
    assert m.pop() == {} and len(m) == 0  # starts over
    m.add({"train/critic_loss": 4.0})
    assert m.pop() == {"train/critic_loss": 4.0}


def test_values_are_read_once_per_key_per_row_not_per_update():
    Lazy.reads = 0
    m = MetricMeans()
    for i in range(50):
        m.add({"a": Lazy(float(i)), "b": Lazy(1.0)})
    assert Lazy.reads == 0  # adding never reads a value
    assert m.pop() == {"a": 24.5, "b": 1.0}
    assert Lazy.reads == 2


def test_csv_grows_its_header_and_truncates_by_step(tmp_path):
    log = CSVLog(tmp_path / "x.csv")
    log.write({"step": 1, "a": 0.5})
    log.write({"step": 2, "a": 0.25, "b": 3})
    rows = log.rows()
    assert [r["b"] for r in rows] == ["", "3"] and rows[0]["a"] == "0.5"
    assert log.truncate_after(1) == 1 and [r["step"] for r in log.rows()] == ["1"]


def test_a_line_torn_by_a_kill_is_cut_on_repair_and_the_next_row_starts_its_own_line(tmp_path):
    path = tmp_path / "train.csv"
    log = CSVLog(path)
    for step in (1, 2, 3):
        log.write({"step": step, "a": step / 4})
    whole = path.read_bytes()
    assert whole.endswith(b"\n") and whole.count(b"\n") == 4  # header + 3 rows, one line each
    path.write_bytes(whole + b"4,1.")  # the process died in the middle of row 4
    log = CSVLog(path)
    assert log.repair() and path.read_bytes() == whole
    assert not log.repair()  # nothing more to cut
    log.write({"step": 4, "a": 1.0})
    assert [(r["step"], r["a"]) for r in log.rows()] == [
        ("1", "0.25"),
        ("2", "0.5"),
        ("3", "0.75"),
        ("4", "1.0"),
    ]
    # A short or over-long line (written by hand, or by an older sarl) is dropped on truncation.
    path.write_bytes(path.read_bytes() + b"5\n6,1.5,7\nx,2\n")
    assert log.truncate_after(10) == 3 and [r["step"] for r in log.rows()] == ["1", "2", "3", "4"]


def test_atomic_writes_get_the_mode_of_a_plain_open(tmp_path):
    import os
    import stat

    from sarl.files import FILE_MODE, UMASK, atomic_path, write_atomic

    plain = tmp_path / "plain"
    plain.write_text("x")
    write_atomic(tmp_path / "a", "x")
    with atomic_path(tmp_path / "b.mp4") as tmp:
        tmp.write_bytes(b"x")
    import numpy as np
    from safetensors.numpy import save_file

    with atomic_path(tmp_path / "c.safetensors") as tmp:  # replaces the file, made 0600
        save_file({"x": np.zeros(2)}, str(tmp))
    for p in (tmp_path / "a", tmp_path / "b.mp4", tmp_path / "c.safetensors"):
        assert stat.S_IMODE(os.stat(p).st_mode) == stat.S_IMODE(os.stat(plain).st_mode) == FILE_MODE
    assert FILE_MODE == 0o666 & ~UMASK


def test_last_logged_frame_reads_the_last_complete_row_from_the_tail(tmp_path):
    path = tmp_path / "train.csv"
    assert last_logged_frame(path) == 0  # no file yet
    log = CSVLog(path)
    log.write({"step": 1, "frame": 8, "note": "a,b"})  # frame not the first column; a quoted comma
    assert last_logged_frame(path) == 8
    for step in range(2, 400):
        log.write({"step": step, "frame": 8 * step, "note": "a,b"})
    assert last_logged_frame(path) == 8 * 399
    # a tail shorter than the file starts mid-row: that cut row is not read, the last one is
    assert last_logged_frame(path, tail_bytes=40) == 8 * 399
    with path.open("a") as f:
        f.write("3200,4")  # a row being written (no newline yet) does not count
    assert last_logged_frame(path) == 8 * 399
    path.write_text("step,frame\n")  # a header and no row
    assert last_logged_frame(path) == 0
    path.write_text("step,loss\n1,0.5\n")  # no frame column
    assert last_logged_frame(path) == 0


def test_recent_rate_is_frames_over_wall_time_of_the_last_episodes(tmp_path):
    path = tmp_path / "train.csv"
    assert recent_rate(path) is None  # no file yet
    log = CSVLog(path)
    log.write({"frame": 1000, "step": 125, "wall_time": 10.0})
    assert recent_rate(path) is None  # one row: no interval
    # episodes of 1000 frames; the first three took 100 s each, the last two 250 s each
    for frame, wall in ((2000, 110.0), (3000, 210.0), (4000, 310.0), (5000, 560.0), (6000, 810.0)):
        log.write({"frame": frame, "step": frame // 8, "wall_time": wall})
    assert recent_rate(path, episodes=2) == 2000 / 500  # rows 4000 -> 6000
    assert recent_rate(path, episodes=3) == 3000 / 600  # rows 3000 -> 6000
    assert recent_rate(path) == 5000 / 800  # fewer rows than asked: all of them
    with path.open("a") as f:
        f.write("7000,875,9")  # a row being written (no newline yet) does not count
    assert recent_rate(path, episodes=2) == 2000 / 500
    # from agent step 375 (frame 3000) on: the rows before it are left out
    assert recent_rate(path, from_step=375) == 3000 / 600
    assert recent_rate(path, from_step=626) is None  # one row left: no interval
    path.write_text("frame,step\n1000,125\n2000,250\n")  # no wall_time column
    assert recent_rate(path) is None
    path.write_text("frame,step,wall_time\n1000,125,50\n2000,250,50\n")  # no time passed
    assert recent_rate(path) is None
