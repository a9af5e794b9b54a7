"""The sweep's progress bar, in frames over all its runs."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from sarl.logger import last_logged_frame
from sarl.progress import frame_bar
from sarl.rundir import RunDir
from sarl.sweep.plan import RunOutcome, RunSpec, run_frames

#: Seconds between two reads of the runs' status.json files by the sweep's progress bar.
PROGRESS_POLL_S = 5.0


class SweepProgress:
    """The sweep's progress bar, in frames: the frames its runs have reached out of the frames they
    train, running runs' included, so its rate and ETA cover hours-long runs, not only whole
    runs; the postfix counts the runs by state. A run's frames are the latest of its
    progress.json (rewritten every :data:`sarl.train.PROGRESS_EVERY_S` seconds while it
    trains), its status.json (rewritten at every checkpoint) and the last row of its train.csv
    (one per episode).

    Its rate and ETA count only the frames that cost training (:mod:`sarl.progress`): frames
    already trained when the sweep starts (resumed or extended runs) and each run's random seed
    steps count as done, not into the rate. A run's count never goes back: one resumed from
    a checkpoint before the frame it had reached counts again once it passes that frame. A run
    whose directory the sweep cannot read (a Ray trial on another node without shared storage)
    adds no frames."""

    def __init__(self, specs: Sequence[RunSpec], enabled: bool):
        self.dirs = [RunDir(spec.run_dir) for spec in specs]
        self.totals = [run_frames(spec.cfg) for spec in specs]
        self.seed_frames = [
            min(spec.cfg.seed_steps * spec.cfg.env.resolved_action_repeat, total)
            for spec, total in zip(specs, self.totals, strict=True)
        ]
        self.enabled = enabled
        self.reached = self.frames() if enabled else [0] * len(specs)
        #: below these frames a run's frames come at no training cost (see the class docstring)
        self.free_below = [max(r, s) for r, s in zip(self.reached, self.seed_frames, strict=True)]
        self.bar = frame_bar(sum(self.totals), sum(self.reached), f"sweep ({len(specs)} runs)", enabled)
        self._last_poll = time.monotonic()

    def frames(self) -> list[int]:
        """The frames each run has reached, from its progress.json, status.json and train.csv."""
        out = []
        for rd, total in zip(self.dirs, self.totals, strict=True):
            status = rd.read_status()
            logged = last_logged_frame(rd.train_csv)
            reached = max(status.frame if status is not None else 0, logged, rd.read_progress())
            out.append(min(max(reached, 0), total))
        return out

    def poll(self, counts: dict[str, int] | None = None, force: bool = False) -> None:
        """Read the runs' frames (at most every :data:`PROGRESS_POLL_S` unless ``force``) and show
        ``counts`` (runs by state) after the bar."""
        if not self.enabled:
            return
        if counts is not None:
            self.bar.set_postfix(counts, refresh=False)
        now = time.monotonic()
        if not force and now - self._last_poll < PROGRESS_POLL_S:
            return
        self._last_poll = now
        self.reached = [max(old, new) for old, new in zip(self.reached, self.frames(), strict=True)]
        # tqdm's average rate is (n - initial) / elapsed: the free frames go into initial. Both are
        # set before the one refresh (update() would draw a rate from the new n and the old initial).
        self.bar.n = sum(self.reached)
        self.bar.initial = sum(min(r, f) for r, f in zip(self.reached, self.free_below, strict=True))
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.poll(force=True)
            self.bar.close()

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the bar: Ray Tune saves its callbacks with the experiment's state, and
        a bar writing to a stream that does not pickle (pytest's captured stderr) would fail it.
        A copy shows nothing."""
        return {**self.__dict__, "bar": None, "enabled": False}

    def __enter__(self) -> SweepProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _counts(outcomes: Sequence[RunOutcome]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for o in outcomes:
        counts[o.state] = counts.get(o.state, 0) + 1
    return counts
