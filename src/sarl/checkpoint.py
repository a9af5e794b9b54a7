"""Checkpoints: state_dicts + counters + RNG states, never a pickled agent; the replay buffer
written incrementally; the previous checkpoint kept until the next one is complete.

Layout of ``RUN_DIR/checkpoints/`` (:class:`CheckpointStore`)::

    ckpt-000012500/            one complete checkpoint (named by agent step)
      state.pt                 agent, optimizers, counters, RNG states, env streams (TrainState)
      manifest.json            step, sha256 + size of state.pt and of every replay chunk it needs
    ckpt-000010000/            the previous one, kept as the fallback
    replay/
      chunk-000000000000-000000010125.safetensors   replay slots [start, end) in write order

A checkpoint writes only the replay slots stored since the last one (one chunk), so its cost
does not grow with the run. It is written into ``ckpt-<step>.tmp/`` and renamed once complete;
a crash at any moment leaves the previous checkpoints as they were. Loading verifies sizes and
checksums of everything it reads: a damaged newest checkpoint is reported and the previous one
is used (one interval of work lost, not the run); a training resume then moves the damaged one
aside (``ckpt-<step>.damaged``, kept for inspection, never listed or pruned as a checkpoint), so
the next save cannot inherit from it. A save inherits replay chunks only from the checkpoint this
store restored or last wrote (checked when it was read or written), never from whatever is newest
on disk. The kept checkpoints share the older chunks: the fallback covers a damaged or cut newest
``state.pt``, manifest or chunk (an interrupted write, a copy cut short), not damage to a chunk
both need. ``state.pt`` loads with ``torch.load(weights_only=True)``; chunks are safetensors files
(no pickle anywhere).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import random
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from sarl.files import atomic_path, write_atomic, write_json
from sarl.files import fsync_dir as _fsync_dir

FORMAT_VERSION = 2
STATE_NAME = "state.pt"
MANIFEST_NAME = "manifest.json"
REPLAY_DIR = "replay"
#: Checkpoints kept: the newest and the fallback.
KEEP = 2

_CKPT_RE = re.compile(r"^ckpt-(\d{9})$")

#: Suffix of a checkpoint folder a training resume found unusable and moved aside.
DAMAGED_SUFFIX = ".damaged"
_CHUNK_RE = re.compile(r"^chunk-(\d{12})-(\d{12})\.safetensors$")


class CheckpointError(ValueError):
    """No usable checkpoint: every candidate is missing or damaged (the message says how)."""


def _ckpt_step(ckpt: Path) -> int:
    """The agent step in a checkpoint folder's name (``ckpt-000001000`` -> 1000)."""
    m = _CKPT_RE.match(ckpt.name)
    if m is None:
        raise ValueError(f"{ckpt} is not a checkpoint folder (ckpt-<9 digits>)")
    return int(m.group(1))


def rng_state() -> dict[str, Any]:
    """Global RNG states of torch (CPU and CUDA) and Python's ``random``.

    sarl draws numpy randomness only from its own seeded ``np.random.Generator`` objects (replay
    sampling, environments), which are saved with their owners, not from numpy's global RNG.
    """
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "python": _python_state_to_list(random.getstate()),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`rng_state`."""
    torch.set_rng_state(state["torch"])
    random.setstate(_python_state_from_list(state["python"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _python_state_to_list(s: tuple) -> list:
    version, internal, gauss = s
    return [version, list(internal), gauss]


def _python_state_from_list(s: list) -> tuple:
    version, internal, gauss = s
    return (version, tuple(internal), gauss)


# ---------------------------------------------------------------------------------- a run's state
@dataclass
class TrainState:
    """What a training run's ``state.pt`` holds beside its replay buffer: the learner, the loop's
    counters, the RNG states and the environments' streams (:meth:`to_payload` is the dict written,
    :meth:`from_payload` reads one back, older checkpoints' missing fields as their defaults)."""

    agent: dict[str, Any]
    """``SACAgent.full_state_dict()``: networks, optimizers, update count."""
    step: int
    episode: int
    next_eval: int
    next_ckpt: int
    wall_time: float
    """Seconds of training over every process of the run."""
    eval_pending: bool
    """An evaluation begun and not finished: a resume does it again, whole."""
    rng: dict[str, Any]
    """:func:`rng_state`."""
    action_rng: dict[str, Any]
    """The seed steps' action generator (``np.random.Generator.bit_generator.state``)."""
    env_streams: dict[str, Any]
    """The environments' RNG states by name (``train``, ``eval/<set>``)."""
    obs_shape: list[int]
    action_dim: int
    last_eval: dict[str, float]
    """The newest evaluation's mean return by background set."""

    def to_payload(self) -> dict[str, Any]:
        """The dict :meth:`CheckpointStore.save` writes (the two generator states as JSON text)."""
        return {
            "agent": self.agent,
            "counters": {
                "step": self.step,
                "episode": self.episode,
                "next_eval": self.next_eval,
                "next_ckpt": self.next_ckpt,
                "wall_time": self.wall_time,
                "eval_pending": self.eval_pending,
            },
            "rng": self.rng,
            "action_rng": json.dumps(self.action_rng),
            "env_streams": json.dumps(self.env_streams),
            "obs_shape": list(self.obs_shape),
            "action_dim": self.action_dim,
            "last_eval": dict(self.last_eval),
        }

    @classmethod
    def from_payload(cls, state: dict[str, Any]) -> TrainState:
        """The state a loaded payload holds (checkpoints written before ``wall_time``,
        ``eval_pending``, ``env_streams`` or ``last_eval`` existed get 0, False and nothing)."""
        c = state["counters"]
        return cls(
            agent=state["agent"],
            step=int(c["step"]),
            episode=int(c["episode"]),
            next_eval=int(c["next_eval"]),
            next_ckpt=int(c["next_ckpt"]),
            wall_time=float(c.get("wall_time", 0.0)),
            eval_pending=bool(c.get("eval_pending", False)),
            rng=state["rng"],
            action_rng=json.loads(state["action_rng"]),
            env_streams=json.loads(state.get("env_streams", "{}")),
            obs_shape=list(state["obs_shape"]),
            action_dim=int(state["action_dim"]),
            last_eval=dict(state.get("last_eval", {})),
        )


