"""Small loggers: append-only CSV that grows its header, per-row metric means, optional
TensorBoard and Weights & Biases."""

from __future__ import annotations

import csv
import io
import os
import secrets
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from sarl.errors import SetupError


class CSVLog:
    """Appends one row per :meth:`write`; when a row brings new columns the file is rewritten once
    (atomically) with the wider header, earlier rows leaving those cells empty."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.fields: list[str] = []
        if self.path.exists() and self.path.stat().st_size > 0:
            with self.path.open(newline="") as f:
                self.fields = next(csv.reader(f), [])

    def rows(self) -> list[dict[str, str]]:
        """All rows as dicts of strings."""
        if not self.path.exists():
            return []
        with self.path.open(newline="") as f:
            return list(csv.DictReader(f))

    def write(self, row: dict[str, Any]) -> None:
        """Append ``row`` (values formatted with ``repr`` for floats' full precision) with one
        ``write`` call, so a kill leaves at most a torn last line (see :meth:`repair`)."""
        new = [k for k in row if k not in self.fields]
        if new:
            self._rewrite(self.rows(), self.fields + new)
        buf = io.StringIO()
        csv.DictWriter(buf, self.fields).writerow({k: _fmt(v) for k, v in row.items()})
        with self.path.open("a", newline="") as f:
            f.write(buf.getvalue())
            f.flush()

    def repair(self) -> bool:
        """Cut a torn last line (a process killed in the middle of :meth:`write`: the file does
        not end in a newline), so the next row starts on its own line. For the run's writer on
        resume only, never for a reader of a live run. Returns whether anything was cut."""
        if not self.path.exists() or self.path.stat().st_size == 0:
            return False
        data = self.path.read_bytes()
        if data.endswith(b"\n"):
            return False
        from sarl.files import write_atomic

        write_atomic(self.path, data[: data.rfind(b"\n") + 1])
        if self.path.stat().st_size == 0:
            self.fields = []
        return True

    def truncate_after(self, step: int) -> int:
        """Drop rows whose ``step`` column exceeds ``step`` and rows that are not complete (used
        on resume, after :meth:`repair`). Returns rows dropped."""
        rows = self.rows()
        keep = [r for r in rows if _complete(r) and int(float(r.get("step") or 0)) <= step]
        if len(keep) != len(rows):
            self._rewrite(keep, self.fields)
        return len(rows) - len(keep)

    def _rewrite(self, rows: Iterable[dict[str, Any]], fields: list[str]) -> None:
        from sarl.files import atomic_path

        with atomic_path(self.path) as tmp, tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fields)
            w.writeheader()
            for r in rows:
                w.writerow(r)
        self.fields = list(fields)


def _tail_rows(path: str | os.PathLike, tail_bytes: int) -> tuple[list[str], list[list[str]]]:
    """``(header, rows)`` of a CSV log from its first line and its last ``tail_bytes``: the
    complete rows there, in file order (a torn last line and the row the seek cut are left out);
    ``([], [])`` for a file that cannot be read."""
    try:
        with Path(path).open("rb") as f:
            header = next(csv.reader([f.readline().decode("utf-8", "replace")]), [])
            size = f.seek(0, os.SEEK_END)
            f.seek(max(size - tail_bytes, 0))
            tail = f.read()
    except OSError:
        return [], []
    lines = tail[: tail.rfind(b"\n") + 1].decode("utf-8", "replace").splitlines()
    # the first line is the header (a small file) or the end of a row cut by the seek
    return header, [cells for cells in csv.reader(lines[1:]) if len(cells) >= len(header)]


def last_logged_frame(path: str | os.PathLike, tail_bytes: int = 1 << 16) -> int:
    """The ``frame`` of the last complete row of a run's CSV log (0 if none), read from the file's
    header and its last ``tail_bytes`` only, so a live run's growing log costs a reader little.

    For readers of a live run (the sweep's progress bar): a torn last line (the writer is in the
    middle of a row) is skipped, and a row whose frame does not parse counts as none."""
    header, rows = _tail_rows(path, tail_bytes)
    if "frame" not in header or not rows:
        return 0
    try:
        return int(float(rows[-1][header.index("frame")]))
    except ValueError:
        return 0


def recent_rate(
    path: str | os.PathLike, episodes: int = 10, from_step: int = 0, tail_bytes: int = 1 << 16
) -> float | None:
    """Frames per second of a run over its last ``episodes`` episodes, from its ``train.csv``
    (``path``): the frames between the last ``episodes + 1`` complete rows over the ``wall_time``
    between them (which counts the evaluations in between, and no time of a process that was
    killed), rows before agent step ``from_step`` left out (the seed steps, which train nothing,
    would make the rate of a young run too high). ``None`` without two such rows, without the
    columns, or when the time does not grow."""
    header, rows = _tail_rows(path, tail_bytes)
    if not {"frame", "step", "wall_time"} <= set(header):
        return None
    f, s, w = header.index("frame"), header.index("step"), header.index("wall_time")
    try:
        table = [(float(r[f]), float(r[w])) for r in rows if float(r[s]) >= from_step]
    except ValueError:
        return None
    if len(table) < 2:
        return None
    (frame0, wall0), (frame1, wall1) = table[-(episodes + 1) :][0], table[-1]
    frames, seconds = frame1 - frame0, wall1 - wall0
    return frames / seconds if seconds > 0 and frames > 0 else None


class MetricMeans:
    """Running means of update metrics between two log rows, kept as device tensors.

    :meth:`add` takes one update's metrics dict (0-d tensors or floats) and adds each value to
    its key's sum without reading it (no host-device sync on a GPU); :meth:`pop` returns the mean
    of every key over the updates that reported it since the last pop (actor metrics over the
    actor updates only), as floats, and starts over.
    """

    def __init__(self) -> None:
        self._sums: dict[str, Any] = {}
        self._counts: dict[str, int] = {}

    def add(self, metrics: dict[str, Any]) -> None:
        """Accumulate one update's metrics."""
        for k, v in metrics.items():
            if k in self._sums:
                self._sums[k] = self._sums[k] + v
                self._counts[k] += 1
            else:
                self._sums[k], self._counts[k] = v, 1

    def pop(self) -> dict[str, float]:
        """Means since the last call (one read per key), then reset; ``{}`` if nothing was added."""
        out = self.peek()
        self._sums, self._counts = {}, {}
        return out

    def peek(self) -> dict[str, float]:
        """Means since the last :meth:`pop`, which goes on accumulating."""
        return {k: float(v) / self._counts[k] for k, v in self._sums.items()}

    def __len__(self) -> int:
        return len(self._sums)


def _complete(row: Mapping[Any, Any]) -> bool:
    """A row with every header cell (no ``None`` from a short line), no extra cells, a numeric step."""
    if None in row or any(v is None for v in row.values()):
        return False
    try:
        float(row.get("step") or 0)
    except ValueError:
        return False
    return True


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, bool):
        return int(v)
    return v


