"""Loggers: per-row metric means and the growing CSV."""

from __future__ import annotations

import torch

from sarl.logger import CSVLog, MetricMeans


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