# ---------------------------------------------------------------------------------- one file
def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    """Write ``payload`` (tensors, dicts, lists, numbers, strings) to ``path`` atomically."""
    buf = io.BytesIO()
    torch.save({"format_version": FORMAT_VERSION, **payload}, buf)
    write_atomic(path, buf.getvalue())


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint file with ``weights_only=True``; clear errors for missing or corrupt files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises several types for truncated / foreign files
        raise ValueError(
            f"checkpoint {path} is corrupt or not a sarl checkpoint ({type(e).__name__}: {e})"
        ) from e
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"checkpoint {path} is not a sarl checkpoint of format {FORMAT_VERSION}")
    return state


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


# ---------------------------------------------------------------------------------- the store
@dataclass(frozen=True)
class Loaded:
    """A checkpoint that loaded: its payload, its directory, and what was wrong with newer ones."""

    payload: dict[str, Any]
    path: Path
    skipped: list[str]


class CheckpointStore:
    """The checkpoints of one run (``RUN_DIR/checkpoints``).

    Args:
        root: the checkpoints folder.
        keep: complete checkpoints kept (the newest plus fallbacks; at least 1).
    """

    def __init__(self, root: str | os.PathLike, keep: int = KEEP):
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.root = Path(root)
        self.keep = keep
        self._base: dict[str, Any] | None = None
        """Manifest of the checkpoint this store restored or last wrote: what a save inherits."""

    # -- what is there
    def checkpoints(self) -> list[Path]:
        """Complete checkpoint folders (renamed from ``.tmp``), newest first."""
        if not self.root.is_dir():
            return []
        found = [p for p in self.root.iterdir() if p.is_dir() and _CKPT_RE.match(p.name)]
        return sorted(found, key=lambda p: p.name, reverse=True)

    def has_checkpoint(self) -> bool:
        return bool(self.checkpoints())

    def newest_step(self) -> int | None:
        c = self.checkpoints()
        return _ckpt_step(c[0]) if c else None

    @property
    def replay_dir(self) -> Path:
        return self.root / REPLAY_DIR

    # -- writing
    def save(self, payload: dict[str, Any], step: int, replay: Any | None = None) -> Path:
        """Write a checkpoint at agent step ``step``: the replay slots added since the previous
        checkpoint as one chunk, then ``state.pt`` and the manifest in a temp folder renamed when
        complete, then prune to :attr:`keep` checkpoints and the chunks they need.

        ``replay`` is a :class:`sarl.replay.ReplayBuffer` (or None: no replay saved)."""
        from safetensors.numpy import save_file

        self.root.mkdir(parents=True, exist_ok=True)
        self._remove_temps()
        final = self.root / f"ckpt-{step:09d}"
        if final.exists():
            if self._base is not None and self._base["step"] == step:
                return final  # this store wrote it (e.g. the budget ended at a checkpoint)
            self._set_aside(final)  # not ours: never let an unverified folder stand for this step
        chunks: list[dict[str, Any]] = []
        replay_state = None
        if replay is not None:
            replay_state = replay.counters_state()
            end = replay.slots_written
            start = max(0, end - replay.capacity)
            have = [c for c in (self._base or {}).get("chunks", []) if c["end"] > start]
            if not all(
                (self.replay_dir / c["name"]).is_file()
                and (self.replay_dir / c["name"]).stat().st_size == c["bytes"]
                for c in have
            ):
                have = []  # an inherited chunk is gone or cut short: write the whole buffer again
            done = max((c["end"] for c in have), default=start)
            if done < end:
                self.replay_dir.mkdir(exist_ok=True)
                name = f"chunk-{done:012d}-{end:012d}.safetensors"
                path = self.replay_dir / name
                with atomic_path(path) as tmp_chunk:
                    save_file(replay.export_slots(done, end), str(tmp_chunk))
                _fsync_dir(self.replay_dir)  # the chunk's name is durable before a manifest names it
                have.append(
                    {
                        "name": name,
                        "start": done,
                        "end": end,
                        "bytes": path.stat().st_size,
                        "sha256": _sha256(path),
                    }
                )
            chunks = have
        tmp = self.root / f"ckpt-{step:09d}.tmp"
        try:
            tmp.mkdir()
            save_checkpoint(tmp / STATE_NAME, {**payload, "replay_state": replay_state})
            manifest = {
                "format_version": FORMAT_VERSION,
                "step": step,
                "state": {"bytes": (tmp / STATE_NAME).stat().st_size, "sha256": _sha256(tmp / STATE_NAME)},
                "replay": replay_state is not None,
                "chunks": chunks,
            }
            write_json(tmp / MANIFEST_NAME, manifest)
            _fsync_dir(tmp)
            os.replace(tmp, final)
            _fsync_dir(self.root)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._base = manifest
        self._prune()
        return final

    def _set_aside(self, ckpt: Path) -> Path:
        """Rename an unusable checkpoint folder to ``<name>.damaged`` (``.damaged-2``... if taken)."""
        dest, n = ckpt.with_name(ckpt.name + DAMAGED_SUFFIX), 1
        while dest.exists():
            n += 1
            dest = ckpt.with_name(f"{ckpt.name}{DAMAGED_SUFFIX}-{n}")
        os.replace(ckpt, dest)
        _fsync_dir(self.root)
        return dest

    def _remove_temps(self) -> None:
        for p in self.root.glob("ckpt-*.tmp"):
            shutil.rmtree(p, ignore_errors=True)
        if self.replay_dir.is_dir():
            for p in self.replay_dir.glob(".chunk-*.tmp*"):
                p.unlink(missing_ok=True)

    def _prune(self) -> None:
        kept = self.checkpoints()[: self.keep]
        for old in self.checkpoints()[self.keep :]:
            shutil.rmtree(old, ignore_errors=True)
        needed: set[str] = set()
        for c in kept:
            try:
                needed |= {ch["name"] for ch in json.loads((c / MANIFEST_NAME).read_text())["chunks"]}
            except (OSError, ValueError, KeyError):
                return  # a kept checkpoint is unreadable: delete no chunk
        if self.replay_dir.is_dir():
            for p in self.replay_dir.iterdir():
                if _CHUNK_RE.match(p.name) and p.name not in needed:
                    p.unlink(missing_ok=True)

    # -- reading
    def verify(self, ckpt: Path, chunks: bool = True) -> dict[str, Any]:
        """The manifest of ``ckpt`` after checking that ``state.pt`` (and, with ``chunks``, every
        replay chunk it lists) exists with the recorded size and sha256 (``ValueError`` saying
        what is wrong otherwise)."""
        try:
            manifest = json.loads((ckpt / MANIFEST_NAME).read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{ckpt / MANIFEST_NAME} is missing or corrupt ({e})") from e
        if not isinstance(manifest, dict) or manifest.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{ckpt / MANIFEST_NAME} is not a manifest of format {FORMAT_VERSION}")
        try:
            files = [(ckpt / STATE_NAME, manifest["state"])]
            if chunks:
                files += [(self.replay_dir / c["name"], c) for c in manifest["chunks"]]
            for path, rec in files:
                if not path.is_file():
                    raise ValueError(f"{path} is missing")
                size = path.stat().st_size
                if size != int(rec["bytes"]):
                    raise ValueError(
                        f"{path} has {size} bytes, the manifest says {rec['bytes']} (cut short?)"
                    )
                if _sha256(path) != rec["sha256"]:
                    raise ValueError(f"{path} does not match its checksum (damaged)")
        except (KeyError, TypeError) as e:
            raise ValueError(
                f"{ckpt / MANIFEST_NAME} lacks or garbles a field ({type(e).__name__}: {e})"
            ) from e
        return manifest

    def load(
        self,
        map_location: str | torch.device = "cpu",
        replay: Any | None = None,
        check: Callable[[dict[str, Any]], None] | None = None,
        warn: Callable[[str], None] | None = None,
        set_aside: bool = False,
    ) -> Loaded:
        """The newest checkpoint that verifies and loads, falling back to older ones.

        Args:
            map_location: where tensors go.
            replay: a fresh :class:`sarl.replay.ReplayBuffer` to fill from the chunks (or None:
                the chunks are neither read nor hashed).
            check: raises ``ValueError`` if a payload does not fit the run (e.g. shapes).
            warn: called with a message for every checkpoint skipped.
            set_aside: when an older checkpoint loads, rename the newer unusable ones to
                ``<name>.damaged`` (a training resume: the run goes on from the older one and
                must neither inherit from nor be confused by them). Nothing is renamed when
                none loads.

        Raises:
            CheckpointError: none is usable (every reason is in the message).
        """
        reasons, skipped = [], []
        for ckpt in self.checkpoints():
            try:
                manifest = self.verify(ckpt, chunks=replay is not None)
                payload = load_checkpoint(ckpt / STATE_NAME, map_location=map_location)
                if check is not None:
                    check(payload)
                if replay is not None:
                    self._load_replay(manifest, payload, replay)
            except (ValueError, KeyError, TypeError, OSError) as e:
                reasons.append(f"{ckpt.name}: {e}")
                skipped.append(ckpt)
                if warn is not None:
                    warn(f"checkpoint {ckpt} cannot be used ({e}); trying the previous one")
                continue
            if set_aside:
                for bad in skipped:
                    moved = self._set_aside(bad)
                    if warn is not None:
                        warn(f"moved the unusable {bad.name} aside to {moved.name}")
            if replay is not None:
                self._base = manifest
            return Loaded(payload, ckpt, reasons)
        where = "; ".join(reasons) if reasons else f"no checkpoint in {self.root}"
        raise CheckpointError(f"no usable checkpoint in {self.root}: {where}")

    def _load_replay(self, manifest: dict[str, Any], payload: dict[str, Any], replay: Any) -> None:
        from safetensors import safe_open

        state = payload.get("replay_state")
        if state is None or not manifest.get("replay"):
            raise ValueError("the checkpoint holds no replay buffer")
        replay.load_counters_state(state)
        end = int(state["slots_written"])
        chunks = sorted(manifest["chunks"], key=lambda c: c["start"])
        covered = max(0, end - replay.capacity)
        for c in chunks:
            if c["start"] > covered:
                raise ValueError(f"replay chunks leave slots [{covered}, {c['start']}) missing")
            covered = max(covered, c["end"])
        if covered != end:
            raise ValueError(f"replay chunks end at slot {covered}, the buffer holds {end}")
        for c in chunks:
            path = self.replay_dir / c["name"]
            try:
                with safe_open(str(path), framework="numpy") as f:
                    arrays = {k: f.get_tensor(k) for k in f.keys()}
            except Exception as e:  # safetensors raises its own error types
                raise ValueError(f"replay chunk {path} is corrupt: {e}") from e
            replay.import_slots(int(c["start"]), int(c["end"]), arrays, where=str(path))
        if replay.num_transitions_added != int(state["transitions"]):
            raise ValueError(
                f"the replay chunks hold {replay.num_transitions_added} transitions, the checkpoint's "
                f"counters say {int(state['transitions'])}"
            )

    def steps(self) -> list[int]:
        """Agent steps of the complete checkpoints, newest first."""
        return [_ckpt_step(c) for c in self.checkpoints()]

    def state_at(self, step: int, map_location: str | torch.device = "cpu") -> dict[str, Any]:
        """The payload of the checkpoint at agent step ``step``, verified, without the replay
        buffer; ``CheckpointError`` naming the steps kept if there is none, or if it is damaged."""
        ckpt = self.root / f"ckpt-{int(step):09d}"
        if not ckpt.is_dir():
            raise CheckpointError(
                f"no checkpoint at agent step {step} in {self.root}; it keeps steps {self.steps() or 'none'}"
            )
        try:
            self.verify(ckpt, chunks=False)
            return load_checkpoint(ckpt / STATE_NAME, map_location=map_location)
        except (ValueError, KeyError, TypeError, OSError) as e:
            raise CheckpointError(f"checkpoint {ckpt} cannot be used: {e}") from e

    def latest_state(self, map_location: str | torch.device = "cpu") -> dict[str, Any]:
        """The newest usable checkpoint's payload, without the replay buffer (for evaluation and
        analysis)."""
        return self.load(map_location=map_location).payload

    def bytes_on_disk(self) -> int:
        """Total size of the checkpoints folder."""
        return sum(p.stat().st_size for p in self.root.rglob("*") if p.is_file()) if self.root.exists() else 0


def chunk_files(store: CheckpointStore) -> list[Path]:
    """The replay chunk files of ``store``, in slot order."""
    if not store.replay_dir.is_dir():
        return []
    return sorted(p for p in store.replay_dir.iterdir() if _CHUNK_RE.match(p.name))