class TensorBoardLog:
    """Scalars to TensorBoard under ``RUN_DIR/tb`` (needs the ``tensorboard`` extra)."""

    def __init__(self, log_dir: str | os.PathLike):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as e:  # pragma: no cover - depends on the extra
            raise SetupError("tensorboard logging needs the extra: pip install 'sarl[tensorboard]'") from e
        self.writer = SummaryWriter(str(log_dir))

    def write(self, row: dict[str, Any], frame: int) -> None:
        """Log every numeric value of ``row`` at x = ``frame``."""
        for k, v in row.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) and k not in ("frame", "step"):
                self.writer.add_scalar(k, v, frame)

    def close(self) -> None:
        """Flush and close the event file."""
        self.writer.close()


class WandbLog:
    """Weights & Biases logging of one run (the ``wandb`` extra), under ``RUN_DIR/wandb``.

    Logs every train.csv row (step = frame), each evaluation's mean and std return per background
    set plus its episodes as a table (the eval.csv rows), the first episode's mp4, and the
    resolved config. The W&B run id is kept in ``RUN_DIR/wandb/run_id``, so a resumed sarl run
    continues the same W&B run. Mode: ``WANDB_MODE`` if set, else ``online`` when an API key is
    configured and api.wandb.ai answers, else ``offline`` (sync later with ``wandb sync``).
    """

    def __init__(self, run_dir: str | os.PathLike, config: dict[str, Any], project: str, name: str):
        from sarl.files import write_atomic

        try:
            import wandb
        except ImportError as e:  # pragma: no cover - depends on the extra
            raise SetupError("wandb logging needs the extra: pip install 'sarl[wandb]'") from e
        self._wandb = wandb
        from sarl.rundir import RunDir

        root = RunDir(run_dir).wandb
        root.mkdir(parents=True, exist_ok=True)
        id_file = root / "run_id"
        run_id = id_file.read_text().strip() if id_file.exists() else secrets.token_hex(4)
        write_atomic(id_file, run_id + "\n")
        self.mode = os.environ.get("WANDB_MODE") or ("online" if _wandb_reachable() else "offline")
        self.run = wandb.init(
            project=project,
            name=name,
            id=run_id,
            resume="allow",
            dir=str(run_dir),
            config=config,
            # WANDB_MODE passes through as wandb reads it: its Settings also take the legacy
            # "dryrun" and "run", which init's Literal annotation leaves out.
            mode=self.mode,  # type: ignore[arg-type]
            settings=wandb.Settings(silent=True),
        )

    def write(self, row: dict[str, Any], frame: int) -> None:
        """Log the numeric values of a train.csv row at step ``frame``."""
        self.run.log({k: v for k, v in row.items() if _numeric(v)}, step=frame)

    def write_eval(
        self, background: str, rows: list[dict[str, Any]], frame: int, video: str | os.PathLike | None = None
    ) -> None:
        """Log one evaluation on ``background``: mean/std return, the episodes (eval.csv rows) and
        the video."""
        import numpy as np

        returns = [float(r["return"]) for r in rows]
        data: dict[str, Any] = {
            f"eval/{background}/return": float(np.mean(returns)),
            f"eval/{background}/return_std": float(np.std(returns)),
        }
        cols = sorted({k for r in rows for k in r})
        data[f"eval/{background}/episodes"] = self._wandb.Table(
            columns=list(cols), data=[[r.get(c) for c in cols] for r in rows]
        )
        if video is not None and Path(video).exists():
            data[f"eval/{background}/video"] = self._wandb.Video(str(video), format="mp4")
        self.run.log(data, step=frame)

    def close(self) -> None:
        """Finish the W&B run (flushes the files)."""
        self.run.finish()


def _numeric(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _wandb_reachable(timeout: float = 2.0) -> bool:
    """An API key is configured and api.wandb.ai accepts a connection."""
    import socket

    netrc = Path.home() / ".netrc"
    in_netrc = netrc.exists() and "api.wandb.ai" in netrc.read_text()
    has_key = bool(os.environ.get("WANDB_API_KEY")) or in_netrc
    if not has_key:
        return False
    try:
        socket.create_connection(("api.wandb.ai", 443), timeout=timeout).close()
        return True
    except OSError:
        return False
